"""Opening the DuckDB warehouse file, with a bounded wait when another process holds it.

DuckDB allows one writing process or any number of read-only processes on a database file,
never both: a second opener gets ``Could not set lock on file …``. :func:`connect` turns that
into a bounded wait with backoff and then a :class:`WarehouseBusy` that says what is going on.

A read-only connection (what ``tsc-pipeline query`` and every reader use) is locked down
(:func:`lock_down`): DuckDB may open files only under ``<data_root>/lake/`` (the lake views'
``read_parquet``), external access is off, extensions are not installed or loaded, and the
configuration is locked so no ``SET`` can undo it. DuckDB's ``allowed_directories`` lets
*writes* into the lake too, so the SQL itself is also checked before it runs
(:func:`warehouse.queries.check_read_only`): only reading statements are accepted.
"""

from __future__ import annotations

import os
import re
import time
from pathlib import Path

import duckdb

from schemas.lake import LAKE_DIR
from warehouse.sql import sql_literal

WAREHOUSE_FILE = "warehouse.duckdb"

_PID_RE = re.compile(r"\(PID (\d+)\)")


#: What a failed warehouse statement raises, for callers outside ``warehouse/`` (which never
#: import duckdb themselves).
DatabaseError = duckdb.Error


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


def require_warehouse(data_root: str | Path) -> Path:
    """The path of ``data_root``'s warehouse; :class:`WarehouseMissing`, naming it, when
    there is none yet (a command that reads one refuses before it creates anything)."""
    path = warehouse_path(data_root)
    if not path.exists():
        raise WarehouseMissing(
            f"no warehouse at {path}: run `tsc-pipeline run` first (or pass the right --data)"
        )
    return path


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
    :func:`warehouse.ensure_schema`). A read-only open is locked down (:func:`lock_down`);
    :func:`warehouse.reader` also refreshes its lake views.
    """
    path = require_warehouse(data_root) if read_only else warehouse_path(data_root)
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
        try:
            lock_down(con, path.parent)
        except BaseException:
            con.close()
            raise
    return con


def _setting(con: duckdb.DuckDBPyConnection, name: str) -> str:
    return str(con.execute("SELECT current_setting(?)", [name]).fetchall()[0][0]).lower()


#: Settings of a locked-down (read-only) connection, applied in this order after
#: ``allowed_directories``; ``lock_configuration`` last, so nothing can be changed back.
LOCKED_SETTINGS: tuple[tuple[str, str], ...] = (
    ("enable_external_access", "false"),
    ("autoinstall_known_extensions", "false"),
    ("autoload_known_extensions", "false"),
    ("lock_configuration", "true"),
)


def lock_down(con: duckdb.DuckDBPyConnection, data_root: str | Path) -> None:
    """Let ``con`` open files only under ``<data_root>/lake/`` (read by the lake views), with
    external access off and the configuration locked (see the module docstring). DuckDB shares
    one instance per file and process: a second read-only connection finds it locked already,
    and is checked instead."""
    if _setting(con, "lock_configuration") == "true":
        if _setting(con, "enable_external_access") != "false":
            raise WarehouseBusy("the warehouse is open in this process with external access "
                                "on; close that connection first")
        return
    lake = str(Path(data_root).expanduser().resolve() / LAKE_DIR) + os.sep
    con.execute(f"SET allowed_directories = [{sql_literal(lake)}]")
    for name, value in LOCKED_SETTINGS:
        con.execute(f"SET {name} = {value}")
