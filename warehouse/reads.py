"""Read-only lookups the reports, the evaluation, ``segment`` and ``export`` need.

Added by the reports part (issue 5) as its own module so that ``warehouse/`` stays the only
place SQL is written without touching ``store.py``. Every function returns dicts keyed by the
column names of :mod:`schemas.warehouse`; ``state_mean``/``state_cov`` come back as lists.
"""

from __future__ import annotations

from typing import Any

import duckdb

from schemas import warehouse as W
from warehouse.schema import quote


def _fetch(con: duckdb.DuckDBPyConnection, sql: str, params: list[Any]) -> list[dict[str, Any]]:
    rows = con.execute(sql, params).fetchall()
    names = [d[0] for d in con.description or []]
    return [dict(zip(names, r, strict=True)) for r in rows]


def _cols(table: W.Table) -> str:
    return ", ".join(quote(c) for c in table.column_names)


def model_row(con: duckdb.DuckDBPyConnection, model_id: str) -> dict[str, Any] | None:
    """The ``models`` row of ``model_id``, or None."""
    rows = _fetch(con, f"SELECT {_cols(W.MODELS)} FROM models WHERE model_id = ?", [model_id])
    return rows[0] if rows else None


def procedure_row(con: duckdb.DuckDBPyConnection, procedure_id: str) -> dict[str, Any] | None:
    """The ``procedures`` row of ``procedure_id``, or None."""
    rows = _fetch(
        con, f"SELECT {_cols(W.PROCEDURES)} FROM procedures WHERE procedure_id = ?",
        [procedure_id],
    )
    return rows[0] if rows else None


def procedure_by_sha256(con: duckdb.DuckDBPyConnection, sha256: str) -> dict[str, Any] | None:
    """The ``procedures`` row whose source has this sha256, or None."""
    rows = _fetch(
        con, f"SELECT {_cols(W.PROCEDURES)} FROM procedures WHERE source_sha256 = ?", [sha256]
    )
    return rows[0] if rows else None


def model_clusters(con: duckdb.DuckDBPyConnection, model_id: str) -> list[dict[str, Any]]:
    """Every ``transition_clusters`` row of a model (pruned ones too), by cluster_id."""
    return _fetch(
        con,
        f"SELECT {_cols(W.TRANSITION_CLUSTERS)} FROM transition_clusters WHERE model_id = ? "
        "ORDER BY cluster_id",
        [model_id],
    )


def _model_rows(
    con: duckdb.DuckDBPyConnection, table: W.Table, model_id: str, procedure_id: str | None,
    order_by: str,
) -> list[dict[str, Any]]:
    """Rows of ``table`` under one model, optionally of one procedure, in ``order_by`` order."""
    sql = f"SELECT {_cols(table)} FROM {table.name} WHERE model_id = ?"
    params: list[Any] = [model_id]
    if procedure_id is not None:
        sql += " AND procedure_id = ?"
        params.append(procedure_id)
    return _fetch(con, f"{sql} ORDER BY {order_by}", params)


def model_transitions(
    con: duckdb.DuckDBPyConnection, model_id: str, procedure_id: str | None = None
) -> list[dict[str, Any]]:
    """``transitions`` rows of a model (optionally of one procedure), by procedure and time."""
    return _model_rows(con, W.TRANSITIONS, model_id, procedure_id, "procedure_id, t_ns, frame")


def model_segments(
    con: duckdb.DuckDBPyConnection, model_id: str, procedure_id: str | None = None
) -> list[dict[str, Any]]:
    """``segments`` rows of a model (optionally of one procedure), by procedure and index."""
    return _model_rows(con, W.SEGMENTS, model_id, procedure_id, "procedure_id, segment_index")


def segmented_procedures(con: duckdb.DuckDBPyConnection, model_id: str) -> list[dict[str, Any]]:
    """``procedures`` rows of every procedure the model has segments for, by procedure_id."""
    cols = ", ".join(f"p.{quote(c)}" for c in W.PROCEDURES.column_names)
    return _fetch(
        con,
        f"SELECT {cols} FROM procedures p WHERE p.procedure_id IN "
        "(SELECT DISTINCT procedure_id FROM segments WHERE model_id = ?) ORDER BY p.procedure_id",
        [model_id],
    )


def latest_evaluation(con: duckdb.DuckDBPyConnection, model_id: str) -> dict[str, Any] | None:
    """The most recent ``evaluations`` row of a model, or None."""
    rows = _fetch(
        con,
        f"SELECT {_cols(W.EVALUATIONS)} FROM evaluations WHERE model_id = ? "
        "ORDER BY evaluated_at DESC LIMIT 1",
        [model_id],
    )
    return rows[0] if rows else None
