"""Who may use a data root when: the run lock and the short-lived warehouse writer.

Two levels, because DuckDB allows one writing process or many readers, never both:

* :func:`run_lock` -- one ``tsc-pipeline run`` per data root. ``<data_root>/.run.lock`` is
  locked with ``fcntl.flock(LOCK_EX)`` and holds the owner's pid and start time (JSON) so a
  refused run can name it. The lock belongs to the open file, so when the owner dies (even by
  SIGKILL) the OS releases it: a stale file with a dead pid never blocks anyone. The file is
  never deleted (deleting a flock file races with a process about to lock it).
* :func:`writer` -- a run holds the warehouse's write connection only while it publishes,
  so ``tsc-pipeline query`` (read-only) waits at most a publish, not a whole run.
* :func:`reader` -- its mirror: a read-only, locked-down connection whose lake views are
  refreshed as temporary views.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import fcntl
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path

import duckdb

from warehouse.db import connect
from warehouse.schema import ensure_schema
from warehouse.views import refresh_lake_views

RUN_LOCK_FILE = ".run.lock"


class RunLocked(RuntimeError):
    """Another run holds ``<data_root>/.run.lock``."""

    def __init__(self, message: str, pid: int | None = None) -> None:
        super().__init__(message)
        self.pid = pid


def _read_owner(fd: int) -> dict:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return json.loads(os.read(fd, 4096).decode() or "{}")
    except (OSError, ValueError):
        return {}


def _locked_message(fd: int, root: Path, path: Path, waited: float) -> RunLocked:
    owner = _read_owner(fd)
    pid = owner.get("pid")
    return RunLocked(
        f"another tsc-pipeline run (pid {pid if pid is not None else '?'}, "
        f"started {owner.get('started_at', 'at an unknown time')}) is using "
        f"{root} (lock {path}; waited {waited:.1f} s). Wait for it to finish, "
        "or use another --data directory.",
        pid,
    )


#: Data roots whose run lock a command of this process claimed for its whole length
#: (:func:`claim_run_lock`): :func:`run_lock` on one of them passes at once.
_CLAIMED: set[Path] = set()


@contextlib.contextmanager
def run_lock(data_root: str | Path, wait_s: float = 0.0) -> Iterator[Path]:
    """Hold the data root's run lock; wait up to ``wait_s`` for another run, else RunLocked.
    Exclusive within a process too, unless a command of this process claimed the root
    (:func:`claim_run_lock`): then the claim is the lock, and this passes."""
    root = Path(data_root).expanduser().resolve()
    if root in _CLAIMED:
        yield root / RUN_LOCK_FILE
        return
    root.mkdir(parents=True, exist_ok=True)
    path = root / RUN_LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        start = time.monotonic()
        delay = 0.05
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                waited = time.monotonic() - start
                if waited >= wait_s:
                    raise _locked_message(fd, root, path, waited) from None
                time.sleep(min(delay, max(0.0, wait_s - waited)))
                delay = min(delay * 2, 0.25)
        info = {"pid": os.getpid(), "started_at": dt.datetime.now(dt.UTC).isoformat()}
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        try:
            yield path
        finally:
            os.ftruncate(fd, 0)  # before unlocking: the next owner writes its own pid
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@contextlib.contextmanager
def claim_run_lock(data_root: str | Path) -> Iterator[Path]:
    """Hold the data root's run lock for a whole command (``tsc-pipeline run``), from before
    it starts Prefect: a second run is refused at once (RunLocked) even while the first is
    still starting, where the flow alone would take the lock only after Prefect's start-up.
    The flow's own :func:`run_lock` in this process then passes."""
    root = Path(data_root).expanduser().resolve()
    with run_lock(root) as path:
        _CLAIMED.add(root)
        try:
            yield path
        finally:
            _CLAIMED.discard(root)


@contextlib.contextmanager
def writer(data_root: str | Path, wait_s: float = 30.0) -> Iterator[duckdb.DuckDBPyConnection]:
    """Open the warehouse for writing (bounded wait), ensure the schema and the lake views,
    yield the connection, close it (also on error)."""
    con = connect(data_root, read_only=False, wait_s=wait_s)
    try:
        ensure_schema(con)
        refresh_lake_views(con, data_root)
        yield con
    finally:
        con.close()


@contextlib.contextmanager
def reader(data_root: str | Path, wait_s: float = 10.0) -> Iterator[duckdb.DuckDBPyConnection]:
    """Open the warehouse read-only (bounded wait for a publish), (re)create the lake views as
    temporary views so queries see the lake where it is now, yield the connection, close it."""
    con = connect(data_root, read_only=True, wait_s=wait_s)
    try:
        with contextlib.suppress(duckdb.Error):
            # Persistent views from the last run stay usable if the lake cannot be read.
            refresh_lake_views(con, data_root, temporary=True)
        yield con
    finally:
        con.close()
