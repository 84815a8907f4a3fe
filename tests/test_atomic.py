"""ingest.atomic: the one atomic-write helper every writer of the product uses."""

from __future__ import annotations

import pytest

from ingest.atomic import atomic_output, atomic_write_bytes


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
