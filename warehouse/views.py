"""Views of the Parquet lake inside the warehouse: ``kinematics`` and ``features``.

Each view reads ``<root>/lake/<kind>/*/*/*.parquet`` with hive partitioning, so the partition
columns ``task`` and ``procedure_id`` (always VARCHAR: ids like ``001`` must not become
integers) come first. Paths are absolute. A view's glob is re-read at query time, so files
added later show up; but when the lake has no file yet the view is an empty SELECT with the
right columns, and must be refreshed once files exist or change schema: ``warehouse.writer``
and ``warehouse.reader`` check on every open. Re-creating the ``features`` view reads every
file's footer (``union_by_name``: 0.9 s at 3,000 procedures), so the persistent views carry
the :func:`lake_signature` they were made for (as their comment) and are re-created only when
the lake differs.
"""

from __future__ import annotations

import contextlib
import glob as globmod
import hashlib
import logging
import os
from pathlib import Path

import duckdb
import pyarrow as pa

from schemas import lake as L
from warehouse.sql import quote, sql_literal

_log = logging.getLogger("tsc.warehouse")

KINEMATICS_VIEW = "kinematics"
FEATURES_VIEW = "features"

_ARROW_TO_DUCKDB = {
    pa.int32(): "INTEGER",
    pa.int64(): "BIGINT",
    pa.float64(): "DOUBLE",
    pa.float32(): "FLOAT",
    pa.bool_(): "BOOLEAN",
    pa.string(): "VARCHAR",
}


def _empty_select(schema: pa.Schema | None) -> str:
    cols = [f"CAST(NULL AS VARCHAR) AS {quote(c)}" for c in L.PARTITION_COLUMNS]
    for f in schema or []:
        cols.append(f"CAST(NULL AS {_ARROW_TO_DUCKDB[f.type]}) AS {quote(f.name)}")
    return "SELECT " + ", ".join(cols) + " WHERE false"


def _view_sql(
    name: str, glob: str, schema: pa.Schema | None, temporary: bool, union_by_name: bool,
    files: list[str] | None = None,
) -> str:
    """The view over ``glob``, or over ``files`` only when given (the readable ones)."""
    kind = "TEMP VIEW" if temporary else "VIEW"
    head = f"CREATE OR REPLACE {kind} {quote(name)} AS "
    if (next(globmod.iglob(glob), None) if files is None else files[:1]) in (None, []):
        return head + _empty_select(schema)
    source = sql_literal(glob) if files is None else (
        "[" + ", ".join(sql_literal(f) for f in files) + "]")
    parts = ", ".join(quote(c) for c in L.PARTITION_COLUMNS)
    types = ", ".join(f"{sql_literal(c)}: VARCHAR" for c in L.PARTITION_COLUMNS)
    return (
        head + f"SELECT {parts}, * EXCLUDE ({parts}) FROM read_parquet({source}, "
        f"hive_partitioning = true, hive_types = {{{types}}}"
        + (", union_by_name = true)" if union_by_name else ")")
    )


def _unreadable(con: duckdb.DuckDBPyConnection, files: list[str]) -> list[str]:
    """The lake files among ``files`` whose footer does not read."""
    bad: list[str] = []
    for f in files:
        try:
            con.execute("SELECT count(*) FROM parquet_metadata(?)", [f]).fetchall()
        except duckdb.Error:
            bad.append(f)
    return bad


def _whole_parquet(path: str) -> bool:
    """Whether a file ends as Parquet does (footer length, then ``PAR1``, within the file):
    8 bytes read. Catches the usual damage, a file cut short, in every view: a view that
    binds one file's footer (``kinematics``) would otherwise fail only in the queries that
    reach the cut file."""
    try:
        with open(path, "rb") as fh:
            size = fh.seek(0, os.SEEK_END)
            if size < 12:
                return False
            fh.seek(size - 8)
            tail = fh.read(8)
    except OSError:
        return False
    return tail[4:] == b"PAR1" and 12 + int.from_bytes(tail[:4], "little") <= size


def _create_view(con: duckdb.DuckDBPyConnection, name: str, glob: str,
                 schema: pa.Schema | None, temporary: bool, union_by_name: bool) -> None:
    """Create one lake view; a damaged lake file (cut short, or its footer unreadable) is
    left out of it, with a warning naming it, rather than failing every connection's open or
    every query that reaches it (the run that fits its task sets a damaged kinematics file
    aside and ingests it again)."""
    files = sorted(globmod.glob(glob))
    bad = {f for f in files if not _whole_parquet(f)}
    try:  # over the glob while every file is whole: files added later show up
        con.execute(_view_sql(name, glob, schema, temporary, union_by_name,
                              files=[f for f in files if f not in bad] if bad else None))
    except (duckdb.InvalidInputException, duckdb.IOException):
        unreadable = _unreadable(con, [f for f in files if f not in bad])
        if not unreadable:
            raise
        bad.update(unreadable)
        con.execute(_view_sql(name, glob, schema, temporary, union_by_name,
                              files=[f for f in files if f not in bad]))
    for f in sorted(bad):
        _log.warning("lake file %s cannot be read as Parquet: left out of the %r view", f, name)


def lake_glob(data_root: str | Path, kind: str) -> str:
    """Absolute glob of every lake file of one kind (``kinematics`` or ``features``)."""
    file = {L.KINEMATICS_DIR: L.KINEMATICS_FILE, L.FEATURES_DIR: L.FEATURES_FILE}[kind]
    root = Path(data_root).expanduser().resolve() / L.LAKE_DIR / kind
    return str(root / "*" / "*" / file)


def lake_signature(data_root: str | Path) -> str:
    """Digest of the lake's folders down to the procedure folders: their names and mtimes, and
    the lake's absolute path (the views name it). Lake files are renamed into their procedure
    folder (``ingest.lake``), so adding, replacing or removing one changes the digest; it
    lists folders only, never opens a file (3,000 procedures: ~80 ms). A filesystem with
    coarse mtimes can miss a file replaced within the same tick as the last refresh."""
    base = Path(data_root).expanduser().resolve() / L.LAKE_DIR
    h = hashlib.sha256(str(base).encode())

    def folders(path: str | os.PathLike[str]) -> list[os.DirEntry[str]]:
        try:
            with os.scandir(path) as it:
                return sorted((e for e in it if e.is_dir()), key=lambda e: e.name)
        except OSError:  # absent (an empty lake) or removed meanwhile
            return []

    for kind in (L.KINEMATICS_DIR, L.FEATURES_DIR):
        for task in folders(base / kind):
            for proc in [task, *folders(task.path)]:
                with contextlib.suppress(OSError):
                    h.update(f"{proc.path}:{proc.stat().st_mtime_ns}\n".encode())
    return h.hexdigest()[:32]


_VIEWS = (KINEMATICS_VIEW, FEATURES_VIEW)


def _views_signed(con: duckdb.DuckDBPyConnection, signature: str) -> bool:
    """Whether both persistent lake views were made for the lake as ``signature`` says."""
    rows = con.execute(
        "SELECT count(*) FROM duckdb_views() WHERE NOT temporary AND view_name IN (?, ?) "
        "AND comment = ?", [*_VIEWS, signature]).fetchall()
    return rows[0][0] == len(_VIEWS)


def refresh_lake_views(
    con: duckdb.DuckDBPyConnection, data_root: str | Path, *, temporary: bool = False
) -> None:
    """(Re)create the views ``kinematics`` and ``features`` over ``<data_root>/lake``, unless
    the persistent ones already describe the lake as it is (:func:`lake_signature`).

    ``temporary=True`` makes connection-local views (possible on a read-only connection).
    """
    signature = lake_signature(data_root)
    if _views_signed(con, signature):
        return
    _create_view(con, KINEMATICS_VIEW, lake_glob(data_root, L.KINEMATICS_DIR),
                 L.KINEMATICS_SCHEMA, temporary, union_by_name=False)
    # Kinematics files all have KINEMATICS_SCHEMA: binding reads one footer, not every file's.
    # Feature columns depend on the task's feature builder, so they are unioned by name; an
    # empty features lake exposes only the keys.
    _create_view(con, FEATURES_VIEW, lake_glob(data_root, L.FEATURES_DIR),
                 getattr(L, "FEATURES_SCHEMA", None), temporary, union_by_name=True)
    if not temporary:
        for view in _VIEWS:
            con.execute(f"COMMENT ON VIEW {quote(view)} IS {sql_literal(signature)}")
