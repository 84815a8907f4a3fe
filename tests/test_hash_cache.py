"""The remembered sha256 of recordings (ingest.hash_cache)."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from ingest.hash_cache import cached_sha256s


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_unchanged_files_are_not_read_again_and_changed_ones_are(tmp_path: Path) -> None:
    files = []
    for k in range(3):
        f = tmp_path / "in" / f"r{k}.mcap"
        f.parent.mkdir(exist_ok=True)
        f.write_bytes(bytes([k]) * 100)
        files.append(f)
    reads: list[Path] = []

    def hash_file(p: Path) -> str:
        reads.append(p)
        return _sha(p)

    def no_error(p: Path, exc: OSError) -> None:
        raise AssertionError(p)

    data = tmp_path / "data"
    first = cached_sha256s(data, files, hash_file, no_error)
    assert first == [(f, _sha(f)) for f in files] and reads == files
    reads.clear()
    assert cached_sha256s(data, files, hash_file, no_error) == first and reads == []
    files[1].write_bytes(b"other bytes")  # rewritten in place: size and mtime change
    st = files[1].stat()
    os.utime(files[1], ns=(st.st_atime_ns, st.st_mtime_ns + 1))
    again = cached_sha256s(data, files, hash_file, no_error)
    assert reads == [files[1]] and again[1] == (files[1], _sha(files[1]))


def test_an_unreadable_file_is_reported_and_a_broken_cache_is_ignored(tmp_path: Path) -> None:
    f = tmp_path / "r.mcap"
    f.write_bytes(b"x")
    data = tmp_path / "data"
    (data / "lake").mkdir(parents=True)
    (data / "lake" / "_source_sha256.json").write_text("{not json")
    errors: list[Path] = []
    out = cached_sha256s(data, [f, tmp_path / "gone.mcap"], _sha,
                         lambda p, exc: errors.append(p))
    assert out == [(f, _sha(f))] and errors == [tmp_path / "gone.mcap"]
