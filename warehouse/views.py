"""Views of the Parquet lake inside the warehouse: ``kinematics`` and ``features``.

Each view reads ``<root>/lake/<kind>/*/*/*.parquet`` with hive partitioning, so the partition
columns ``task`` and ``procedure_id`` (always VARCHAR: ids like ``001`` must not become
integers) come first. Paths are absolute. A view's glob is re-read at query time, so files
added later show up; but when the lake has no file yet the view is an empty SELECT with the
right columns, and must be refreshed once files exist (``warehouse.writer`` and
``warehouse.reader`` do it on every open).
"""

from __future__ import annotations

import glob as globmod
from pathlib import Path

import duckdb
import pyarrow as pa

from schemas import lake as L
from warehouse.sql import quote, sql_literal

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
    name: str, glob: str, schema: pa.Schema | None, temporary: bool, union_by_name: bool
) -> str:
    kind = "TEMP VIEW" if temporary else "VIEW"
    head = f"CREATE OR REPLACE {kind} {quote(name)} AS "
    if not globmod.glob(glob):
        return head + _empty_select(schema)
    parts = ", ".join(quote(c) for c in L.PARTITION_COLUMNS)
    types = ", ".join(f"{sql_literal(c)}: VARCHAR" for c in L.PARTITION_COLUMNS)
    return (
        head + f"SELECT {parts}, * EXCLUDE ({parts}) FROM read_parquet({sql_literal(glob)}, "
        f"hive_partitioning = true, hive_types = {{{types}}}"
        + (", union_by_name = true)" if union_by_name else ")")
    )


def lake_glob(data_root: str | Path, kind: str) -> str:
    """Absolute glob of every lake file of one kind (``kinematics`` or ``features``)."""
    file = {L.KINEMATICS_DIR: L.KINEMATICS_FILE, L.FEATURES_DIR: L.FEATURES_FILE}[kind]
    root = Path(data_root).expanduser().resolve() / L.LAKE_DIR / kind
    return str(root / "*" / "*" / file)


def refresh_lake_views(
    con: duckdb.DuckDBPyConnection, data_root: str | Path, *, temporary: bool = False
) -> None:
    """(Re)create the views ``kinematics`` and ``features`` over ``<data_root>/lake``.

    ``temporary=True`` makes connection-local views (possible on a read-only connection).
    """
    con.execute(
        _view_sql(KINEMATICS_VIEW, lake_glob(data_root, L.KINEMATICS_DIR),
                  L.KINEMATICS_SCHEMA, temporary, union_by_name=False)
    )
    # Kinematics files all have KINEMATICS_SCHEMA: binding reads one footer, not every file's.
    # Feature columns depend on the task's feature builder, so they are unioned by name; an
    # empty features lake exposes only the keys.
    con.execute(
        _view_sql(FEATURES_VIEW, lake_glob(data_root, L.FEATURES_DIR),
                  getattr(L, "FEATURES_SCHEMA", None), temporary, union_by_name=True)
    )
