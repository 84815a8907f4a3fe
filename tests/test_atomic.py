"""ingest.atomic: the one atomic-write helper every writer of the product uses."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ingest.atomic import atomic_output, atomic_write_bytes, sweep_stale_temps


def test_failed_write_leaves_the_old_file_and_no_temp(tmp_path):
    target = tmp_path / "sub" / "model.pkl"
    atomic_write_bytes(target, b"old")
    with pytest.raises(RuntimeError, match="boom"), atomic_output(target) as fh:
        fh.write(b"half of the new")
        raise RuntimeError("boom")
    assert target.read_bytes() == b"old"
    assert [p.name for p in target.parent.iterdir()] == ["model.pkl"]


def test_success_replaces_and_exclusive_refuses_an_existing_file(tmp_path):
    target = tmp_path / "x.parquet"
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    with pytest.raises(FileExistsError):
        atomic_write_bytes(target, b"three", exclusive=True)
    assert target.read_bytes() == b"two"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.parquet"]
    fresh = tmp_path / "new.parquet"
    atomic_write_bytes(fresh, b"first", exclusive=True)
    assert fresh.read_bytes() == b"first"


def test_the_sweep_removes_only_the_temporary_files_atomic_output_leaves(tmp_path, monkeypatch):
    target = tmp_path / "lake" / "t" / "kinematics.parquet"
    target.parent.mkdir(parents=True)
    seen = []
    real_replace = os.replace

    def replace(src, dst):  # note the temporary file's name, as a SIGKILL here would leave it
        seen.append(Path(src).name)
        real_replace(src, dst)

    monkeypatch.setattr("ingest.atomic.os.replace", replace)
    with atomic_output(target) as fh:
        fh.write(b"whole")
    (name,) = seen
    stray = target.parent / name
    stray.write_bytes(b"half")  # a writer killed before its rename
    keep = [target.parent / n for n in ("notes.tmp", ".hidden.tmp", ".x.1.abc.tmp")] + [target]
    for k in keep[:-1]:
        k.write_bytes(b"mine")
    assert sweep_stale_temps(tmp_path) == [stray]
    assert not stray.exists() and target.read_bytes() == b"whole"
    assert all(k.read_bytes() == b"mine" for k in keep[:-1])
