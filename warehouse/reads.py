"""Every read of the warehouse tables: what the flows decide on (which sources are known,
which tasks to retrain, the current model) and what the reports, the evaluation, ``segment``
and ``export`` show.

Rows come back as dicts keyed by the column names of :mod:`schemas.warehouse`;
``state_mean``/``state_cov`` come back as lists. The writes are in :mod:`warehouse.store`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Any

import duckdb

from schemas import warehouse as W
from warehouse.sql import fetch_dicts, quote


def _cols(table: W.Table) -> str:
    return ", ".join(quote(c) for c in table.column_names)


def model_task(con: duckdb.DuckDBPyConnection, model_id: str) -> str | None:
    """The task of model ``model_id``, or None when there is no such model."""
    rows = con.execute("SELECT task FROM models WHERE model_id = ?", [model_id]).fetchall()
    return rows[0][0] if rows else None


def model_row(con: duckdb.DuckDBPyConnection, model_id: str) -> dict[str, Any] | None:
    """The ``models`` row of ``model_id``, or None."""
    rows = fetch_dicts(con, f"SELECT {_cols(W.MODELS)} FROM models WHERE model_id = ?", [model_id])
    return rows[0] if rows else None


def procedure_row(con: duckdb.DuckDBPyConnection, procedure_id: str) -> dict[str, Any] | None:
    """The ``procedures`` row of ``procedure_id``, or None."""
    rows = fetch_dicts(
        con, f"SELECT {_cols(W.PROCEDURES)} FROM procedures WHERE procedure_id = ?",
        [procedure_id],
    )
    return rows[0] if rows else None


def procedure_by_sha256(con: duckdb.DuckDBPyConnection, sha256: str) -> dict[str, Any] | None:
    """The ``procedures`` row whose source has this sha256, or None."""
    rows = fetch_dicts(
        con, f"SELECT {_cols(W.PROCEDURES)} FROM procedures WHERE source_sha256 = ?", [sha256]
    )
    return rows[0] if rows else None


def model_clusters(con: duckdb.DuckDBPyConnection, model_id: str) -> list[dict[str, Any]]:
    """Every ``transition_clusters`` row of a model (pruned ones too), by cluster_id."""
    return fetch_dicts(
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
    return fetch_dicts(con, f"{sql} ORDER BY {order_by}", params)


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


def segmented_procedures(con: duckdb.DuckDBPyConnection, model_id: str, *,
                         annotated_only: bool = False) -> list[dict[str, Any]]:
    """``procedures`` rows of every procedure the model has segments for, by procedure_id;
    with ``annotated_only``, not those whose ingest found no gesture annotation
    (``procedure_details.has_annotations`` false; unknown counts as annotated), so an
    evaluation on a fleet with a few annotated recordings reads only their lake files."""
    cols = ", ".join(f"p.{quote(c)}" for c in W.PROCEDURES.column_names)
    annotated = (" AND coalesce((SELECT d.has_annotations FROM procedure_details d "
                 "WHERE d.procedure_id = p.procedure_id), true)") if annotated_only else ""
    return fetch_dicts(
        con,
        f"SELECT {cols} FROM procedures p WHERE p.procedure_id IN "
        "(SELECT DISTINCT procedure_id FROM segments WHERE model_id = ?)"
        f"{annotated} ORDER BY p.procedure_id",
        [model_id],
    )


def latest_evaluation(con: duckdb.DuckDBPyConnection, model_id: str) -> dict[str, Any] | None:
    """The most recent ``evaluations`` row of a model, or None."""
    rows = fetch_dicts(
        con,
        f"SELECT {_cols(W.EVALUATIONS)} FROM evaluations WHERE model_id = ? "
        "ORDER BY evaluated_at DESC LIMIT 1",
        [model_id],
    )
    return rows[0] if rows else None


def latest_evaluation_switches(con: duckdb.DuckDBPyConnection,
                               model_id: str) -> list[dict[str, Any]]:
    """The ``evaluation_switches`` rows of a model's most recent evaluation, most frequent
    gesture pair first."""
    return fetch_dicts(
        con,
        f"SELECT {_cols(W.EVALUATION_SWITCHES)} FROM evaluation_switches WHERE model_id = ? "
        "AND evaluated_at = (SELECT max(evaluated_at) FROM evaluations WHERE model_id = ?) "
        "ORDER BY n_switches DESC, before_gesture, after_gesture",
        [model_id, model_id],
    )


def latest_evaluation_clusters(con: duckdb.DuckDBPyConnection,
                               model_id: str) -> list[dict[str, Any]]:
    """The ``evaluation_clusters`` rows of a model's most recent evaluation, by cluster id."""
    return fetch_dicts(
        con,
        f"SELECT {_cols(W.EVALUATION_CLUSTERS)} FROM evaluation_clusters WHERE model_id = ? "
        "AND evaluated_at = (SELECT max(evaluated_at) FROM evaluations WHERE model_id = ?) "
        "ORDER BY cluster_id",
        [model_id, model_id],
    )


def latest_cluster_stability(con: duckdb.DuckDBPyConnection,
                             model_id: str) -> list[dict[str, Any]]:
    """The ``cluster_stability`` rows of a model's most recent stability assessment, by
    cluster id (empty when never assessed)."""
    return fetch_dicts(
        con,
        f"SELECT {_cols(W.CLUSTER_STABILITY)} FROM cluster_stability WHERE model_id = ? "
        "AND assessed_at = (SELECT max(assessed_at) FROM cluster_stability WHERE model_id = ?) "
        "ORDER BY cluster_id",
        [model_id, model_id],
    )


def known_sources(con: duckdb.DuckDBPyConnection) -> tuple[set[str], dict[str, str]]:
    """(sha256 of every stored procedure, procedure_id -> sha256) for ingest's skip test."""
    rows = con.execute("SELECT procedure_id, source_sha256 FROM procedures").fetchall()
    by_id = {pid: sha for pid, sha in rows if sha is not None}
    return set(by_id.values()), by_id


def ingested_lake_keys(con: duckdb.DuckDBPyConnection) -> dict[str, tuple[str, str]]:
    """source sha256 -> (task, procedure_id) of every stored procedure: where the lake file of
    a recording already ingested should be."""
    rows = con.execute("SELECT source_sha256, task, procedure_id FROM procedures "
                       "WHERE source_sha256 IS NOT NULL").fetchall()
    return {sha: (task, pid) for sha, task, pid in rows}


def procedures_for_task(con: duckdb.DuckDBPyConnection, task: str) -> list[dict[str, Any]]:
    """Every procedure row of ``task`` (dicts of the ``procedures`` columns), by procedure_id."""
    return fetch_dicts(
        con, "SELECT * FROM procedures WHERE task = ? ORDER BY procedure_id", [task]
    )


def tasks_with_new_procedures(con: duckdb.DuckDBPyConnection) -> list[str]:
    """Tasks having procedures their current model was neither trained on nor excluded from
    (:func:`warehouse.record_exclusions`), or no model yet."""
    rows = con.execute(
        "SELECT DISTINCT p.task FROM procedures p "
        "LEFT JOIN models m ON m.task = p.task AND m.is_current "
        "LEFT JOIN model_procedures mp ON mp.model_id = m.model_id "
        "AND mp.procedure_id = p.procedure_id AND mp.role IN ('trained', 'excluded') "
        "WHERE mp.procedure_id IS NULL ORDER BY p.task"
    ).fetchall()
    return [r[0] for r in rows]


def tasks_with_other_params(
    con: duckdb.DuckDBPyConnection, params: dict[str, Any], keys: Sequence[str]
) -> list[str]:
    """Tasks whose current model's ``params`` differ from ``params`` on any of ``keys``."""
    return [task for task, stored in _current_params(con).items()
            if any(stored.get(k) != params.get(k) for k in keys)]


def _current_params(con: duckdb.DuckDBPyConnection) -> dict[str, dict[str, Any]]:
    """Task -> its current model's ``params`` (parsed from JSON), by task."""
    rows = con.execute("SELECT task, params FROM models WHERE is_current ORDER BY task").fetchall()
    return {task: json.loads(raw) if isinstance(raw, str) else dict(raw or {})
            for task, raw in rows}


def current_lake_rates(con: duckdb.DuckDBPyConnection) -> dict[str, float]:
    """Task -> the lake rate (Hz, ``params["rate_hz"]``) its current model was fitted at,
    for every task whose current model records one."""
    return {task: float(p["rate_hz"]) for task, p in _current_params(con).items()
            if p.get("rate_hz") is not None}


def current_model_ids(con: duckdb.DuckDBPyConnection) -> dict[str, str]:
    """Task -> the model_id of its current model, for every task that has one."""
    rows = con.execute("SELECT task, model_id FROM models WHERE is_current ORDER BY task")
    return {t: m for t, m in rows.fetchall()}


def unevaluated_current_models(con: duckdb.DuckDBPyConnection) -> dict[str, str]:
    """Task -> model_id of each current model that was never evaluated although it segments
    an annotated procedure (unknown counts as annotated, as in :func:`segmented_procedures`):
    what a run killed between publishing and scoring left unscored."""
    rows = con.execute(
        "SELECT m.task, m.model_id FROM models m WHERE m.is_current "
        "AND NOT EXISTS (SELECT 1 FROM evaluations e WHERE e.model_id = m.model_id) "
        "AND EXISTS (SELECT 1 FROM segments s WHERE s.model_id = m.model_id AND coalesce("
        "(SELECT d.has_annotations FROM procedure_details d "
        "WHERE d.procedure_id = s.procedure_id), true)) ORDER BY m.task")
    return {t: m for t, m in rows.fetchall()}


def model_before(con: duckdb.DuckDBPyConnection, model_id: str) -> str | None:
    """The model of the same task trained last before ``model_id`` (the one it replaced, as a
    run names it), or None."""
    rows = con.execute(
        "SELECT o.model_id FROM models o JOIN models m ON o.task = m.task "
        "AND o.trained_at < m.trained_at WHERE m.model_id = ? "
        "ORDER BY o.trained_at DESC, o.model_id LIMIT 1", [model_id]).fetchall()
    return rows[0][0] if rows else None


def current_model(con: duckdb.DuckDBPyConnection, task: str) -> dict[str, Any] | None:
    """The current model row of ``task`` (``params`` parsed from JSON), or None."""
    rows = fetch_dicts(con, "SELECT * FROM models WHERE task = ? AND is_current", [task])
    if not rows:
        return None
    row = rows[0]
    if isinstance(row.get("params"), str):
        row["params"] = json.loads(row["params"])
    return row


def model_procedure_ids(
    con: duckdb.DuckDBPyConnection, model_id: str, role: str | None = "trained"
) -> list[str]:
    """Procedure ids a model was trained on (``role='trained'``), applied to, or both (None)."""
    sql = "SELECT procedure_id FROM model_procedures WHERE model_id = ?"
    params: list[Any] = [model_id]
    if role is not None:
        sql += " AND role = ?"
        params.append(role)
    return [r[0] for r in con.execute(sql + " ORDER BY procedure_id", params).fetchall()]
