"""Opening the DuckDB warehouse file, with a bounded wait when another process holds it.

DuckDB allows one writing process or any number of read-only processes on a database file,
never both: a second opener gets ``Could not set lock on file …``. :func:`connect` turns that
into a bounded wait with backoff and then a :class:`WarehouseBusy` that says what is going on.
"""

from __future__ import annotations

import contextlib
import re
import time
from collections.abc import Iterator
from pathlib import Path

import duckdb

WAREHOUSE_FILE = "warehouse.duckdb"

_PID_RE = re.compile(r"\(PID (\d+)\)")


class WarehouseBusy(RuntimeError):
    """Another process holds the warehouse file (a run publishing, or readers blocking a run)."""

    def __init__(self, message: str, pid: int | None = None) -> None:
        super().__init__(message)
        self.pid = pid


class WarehouseMissing(FileNotFoundError):
    """A read-only open of a warehouse that does not exist yet."""


def warehouse_path(data_root: str | Path) -> Path:
    """Absolute path of ``<data_root>/warehouse.duckdb``."""
    return Path(data_root).expanduser().resolve() / WAREHOUSE_FILE


def _is_lock_conflict(exc: BaseException) -> bool:
    return "Could not set lock on file" in str(exc) or "Conflicting lock" in str(exc)


def _busy_message(path: Path, read_only: bool, waited_s: float, pid: int | None) -> str:
    who = f"process {pid}" if pid is not None else "another process"
    if read_only:
        what = (
            f"the warehouse {path} is held for writing by {who}: a `tsc-pipeline run` is "
            f"publishing its models (waited {waited_s:.1f} s). Try again when it finishes, "
            "or wait longer."
        )
    else:
        what = (
            f"the warehouse {path} is held by {who} (another run publishing, or a query / "
            f"reader keeping it open; waited {waited_s:.1f} s). Let it finish or close it, "
            "then run again."
        )
    return what


def connect(
    data_root: str | Path, *, read_only: bool = False, wait_s: float = 30.0
) -> duckdb.DuckDBPyConnection:
    """Open ``<data_root>/warehouse.duckdb``; retry a lock conflict with backoff up to ``wait_s``.

    Raises :class:`WarehouseMissing` for a read-only open of a warehouse that does not exist,
    :class:`WarehouseBusy` when the lock is still held after ``wait_s`` seconds.
    A write open creates ``data_root`` and the database file if needed (the schema comes from
    :func:`warehouse.ensure_schema`). A read-only open also (re)creates the lake views as
    temporary views, so queries see the lake where it is now.
    """
    path = warehouse_path(data_root)
    if read_only and not path.exists():
        raise WarehouseMissing(
            f"no warehouse at {path}: run `tsc-pipeline run` first (or pass the right --data)"
        )
    if not read_only:
        path.parent.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    delay = 0.05
    while True:
        try:
            con = duckdb.connect(str(path), read_only=read_only)
            break
        except duckdb.ConnectionException as exc:
            # Same process, other mode: DuckDB shares one instance per file and process.
            raise WarehouseBusy(
                f"the warehouse {path} is already open in this process in another mode "
                f"(read_only={not read_only}); close that connection first ({exc})"
            ) from exc
        except duckdb.Error as exc:
            if not _is_lock_conflict(exc):
                raise
            waited = time.monotonic() - start
            if waited >= wait_s:
                m = _PID_RE.search(str(exc))
                pid = int(m.group(1)) if m else None
                raise WarehouseBusy(_busy_message(path, read_only, waited, pid), pid) from exc
            time.sleep(min(delay, max(0.0, wait_s - waited)))
            delay = min(delay * 2, 0.25)
    if read_only:
        from warehouse.views import refresh_lake_views

        with contextlib.suppress(duckdb.Error):
            # Persistent views from the last run stay usable if the lake cannot be read.
            refresh_lake_views(con, path.parent, temporary=True)
    return con


def execute_all(con: duckdb.DuckDBPyConnection, sql: str, params: object = None) -> list[tuple]:
    """Run one statement and fetch all rows (results stream in DuckDB 2: always finish them)."""
    if params is None:
        return con.execute(sql).fetchall()
    return con.execute(sql, params).fetchall()


@contextlib.contextmanager
def transaction(con: duckdb.DuckDBPyConnection) -> Iterator[duckdb.DuckDBPyConnection]:
    """``BEGIN`` … ``COMMIT``; ``ROLLBACK`` on any error (then re-raise)."""
    con.execute("BEGIN TRANSACTION")
    try:
        yield con
    except BaseException:
        # After a failed statement DuckDB may already have aborted the transaction.
        with contextlib.suppress(duckdb.Error):
            con.execute("ROLLBACK")
        raise
    con.execute("COMMIT")
