"""Writing the warehouse tables: procedures, rejections, models, evaluations (the reads are
in :mod:`warehouse.reads`).

Every write is one short transaction. Rows come in as dicts keyed by the column names of
:mod:`schemas.warehouse` (or pyarrow tables with those columns) and go in as one arrow table
per table (``INSERT … SELECT`` from a registered arrow table), never row by row.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import duckdb
import numpy as np
import pyarrow as pa

from schemas import warehouse as W
from warehouse.reads import model_task
from warehouse.sql import fetch_dicts, pause_for_tests, quote, transaction, utcnow

Rows = Sequence[Mapping[str, Any]] | pa.Table

# Test hook: seconds to sleep inside publish_model's transaction (between inserts), so a test
# can kill the process mid-publish.
TEST_SLEEP_ENV = "TSC_TEST_SLEEP_IN_PUBLISH"

_DUCK_TO_ARROW: dict[str, pa.DataType] = {
    "VARCHAR": pa.string(),
    "JSON": pa.string(),
    "BIGINT": pa.int64(),
    "INTEGER": pa.int32(),
    "DOUBLE": pa.float64(),
    "BOOLEAN": pa.bool_(),
    "TIMESTAMP": pa.timestamp("us"),
    "DOUBLE[]": pa.list_(pa.float64()),
    "VARCHAR[]": pa.list_(pa.string()),
}
_SHA256_RE = re.compile(r"^[0-9a-f]{64}$")


def arrow_schema(table: W.Table) -> pa.Schema:
    """The pyarrow schema matching a warehouse table's columns."""
    return pa.schema([pa.field(c, _DUCK_TO_ARROW[t]) for c, t in table.columns])


def _py_value(value: Any, duck_type: str) -> Any:
    """Normalise one Python value for a column (numpy scalars/arrays, dict params, datetimes)."""
    if value is None:
        return None
    if duck_type.endswith("[]"):
        if isinstance(value, str):
            raise TypeError(f"expected a list, got the string {value!r}")
        if duck_type == "DOUBLE[]":
            # state_cov may come as a (d, d) matrix: stored row-major.
            return np.asarray(value, dtype=np.float64).ravel().tolist()
        return [None if v is None else str(v) for v in value]
    if duck_type == "JSON":
        return value if isinstance(value, str) else json.dumps(value, default=_json_default)
    if duck_type == "TIMESTAMP":
        if isinstance(value, str):
            value = dt.datetime.fromisoformat(value)
        if isinstance(value, dt.datetime) and value.tzinfo is not None:
            value = value.astimezone(dt.UTC).replace(tzinfo=None)
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)


def to_arrow(
    table: W.Table,
    rows: Rows,
    *,
    what: str,
    required: Iterable[str] = (),
) -> pa.Table:
    """Rows (dicts or an arrow table) -> an arrow table with exactly ``table``'s columns.

    Unknown columns and missing ``required`` columns raise ValueError naming ``what``; other
    missing columns become NULL.
    """
    schema = arrow_schema(table)
    known = set(table.column_names)
    if isinstance(rows, pa.Table):
        names = set(rows.column_names)
        _check_names(names, known, set(required), what)
        cols = []
        for f in schema:
            if f.name in names:
                try:
                    cols.append(rows.column(f.name).cast(f.type))
                except (pa.ArrowInvalid, pa.ArrowNotImplementedError, TypeError) as exc:
                    raise ValueError(f"{what}: column {f.name} cannot be {f.type}: {exc}") from exc
            else:
                cols.append(pa.nulls(rows.num_rows, f.type))
        return pa.Table.from_arrays(cols, schema=schema)
    rows = list(rows)
    for i, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise ValueError(f"{what}: row {i} is a {type(row).__name__}, expected a dict")
        _check_names(set(row), known, set(required), f"{what} row {i}")
    arrays = []
    for (col, typ), f in zip(table.columns, schema, strict=True):
        try:
            values = [_py_value(row.get(col), typ) for row in rows]
            arrays.append(pa.array(values, type=f.type))
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError) as exc:
            raise ValueError(f"{what}: column {col} ({typ}): {exc}") from exc
    return pa.Table.from_arrays(arrays, schema=schema)


def _check_names(names: set[str], known: set[str], required: set[str], what: str) -> None:
    unknown = sorted(names - known)
    if unknown:
        raise ValueError(f"{what}: unknown column(s) {unknown}; expected {sorted(known)}")
    missing = sorted(required - names)
    if missing:
        raise ValueError(f"{what}: missing column(s) {missing}")


def _insert(con: duckdb.DuckDBPyConnection, table: W.Table, data: pa.Table) -> None:
    """Bulk insert an arrow table (columns of ``table``) via a registered view."""
    if data.num_rows == 0:
        return
    cols = ", ".join(quote(c) for c in table.column_names)
    if data.num_rows == 1:
        # One row (a procedure, a rejection): binding parameters is cheaper than registering.
        marks = ", ".join("?" for _ in table.columns)
        row = data.to_pylist()[0]
        con.execute(f"INSERT INTO {quote(table.name)} ({cols}) VALUES ({marks})",
                    [row[c] for c in table.column_names])
        return
    name = f"_tsc_insert_{table.name}"
    con.register(name, data)
    try:
        con.execute(f"INSERT INTO {quote(table.name)} ({cols}) SELECT {cols} FROM {name}")
    finally:
        con.unregister(name)


# --- procedures and rejections -------------------------------------------------------------


def _check_sha(sha: Any, what: str) -> str | None:
    if sha is None:
        return None
    s = str(sha).lower()
    if not _SHA256_RE.match(s):
        raise ValueError(f"{what}: source_sha256 {sha!r} is not a hex sha256 digest")
    return s


def record_procedure(
    con: duckdb.DuckDBPyConnection,
    procedure_row: Mapping[str, Any],
    details_row: Mapping[str, Any] | None = None,
) -> None:
    """Insert or replace one procedure (by ``procedure_id``) and its details, in one transaction.

    ``procedure_row`` is keyed by ``schemas.warehouse.PROCEDURES`` columns (``procedure_id``,
    ``task``, ``status`` required; ``ingested_at`` defaults to now, UTC). ``details_row`` by
    ``PROCEDURE_DETAILS`` columns; replacing a procedure replaces (or drops) its details.
    """
    row = dict(procedure_row)
    pid = row.get("procedure_id")
    what = f"procedure {pid!r}"
    for key in ("procedure_id", "task"):
        if not row.get(key):
            raise ValueError(f"{what}: {key} is required")
    if row.get("status") not in W.PROCEDURE_STATUSES:
        raise ValueError(
            f"{what}: status {row.get('status')!r} is not one of {list(W.PROCEDURE_STATUSES)}"
        )
    row["source_sha256"] = _check_sha(row.get("source_sha256"), what)
    start, end = row.get("start_ns"), row.get("end_ns")
    if start is not None and end is not None and int(start) > int(end):
        raise ValueError(f"{what}: start_ns {start} is after end_ns {end}")
    if row.get("ingested_at") is None:
        row["ingested_at"] = utcnow()
    data = to_arrow(W.PROCEDURES, [row], what=what, required=("procedure_id", "task", "status"))
    details = None
    if details_row is not None:
        d = dict(details_row)
        if d.setdefault("procedure_id", pid) != pid:
            raise ValueError(
                f"{what}: details row is for procedure {d['procedure_id']!r}, not {pid!r}"
            )
        details = to_arrow(W.PROCEDURE_DETAILS, [d], what=f"{what} details")
    with transaction(con):
        con.execute("DELETE FROM procedures WHERE procedure_id = ?", [pid])
        con.execute("DELETE FROM procedure_details WHERE procedure_id = ?", [pid])
        # A file rejected before and read now (--task, --retry-rejected) is no longer one
        # "that could not be used".
        con.execute("DELETE FROM rejected_recordings WHERE source_sha256 = ?",
                    [row["source_sha256"]])
        _insert(con, W.PROCEDURES, data)
        if details is not None:
            _insert(con, W.PROCEDURE_DETAILS, details)


def record_rejection(con: duckdb.DuckDBPyConnection, row: Mapping[str, Any]) -> bool:
    """Record a rejected file; returns False (and writes nothing) when these bytes (same
    ``source_sha256``; same ``source_uri`` and reason when the digest is unknown) were already
    rejected."""
    r = dict(row)
    what = f"rejection of {r.get('source_uri')!r}"
    if not r.get("source_uri"):
        raise ValueError(f"{what}: source_uri is required")
    if r.get("reason") not in W.REJECTION_REASONS:
        raise ValueError(
            f"{what}: reason {r.get('reason')!r} is not one of {list(W.REJECTION_REASONS)}"
        )
    r["source_sha256"] = _check_sha(r.get("source_sha256"), what)
    if r.get("rejected_at") is None:
        r["rejected_at"] = utcnow()
    data = to_arrow(W.REJECTED_RECORDINGS, [r], what=what, required=("source_uri", "reason"))
    with transaction(con):
        if r["source_sha256"] is not None:
            seen = con.execute(
                "SELECT count(*) FROM rejected_recordings WHERE source_sha256 = ?",
                [r["source_sha256"]],
            ).fetchall()
        else:
            seen = con.execute(
                "SELECT count(*) FROM rejected_recordings WHERE source_sha256 IS NULL "
                "AND source_uri = ? AND reason = ?",
                [r["source_uri"], r["reason"]],
            ).fetchall()
        if seen[0][0]:
            return False
        _insert(con, W.REJECTED_RECORDINGS, data)
    return True


# --- models --------------------------------------------------------------------------------


def _fill(rows: list[dict], key: str, value: Any, what: str) -> None:
    for i, r in enumerate(rows):
        if r.get(key) is None:
            r[key] = value
        elif r[key] != value:
            raise ValueError(f"{what} row {i}: {key} is {r[key]!r}, expected {value!r}")


def _check_procedure_segmentation(
    proc: Mapping[str, Any],
    segs: list[dict],
    trans: list[dict],
    cluster_ids: set[int],
) -> None:
    """Check one procedure's transitions and segments against the contract (ValueError);
    fill the segments' missing ``duration_s``."""
    what = f"procedure {proc['procedure_id']!r}"
    start_ns, end_ns = proc.get("start_ns"), proc.get("end_ns")
    if start_ns is None or end_ns is None:
        raise ValueError(f"{what}: no start_ns/end_ns in the procedures table")
    for t in trans:
        _check_transition(what, t, start_ns, end_ns, cluster_ids)
    if not segs:
        raise ValueError(f"{what}: no segments")
    segs = sorted(segs, key=lambda s: (s.get("segment_index") is None, s.get("segment_index")))
    _check_span(what, segs, start_ns, end_ns)
    for i, s in enumerate(segs):
        _check_segment(what, i, s, single_instant=len(segs) == 1 and start_ns == end_ns,
                       cluster_ids=cluster_ids)
    for i, (a, b) in enumerate(zip(segs, segs[1:], strict=False)):
        _check_join(what, i, a, b)
    inner = [s["start_ns"] for s in segs[1:]]
    kept = sorted({t["t_ns"] for t in trans if t.get("status") == W.TRANSITION_KEPT})
    if inner != kept:
        raise ValueError(
            f"{what}: the inner segment boundaries {inner} are not its kept transitions {kept}"
        )
    for s in segs:
        if s.get("duration_s") is None:
            s["duration_s"] = (s["end_ns"] - s["start_ns"]) / 1e9


def _check_transition(
    what: str, t: Mapping[str, Any], start_ns: int, end_ns: int, cluster_ids: set[int]
) -> None:
    """A transition's status and cluster agree, and it lies in the procedure's span."""
    status, cid = t.get("status"), t.get("cluster_id")
    if status not in W.TRANSITION_STATUSES:
        raise ValueError(
            f"{what}: transition status {status!r} not in {list(W.TRANSITION_STATUSES)}"
        )
    if status == W.TRANSITION_KEPT and cid is None:
        raise ValueError(f"{what}: kept transition at t_ns={t.get('t_ns')} has no cluster_id")
    if status != W.TRANSITION_KEPT and cid is not None:
        raise ValueError(
            f"{what}: {status} transition at t_ns={t.get('t_ns')} has cluster_id {cid}; "
            "cluster_id must be NULL unless kept"
        )
    if cid is not None and cid not in cluster_ids:
        raise ValueError(f"{what}: transition cluster_id {cid} is not a cluster of the model")
    if t.get("t_ns") is None or not start_ns <= t["t_ns"] <= end_ns:
        raise ValueError(
            f"{what}: transition t_ns={t.get('t_ns')} outside [{start_ns}, {end_ns}]"
        )


def _check_span(what: str, segs: list[dict], start_ns: int, end_ns: int) -> None:
    """Segments (sorted) count from 0 and span the procedure, open at both ends."""
    idx = [s.get("segment_index") for s in segs]
    if idx != list(range(len(segs))):
        raise ValueError(f"{what}: segment_index must count 0..{len(segs) - 1}, got {idx}")
    if segs[0]["start_ns"] != start_ns:
        raise ValueError(
            f"{what}: first segment starts at {segs[0]['start_ns']}, the procedure at {start_ns}"
        )
    if segs[-1]["end_ns"] != end_ns:
        raise ValueError(
            f"{what}: last segment ends at {segs[-1]['end_ns']}, the procedure at {end_ns}"
        )
    if segs[0].get("start_cluster_id") is not None:
        raise ValueError(f"{what}: first segment's start_cluster_id must be NULL")
    if segs[-1].get("end_cluster_id") is not None:
        raise ValueError(f"{what}: last segment's end_cluster_id must be NULL")


def _check_segment(
    what: str, i: int, s: Mapping[str, Any], *, single_instant: bool, cluster_ids: set[int]
) -> None:
    """One segment on its own: bounds, frames, duration, clusters. ``single_instant``: the
    procedure's only segment, of a procedure that starts and ends at the same time."""
    if s.get("start_ns") is None or s.get("end_ns") is None:
        raise ValueError(f"{what}: segment {i} has no start_ns/end_ns")
    if not (s["start_ns"] < s["end_ns"] or single_instant):
        raise ValueError(
            f"{what}: segment {i} is empty or reversed: [{s['start_ns']}, {s['end_ns']})"
        )
    sf, ef = s.get("start_frame"), s.get("end_frame")
    if sf is not None and ef is not None and sf > ef:
        raise ValueError(f"{what}: segment {i} start_frame {sf} > end_frame {ef}")
    d = s.get("duration_s")
    if d is not None and (not math.isfinite(d) or d < 0):
        raise ValueError(f"{what}: segment {i} duration_s {d} is not a finite duration")
    for key in ("start_cluster_id", "end_cluster_id"):
        cid = s.get(key)
        if cid is not None and cid not in cluster_ids:
            raise ValueError(f"{what}: segment {i} {key} {cid} is not a cluster of the model")


def _check_join(what: str, i: int, a: Mapping[str, Any], b: Mapping[str, Any]) -> None:
    """Segment ``i`` (``a``) ends where segment ``i + 1`` (``b``) starts, in time, frame and
    cluster."""
    if a["end_ns"] != b["start_ns"]:
        raise ValueError(
            f"{what}: segment {i} ends at {a['end_ns']} but segment {i + 1} starts at "
            f"{b['start_ns']} (segments must be contiguous)"
        )
    if a.get("end_frame") is not None and a.get("end_frame") != b.get("start_frame"):
        raise ValueError(
            f"{what}: segment {i} end_frame {a['end_frame']} != segment {i + 1} "
            f"start_frame {b.get('start_frame')}"
        )
    if a.get("end_cluster_id") != b.get("start_cluster_id"):
        raise ValueError(
            f"{what}: boundary {i}/{i + 1}: end_cluster_id {a.get('end_cluster_id')} != "
            f"start_cluster_id {b.get('start_cluster_id')}"
        )


def _group(rows: list[dict], key: str) -> dict[Any, list[dict]]:
    out: dict[Any, list[dict]] = {}
    for r in rows:
        out.setdefault(r.get(key), []).append(r)
    return out


def _procedures_by_id(
    con: duckdb.DuckDBPyConnection, procedure_ids: Sequence[str]
) -> dict[str, dict]:
    if not procedure_ids:
        return {}
    con.register("_tsc_ids", pa.table({"procedure_id": pa.array(list(procedure_ids), pa.string())}))
    try:
        rows = fetch_dicts(
            con,
            "SELECT p.procedure_id, p.task, p.start_ns, p.end_ns FROM procedures p "
            "JOIN _tsc_ids i ON i.procedure_id = p.procedure_id",
        )
    finally:
        con.unregister("_tsc_ids")
    return {r["procedure_id"]: r for r in rows}


def _segment_procedures(
    con: duckdb.DuckDBPyConnection,
    model_id: str,
    task: str,
    procedure_ids: Sequence[str],
    cluster_ids: set[int],
    transitions: Rows,
    segments: Rows,
) -> tuple[pa.Table, pa.Table]:
    """Validate transitions and segments of ``procedure_ids`` under a model; arrow tables out."""
    ids = list(procedure_ids)
    if len(set(ids)) != len(ids):
        raise ValueError(f"model {model_id!r}: procedure_ids has duplicates")
    procs = _procedures_by_id(con, ids)
    missing = [p for p in ids if p not in procs]
    if missing:
        raise ValueError(f"model {model_id!r}: procedure(s) {missing} not in the procedures table")
    other = [p for p in ids if procs[p]["task"] != task]
    if other:
        raise ValueError(f"model {model_id!r} of task {task!r}: procedure(s) {other} are of "
                         "another task")
    trans = to_arrow(W.TRANSITIONS, transitions, what="transitions",
                     required=set(W.TRANSITIONS.column_names) - {"model_id"}).to_pylist()
    segs = to_arrow(W.SEGMENTS, segments, what="segments",
                    required=set(W.SEGMENTS.column_names) - {"model_id", "task", "duration_s"}
                    ).to_pylist()
    _fill(trans, "model_id", model_id, "transitions")
    _fill(segs, "model_id", model_id, "segments")
    _fill(segs, "task", task, "segments")
    idset = set(ids)
    for name, rows in (("transitions", trans), ("segments", segs)):
        stray = sorted({str(r.get("procedure_id")) for r in rows} - idset)
        if stray:
            raise ValueError(f"model {model_id!r}: {name} of procedure(s) {stray} not in "
                             "procedure_ids")
    by_t, by_s = _group(trans, "procedure_id"), _group(segs, "procedure_id")
    for pid in ids:
        _check_procedure_segmentation(procs[pid], by_s.get(pid, []), by_t.get(pid, []),
                                      cluster_ids)
    return (
        to_arrow(W.TRANSITIONS, trans, what="transitions"),
        to_arrow(W.SEGMENTS, segs, what="segments"),
    )


def _check_one_current(con: duckdb.DuckDBPyConnection, task: str) -> None:
    (n,) = con.execute(
        "SELECT count(*) FROM models WHERE task = ? AND is_current", [task]
    ).fetchall()[0]
    if n > 1:
        raise RuntimeError(f"task {task!r} would have {n} current models")


def _complete_model_row(m: dict[str, Any], ids: list[str], what: str) -> bool:
    """Fill a model row's defaults (current, trained now, on ``ids``); True when it is to
    become its task's current model."""
    make_current = m.get("is_current") is None or bool(m["is_current"])
    m["is_current"] = make_current
    if m.get("trained_at") is None:
        m["trained_at"] = utcnow()
    if m.get("n_procedures") is None:
        m["n_procedures"] = len(ids)
    elif int(m["n_procedures"]) != len(ids):
        raise ValueError(f"{what}: n_procedures {m['n_procedures']} but {len(ids)} procedure_ids")
    return make_current


def _model_clusters(clusters: Rows, model_id: str, task: str, what: str) -> list[dict]:
    """A model's ``transition_clusters`` rows, filled and checked: unique ids, a time interval
    that is one, a ``d x d`` covariance for a ``d``-dimensional mean."""
    cl = to_arrow(W.TRANSITION_CLUSTERS, clusters, what="transition_clusters",
                  required=set(W.TRANSITION_CLUSTERS.column_names)
                  - {"model_id", "task", "pruned_by", "slot_region", "slot_rank"}
                  ).to_pylist()
    _fill(cl, "model_id", model_id, "transition_clusters")
    _fill(cl, "task", task, "transition_clusters")
    cluster_ids = [c.get("cluster_id") for c in cl]
    if None in cluster_ids or len(set(cluster_ids)) != len(cluster_ids):
        raise ValueError(f"{what}: cluster_id must be set and unique, got {cluster_ids}")
    for c in cl:
        lo, hi = c.get("time_lo_s"), c.get("time_hi_s")
        if lo is not None and hi is not None and lo > hi:
            raise ValueError(f"{what}: cluster {c['cluster_id']} time_lo_s {lo} > time_hi_s {hi}")
        mean, cov = c.get("state_mean"), c.get("state_cov")
        if mean is not None and cov is not None and len(cov) != len(mean) ** 2:
            raise ValueError(
                f"{what}: cluster {c['cluster_id']} state_cov has {len(cov)} values, expected "
                f"{len(mean)}^2 (row-major d x d)"
            )
    return cl


def publish_model(
    con: duckdb.DuckDBPyConnection,
    model_row: Mapping[str, Any],
    clusters: Rows,
    transitions: Rows,
    segments: Rows,
    procedure_ids: Sequence[str],
) -> str:
    """Validate then store a fitted model in ONE transaction; returns its model_id.

    Rows carry the contract columns (``model_id``/``task`` may be left None and are filled from
    the model; ``duration_s`` None is computed from the ns bounds). ``procedure_ids`` are the
    procedures it was trained on; each must have segments covering its span. The new model
    becomes the task's current one (``is_current`` None or True; False stores it without
    flipping). Raises ValueError naming the problem before anything is written.
    """
    m = dict(model_row)
    model_id, task = m.get("model_id"), m.get("task")
    if not model_id or not task:
        raise ValueError("model row: model_id and task are required")
    what = f"model {model_id!r}"
    exists = con.execute("SELECT count(*) FROM models WHERE model_id = ?", [model_id]).fetchall()
    if exists[0][0]:
        raise ValueError(f"{what} is already published")
    ids = list(procedure_ids)
    if not ids:
        raise ValueError(f"{what}: no procedure_ids")
    make_current = _complete_model_row(m, ids, what)
    cl = _model_clusters(clusters, model_id, task, what)
    cluster_ids = [c["cluster_id"] for c in cl]
    if m.get("n_transition_clusters") is None:
        m["n_transition_clusters"] = sum(1 for c in cl if not c.get("pruned"))
    model_tbl = to_arrow(W.MODELS, [m], what=what)
    cl_tbl = to_arrow(W.TRANSITION_CLUSTERS, cl, what="transition_clusters")
    tr_tbl, seg_tbl = _segment_procedures(
        con, model_id, task, ids, set(cluster_ids), transitions, segments
    )
    mp_tbl = to_arrow(
        W.MODEL_PROCEDURES,
        [{"model_id": model_id, "procedure_id": p, "role": "trained"} for p in ids],
        what="model_procedures",
    )
    with transaction(con):
        if make_current:
            con.execute(
                "UPDATE models SET is_current = false WHERE task = ? AND is_current", [task]
            )
        _insert(con, W.MODELS, model_tbl)
        _insert(con, W.TRANSITION_CLUSTERS, cl_tbl)
        pause_for_tests(TEST_SLEEP_ENV, "publish_model between inserts")
        _insert(con, W.TRANSITIONS, tr_tbl)
        _insert(con, W.SEGMENTS, seg_tbl)
        _insert(con, W.MODEL_PROCEDURES, mp_tbl)
        _check_one_current(con, task)
    return str(model_id)


def make_model_current(con: duckdb.DuckDBPyConnection, model_id: str) -> None:
    """Make an already stored model its task's current one again (one transaction).

    Used when a run asks for the parameters of an older model of the same procedures: its rows
    are already in the warehouse, so nothing is re-inserted."""
    task = model_task(con, model_id)
    if task is None:
        raise ValueError(f"model {model_id!r} is not in the warehouse")
    with transaction(con):
        con.execute("UPDATE models SET is_current = false WHERE task = ? AND is_current", [task])
        con.execute("UPDATE models SET is_current = true WHERE model_id = ?", [model_id])
        _check_one_current(con, task)


def add_procedure_segmentation(
    con: duckdb.DuckDBPyConnection,
    model_id: str,
    procedure_id: str,
    transitions: Rows,
    segments: Rows,
) -> None:
    """Store a model's segmentation of one (new) procedure, replacing any earlier one.

    The procedure is recorded in model_procedures with role ``applied`` (unless the model was
    trained on it), so it still counts as new for :func:`tasks_with_new_procedures`.
    """
    task = model_task(con, model_id)
    if task is None:
        raise ValueError(f"model {model_id!r} is not in the warehouse")
    cluster_ids = {
        r[0]
        for r in con.execute(
            "SELECT cluster_id FROM transition_clusters WHERE model_id = ?", [model_id]
        ).fetchall()
    }
    tr_tbl, seg_tbl = _segment_procedures(
        con, model_id, task, [procedure_id], cluster_ids, transitions, segments
    )
    with transaction(con):
        for t in (W.TRANSITIONS, W.SEGMENTS):
            con.execute(
                f"DELETE FROM {quote(t.name)} WHERE model_id = ? AND procedure_id = ?",
                [model_id, procedure_id],
            )
        _insert(con, W.TRANSITIONS, tr_tbl)
        _insert(con, W.SEGMENTS, seg_tbl)
        con.execute(
            "INSERT INTO model_procedures (model_id, procedure_id, role) "
            "SELECT ?, ?, 'applied' WHERE NOT EXISTS (SELECT 1 FROM model_procedures "
            "WHERE model_id = ? AND procedure_id = ?)",
            [model_id, procedure_id, model_id, procedure_id],
        )


def record_evaluation(con: duckdb.DuckDBPyConnection, row: Mapping[str, Any],
                      switches: Sequence[Mapping[str, Any]] = (),
                      clusters: Sequence[Mapping[str, Any]] = ()) -> None:
    """Insert one ``evaluations`` row (``evaluated_at`` defaults to now; ``task`` to the
    model's task) and its ``evaluation_switches`` and ``evaluation_clusters`` rows, which take
    its ``model_id`` and ``evaluated_at``; all or nothing."""
    r = dict(row)
    if not r.get("model_id"):
        raise ValueError("evaluation row: model_id is required")
    if r.get("evaluated_at") is None:
        r["evaluated_at"] = utcnow()
    if r.get("task") is None:
        r["task"] = model_task(con, r["model_id"])
    what = f"evaluation of model {r['model_id']!r}"
    data = to_arrow(W.EVALUATIONS, [r], what=what)
    key = {"model_id": r["model_id"], "evaluated_at": r["evaluated_at"]}
    pairs = to_arrow(W.EVALUATION_SWITCHES, [{**s, **key} for s in switches], what=what)
    by_cluster = to_arrow(W.EVALUATION_CLUSTERS, [{**c, **key} for c in clusters], what=what)
    with transaction(con):
        _insert(con, W.EVALUATIONS, data)
        for table, rows in ((W.EVALUATION_SWITCHES, pairs), (W.EVALUATION_CLUSTERS, by_cluster)):
            if rows.num_rows:
                _insert(con, table, rows)


def record_stability(con: duckdb.DuckDBPyConnection,
                     rows: Sequence[Mapping[str, Any]]) -> None:
    """Insert one stability assessment's ``cluster_stability`` rows (one per kept cluster;
    ``assessed_at`` defaults to now, the same for every row); all or nothing."""
    if not rows:
        return
    models = {r.get("model_id") for r in rows}
    if len(models) != 1 or not next(iter(models)):
        raise ValueError("stability rows: one model_id is required, got "
                         f"{sorted(map(str, models))}")
    at = rows[0].get("assessed_at") or utcnow()
    (model_id,) = models
    data = to_arrow(W.CLUSTER_STABILITY, [{**r, "assessed_at": at} for r in rows],
                    what=f"stability of model {model_id!r}")
    with transaction(con):
        _insert(con, W.CLUSTER_STABILITY, data)
