"""DDL generated from :mod:`schemas.warehouse`, numbered migrations and :func:`ensure_schema`.

Versions (recorded in ``schema_version``, one row per applied version):

1. the foundation layout: the contract tables, ``schema_version``, ``procedure_details``,
   ``evaluations`` and the view ``current_segments``.
2. ``model_procedures`` (which procedures each model was trained on), backfilled from the
   ``segments`` already stored: a model's segmented procedures are the ones it was trained on.

After the numbered migrations :func:`ensure_schema` reconciles the database with
``schemas.warehouse``: a table that is missing is created, a column that is missing is added
(``ALTER TABLE … ADD COLUMN``, so rows are kept). A column of the wrong type in a contract table
is an error: the contract never changes a type.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import duckdb

from schemas import warehouse as W
from warehouse.sql import quote, transaction, utcnow


def create_table_sql(table: W.Table) -> str:
    """``CREATE TABLE IF NOT EXISTS`` for one table of :mod:`schemas.warehouse`."""
    cols = [f"{quote(c)} {t}" for c, t in table.columns]
    if table.primary_key:
        cols.append("PRIMARY KEY (" + ", ".join(quote(c) for c in table.primary_key) + ")")
    return f"CREATE TABLE IF NOT EXISTS {quote(table.name)} (\n  " + ",\n  ".join(cols) + "\n)"


def current_segments_view_sql() -> str:
    """The view ``current_segments``: rows of ``segments`` whose model is current."""
    cols = ", ".join(f"s.{quote(c)}" for c in W.SEGMENTS.column_names)
    return (
        f"CREATE OR REPLACE VIEW {quote(W.CURRENT_SEGMENTS_VIEW)} AS SELECT {cols} "
        f"FROM {quote(W.SEGMENTS.name)} s JOIN {quote(W.MODELS.name)} m "
        "ON m.model_id = s.model_id WHERE m.is_current"
    )


def _v1(con: duckdb.DuckDBPyConnection) -> None:
    for table in (*W.CONTRACT_TABLES, W.SCHEMA_VERSION, W.PROCEDURE_DETAILS, W.EVALUATIONS):
        con.execute(create_table_sql(table))
    con.execute(current_segments_view_sql())


def _v2(con: duckdb.DuckDBPyConnection) -> None:
    con.execute(create_table_sql(W.MODEL_PROCEDURES))
    # Backfill: before v2 a model segmented exactly the procedures it was trained on.
    con.execute(
        "INSERT INTO model_procedures (model_id, procedure_id, role) "
        "SELECT DISTINCT s.model_id, s.procedure_id, 'trained' FROM segments s "
        "WHERE NOT EXISTS (SELECT 1 FROM model_procedures mp "
        "WHERE mp.model_id = s.model_id AND mp.procedure_id = s.procedure_id)"
    )


@dataclass(frozen=True)
class Migration:
    version: int
    description: str
    apply: Callable[[duckdb.DuckDBPyConnection], None]


MIGRATIONS: tuple[Migration, ...] = (
    Migration(1, "contract tables, procedure_details, evaluations, current_segments", _v1),
    Migration(2, "model_procedures, backfilled from segments", _v2),
)
CURRENT_VERSION = MIGRATIONS[-1].version


def _table_exists(con: duckdb.DuckDBPyConnection, name: str) -> bool:
    rows = con.execute(
        "SELECT 1 FROM information_schema.tables WHERE table_schema = 'main' "
        "AND table_name = ? AND table_type = 'BASE TABLE'",
        [name],
    ).fetchall()
    return bool(rows)


def schema_version(con: duckdb.DuckDBPyConnection) -> int:
    """The highest applied schema version; 0 for an empty (or pre-versioning) database."""
    if not _table_exists(con, W.SCHEMA_VERSION.name):
        return 0
    rows = con.execute("SELECT coalesce(max(version), 0) FROM schema_version").fetchall()
    return int(rows[0][0])


def _all_columns(con: duckdb.DuckDBPyConnection) -> dict[str, dict[str, str]]:
    """table or view name -> {column: type}, for everything in ``main`` (one query)."""
    out: dict[str, dict[str, str]] = {}
    for t, c, typ in con.execute(
        "SELECT table_name, column_name, data_type FROM information_schema.columns "
        "WHERE table_schema = 'main' ORDER BY table_name, ordinal_position"
    ).fetchall():
        out.setdefault(t, {})[c] = typ
    return out


def missing_tables(con: duckdb.DuckDBPyConnection) -> list[str]:
    """The product's tables this database does not have yet (made by an older tsc-pipeline
    and not opened for writing since: only a writer adds them)."""
    have = _all_columns(con)
    return [t.name for t in W.ALL_TABLES if t.name not in have]


def _reconcile_plan(con: duckdb.DuckDBPyConnection) -> list[str]:
    """Statements that bring the database to the current column lists (empty: up to date)."""
    have = _all_columns(con)
    plan: list[str] = []
    for table in W.ALL_TABLES:
        cols = have.get(table.name)
        if cols is None:
            plan.append(create_table_sql(table))
            continue
        for col, typ in table.columns:
            if col not in cols:
                plan.append(f"ALTER TABLE {quote(table.name)} ADD COLUMN {quote(col)} {typ}")
            elif cols[col] != typ and table in W.CONTRACT_TABLES:
                raise RuntimeError(
                    f"warehouse table {table.name}.{col} has type {cols[col]}, the contract "
                    f"says {typ}: this database was not made by tsc-pipeline"
                )
    view = have.get(W.CURRENT_SEGMENTS_VIEW)
    if plan or view is None or list(view.items()) != list(W.SEGMENTS.columns):
        plan.append(current_segments_view_sql())
    return plan


def ensure_schema(con: duckdb.DuckDBPyConnection, *, target_version: int | None = None) -> int:
    """Create or upgrade every table and view; idempotent. Returns the schema version.

    ``target_version`` (for tests of upgrades) stops after that migration and skips the
    reconciliation with the current column lists.
    """
    target = CURRENT_VERSION if target_version is None else target_version
    if not 1 <= target <= CURRENT_VERSION:
        raise ValueError(f"schema version {target} unknown (current is {CURRENT_VERSION})")
    version = schema_version(con)
    if version > CURRENT_VERSION:
        raise RuntimeError(
            f"the warehouse has schema version {version}, newer than this tsc-pipeline "
            f"({CURRENT_VERSION}): upgrade tsc-pipeline"
        )
    for mig in MIGRATIONS:
        if version < mig.version <= target:
            with transaction(con):
                mig.apply(con)
                con.execute(
                    "INSERT INTO schema_version (version, applied_at) VALUES (?, ?)",
                    [mig.version, utcnow()],
                )
            version = mig.version
    if target_version is None:
        plan = _reconcile_plan(con)
        if plan:  # an up-to-date warehouse is opened without writing anything
            with transaction(con):
                for stmt in plan:
                    con.execute(stmt)
    return version
