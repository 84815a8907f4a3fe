"""The sha256 of each recording, remembered by its file's identity, so a night with nothing
new does not read every recording again (3,000 recordings of ~5 MB are 15 GB to hash).

A file's entry is reused while its path, size, inode, mtime_ns and ctime_ns are unchanged (any
write, rename over it or ``touch`` changes one of them; the rule ``git`` uses for its index);
otherwise it is hashed again. The ingest task still checks the sha256 of what it reads, so a
new file is never ingested under a stale hash. Stored as JSON under the data root, written
atomically; an unreadable cache is ignored (every file is hashed, as without one).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

from ingest.atomic import atomic_write_bytes

CACHE_PATH = Path("lake") / "_source_sha256.json"


def file_identity(st: os.stat_result) -> list[int]:
    """What says a file is unchanged without reading it: size, inode, mtime and ctime (ctime
    too: a rewrite that restores the mtime still moves it)."""
    return [st.st_size, st.st_ino, st.st_mtime_ns, st.st_ctime_ns]


def _load(path: Path) -> dict[str, list]:
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def cached_sha256s(data_root: str | os.PathLike[str], files: list[Path],
                   hash_file: Callable[[Path], str],
                   on_error: Callable[[Path, OSError], None]) -> list[tuple[Path, str]]:
    """``(file, sha256)`` for every file that could be read (``on_error`` for the others),
    hashing only files new or changed since the last call; the cache then holds these files."""
    path = Path(data_root) / CACHE_PATH
    old = _load(path)
    new: dict[str, list] = {}
    out: list[tuple[Path, str]] = []
    for f in files:
        try:
            ident = file_identity(f.stat())
            hit = old.get(str(f))
            if isinstance(hit, list) and len(hit) == 2 and hit[0] == ident:
                sha = str(hit[1])
            else:
                sha = hash_file(f)
        except OSError as exc:
            on_error(f, exc)
            continue
        new[str(f)] = [ident, sha]
        out.append((f, sha))
    if new != old:
        atomic_write_bytes(path, json.dumps(new, separators=(",", ":")).encode(),
                           within=data_root)
    return out
