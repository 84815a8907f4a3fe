"""Atomic file output: the one way the product writes a file another process may read.

A temporary file in the target's directory is written, flushed and fsynced, then renamed over
the target (and the directory fsynced): a crash leaves the old file, the new file, or a stray
``.tmp`` file no reader looks at — never half a file under the real name.
"""

from __future__ import annotations

import contextlib
import os
import re
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

from ingest.paths import path_within

TMP_SUFFIX = ".tmp"
#: The name :func:`atomic_output` gives its temporary file: ``.<name>.<pid>.<12 hex>.tmp``.
_TMP_NAME = re.compile(r"\..+\.\d+\.[0-9a-f]{12}" + re.escape(TMP_SUFFIX))


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # some platforms cannot open directories; the rename is still atomic
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_output(
    path: str | os.PathLike[str], *, exclusive: bool = False,
    within: str | os.PathLike[str] | None = None,
) -> Iterator[BinaryIO]:
    """Yield a binary file whose bytes appear at ``path`` only when the block succeeds.

    ``exclusive=True`` publishes with ``os.link`` instead of ``os.replace``: it raises
    ``FileExistsError`` when ``path`` already exists, so of two concurrent writers of the same
    new file exactly one wins (falls back to ``os.replace`` where hard links are unsupported).
    ``within``: the root the file must stay in (the data root for everything under it):
    ``path`` is resolved and refused with :class:`ingest.paths.UnsafePathError` before any
    folder is created or file opened when it lies elsewhere. None only for a path the user
    named on the command line (a report folder, an export file).
    """
    path = Path(path) if within is None else path_within(within, path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}{TMP_SUFFIX}"
    try:
        with open(tmp, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        if exclusive:
            try:
                os.link(tmp, path)
            except FileExistsError:
                raise
            except OSError:  # no hard links here (some network/FUSE file systems)
                if path.exists():
                    raise FileExistsError(f"{path} already exists") from None
                os.replace(tmp, path)
            finally:
                tmp.unlink(missing_ok=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def atomic_write_bytes(
    path: str | os.PathLike[str], data: bytes, *, exclusive: bool = False,
    within: str | os.PathLike[str] | None = None,
) -> Path:
    """Write ``data`` to ``path`` atomically (``exclusive``, ``within`` as in
    :func:`atomic_output`)."""
    with atomic_output(path, exclusive=exclusive, within=within) as fh:
        fh.write(data)
    return Path(path)


def sweep_stale_temps(root: str | os.PathLike[str]) -> list[Path]:
    """Delete the temporary files :func:`atomic_output` left under ``root`` (a writer killed
    before its rename); returns them. Only for a caller that holds the data root's run lock:
    then no writer of ours is midway through one."""
    removed: list[Path] = []
    for folder, _, names in os.walk(root):
        for name in names:
            if _TMP_NAME.fullmatch(name):
                path = Path(folder) / name
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
                    removed.append(path)
    return removed
