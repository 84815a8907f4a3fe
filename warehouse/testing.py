"""Small, exact warehouse contents for tests (this package's and other parts').

:func:`segmentation_rows` turns "kept transitions at these seconds" into contract rows;
:func:`populate` fills a warehouse with two tasks, an outdated and a current model, loops,
an outlier procedure and rejections, and returns what it wrote so tests can recompute every
query's answer in Python.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import duckdb

from warehouse.store import publish_model, record_procedure, record_rejection

NS = 1_000_000_000
RATE_HZ = 30


def procedure_row(
    procedure_id: str,
    task: str,
    *,
    start_ns: int,
    duration_s: float,
    operator: str | None = None,
    skill: str | None = None,
    sha: str | None = None,
) -> dict[str, Any]:
    """A ``procedures`` row; the sha256 defaults to one derived from the id."""
    import hashlib

    return {
        "procedure_id": procedure_id,
        "task": task,
        "operator": operator,
        "skill": skill,
        "source_uri": f"/recordings/{procedure_id}.mcap",
        "source_sha256": sha or hashlib.sha256(procedure_id.encode()).hexdigest(),
        "start_ns": start_ns,
        "end_ns": start_ns + int(round(duration_s * NS)),
        "n_frames": int(round(duration_s * RATE_HZ)),
        "status": "ok",
        "ingested_at": None,
    }


def segmentation_rows(
    proc: dict[str, Any],
    kept: Sequence[tuple[float, int]],
    others: Sequence[tuple[float, str]] = (),
) -> tuple[list[dict], list[dict]]:
    """(transitions, segments) rows of one procedure.

    ``kept``: (seconds from start, cluster_id) of its kept transitions, ascending;
    ``others``: (seconds, ``pruned`` | ``compacted``) transitions that bound no segment.
    """
    start, end = proc["start_ns"], proc["end_ns"]

    def t_ns(t_s: float) -> int:
        return start + int(round(t_s * NS))

    def frame(t_s: float) -> int:
        return int(round(t_s * RATE_HZ))

    trans = []
    for k, (t_s, cid) in enumerate(kept):
        trans.append({"procedure_id": proc["procedure_id"], "t_ns": t_ns(t_s), "t_s": t_s,
                      "frame": frame(t_s), "regime_from": k, "regime_to": k + 1,
                      "cluster_id": cid, "status": "kept"})
    for t_s, status in others:
        trans.append({"procedure_id": proc["procedure_id"], "t_ns": t_ns(t_s), "t_s": t_s,
                      "frame": frame(t_s), "regime_from": 0, "regime_to": 1,
                      "cluster_id": None, "status": status})
    bounds_ns = [start] + [t_ns(t) for t, _ in kept] + [end]
    bounds_f = [0] + [frame(t) for t, _ in kept] + [proc["n_frames"]]
    cids: list[int | None] = [None] + [c for _, c in kept] + [None]
    segs = []
    for i in range(len(bounds_ns) - 1):
        segs.append({
            "procedure_id": proc["procedure_id"], "task": proc["task"], "segment_index": i,
            "start_ns": bounds_ns[i], "end_ns": bounds_ns[i + 1],
            "start_frame": bounds_f[i], "end_frame": bounds_f[i + 1],
            "duration_s": (bounds_ns[i + 1] - bounds_ns[i]) / NS,
            "start_cluster_id": cids[i], "end_cluster_id": cids[i + 1],
        })
    return trans, segs


def cluster_rows(task: str, n: int, *, pruned: Sequence[int] = (), d: int = 2,
                 slots: Mapping[int, tuple[int, int]] | None = None) -> list[dict]:
    """``n`` transition_clusters rows (ids 0..n-1) in a ``d``-dimensional state space;
    ``slots``: cluster id -> (slot_region, slot_rank) of those that are slots."""
    slots = slots or {}
    return [
        {"cluster_id": c, "task": task, "state_mean": [float(c)] * d,
         "state_cov": [1.0 if i == j else 0.0 for i in range(d) for j in range(d)],
         "time_lo_s": float(c), "time_hi_s": float(c) + 1.0, "n_transitions": 0,
         "n_procedures": 0, "pruned": c in pruned,
         "slot_region": slots.get(c, (None, None))[0], "slot_rank": slots.get(c, (None, None))[1]}
        for c in range(n)
    ]


@dataclass
class Sample:
    """What :func:`populate` wrote (python copies of the rows)."""

    procedures: list[dict] = field(default_factory=list)
    models: list[dict] = field(default_factory=list)  # model rows, is_current as published
    transitions: dict[str, list[dict]] = field(default_factory=dict)  # model_id -> rows
    segments: dict[str, list[dict]] = field(default_factory=dict)
    rejections: list[dict] = field(default_factory=list)
    slots: dict[str, dict[int, tuple[int, int]]] = field(default_factory=dict)  # model_id ->

    def current(self, task: str) -> str:
        return [m["model_id"] for m in self.models if m["task"] == task][-1]


def publish_rows(
    con: duckdb.DuckDBPyConnection,
    sample: Sample,
    model_id: str,
    task: str,
    specs: dict[str, tuple[Sequence[tuple[float, int]], Sequence[tuple[float, str]]]],
    n_clusters: int,
    slots: Mapping[int, tuple[int, int]] | None = None,
) -> None:
    """Publish a model of ``task`` whose procedures (keys of ``specs``) have the given
    (kept, others) transitions (``slots``: as :func:`cluster_rows`); record what was
    written in ``sample``."""
    procs = {p["procedure_id"]: p for p in sample.procedures}
    trans: list[dict] = []
    segs: list[dict] = []
    for pid, (kept, others) in specs.items():
        t, s = segmentation_rows(procs[pid], kept, others)
        trans += t
        segs += s
    model = {"model_id": model_id, "task": task, "params": {"rho": 0.8, "delta": 0.5},
             "n_regimes": 4}
    publish_model(con, model, cluster_rows(task, n_clusters, slots=slots), trans, segs,
                  list(specs))
    sample.models.append(model)
    sample.slots[model_id] = dict(slots or {})
    sample.transitions[model_id] = [dict(r, model_id=model_id) for r in trans]
    sample.segments[model_id] = [dict(r, model_id=model_id) for r in segs]


def populate(con: duckdb.DuckDBPyConnection) -> Sample:
    """Fill an empty warehouse (schema ensured) with a small, fully known data set.

    suturing: 9 procedures by op_a (novice, loops), op_b (intermediate), op_c (expert);
    ``sut_09`` has 10 segments where the others have 4 (the outlier). An older suturing
    model (``sut_m1``) is superseded by ``sut_m2``. knot_tying: 3 procedures, 3 segments each.
    Three rejections, two reasons (one rejected twice: stored once).
    """
    s = Sample()
    operators = [("op_a", "novice"), ("op_b", "intermediate"), ("op_c", "expert")]
    for i in range(9):
        op, skill = operators[i % 3]
        s.procedures.append(procedure_row(f"sut_{i + 1:02d}", "suturing",
                                          start_ns=(1_700_000_000 + 100 * i) * NS,
                                          duration_s=10.0 + i, operator=op, skill=skill))
    for i in range(3):
        op, skill = operators[i]
        s.procedures.append(procedure_row(f"knot_{i + 1:02d}", "knot_tying",
                                          start_ns=(1_700_010_000 + 100 * i) * NS,
                                          duration_s=6.0, operator=op, skill=skill))
    for p in s.procedures:
        record_procedure(con, p)
    sut_ids = [p["procedure_id"] for p in s.procedures if p["task"] == "suturing"]
    # Outdated model: 2 segments each (must not show in any current_* answer).
    publish_rows(con, s, "sut_m1", "suturing",
                 {pid: ([(5.0, 0)], []) for pid in sut_ids[:4]}, 1)
    specs: dict[str, Any] = {}
    for k, pid in enumerate(sut_ids):
        if pid == "sut_09":
            kept = [(1.0 + j, j % 3) for j in range(9)]
        else:
            kept = [(2.0, 0), (4.0, 1), (6.0, 2)]
        others: list[tuple[float, str]] = [(3.5, "pruned")]
        if k % 3 == 0:  # op_a loops: compacted transitions at 4.5 s and 5 s (-> next at 6 s)
            others += [(4.5, "compacted"), (5.0, "compacted")]
        if k == 3:  # and a second loop, ending at the procedure's end
            others += [(7.0, "compacted")]
        specs[pid] = (kept, others)
    # clusters 1 and 2 are the first and second visit of one region (slots), 0 and 3 are not
    publish_rows(con, s, "sut_m2", "suturing", specs, 4, slots={1: (1, 1), 2: (1, 2)})
    knot_ids = [p["procedure_id"] for p in s.procedures if p["task"] == "knot_tying"]
    publish_rows(con, s, "knot_m1", "knot_tying",
                 {pid: ([(2.0, 0), (4.0, 1)], [(1.0, "compacted")] if pid == "knot_02" else [])
                  for pid in knot_ids}, 2)
    rejections = [
        {"source_uri": "/recordings/empty.mcap", "source_sha256": "0" * 64, "reason": "empty",
         "message": "the file is empty"},
        {"source_uri": "/recordings/copy_of_empty.mcap", "source_sha256": "0" * 64,
         "reason": "empty", "message": "the file is empty"},
        {"source_uri": "/recordings/notes.mcap", "source_sha256": "1" * 64,
         "reason": "not_mcap", "message": "no MCAP magic"},
        {"source_uri": "/recordings/e2.mcap", "source_sha256": "2" * 64, "reason": "empty",
         "message": "the file is empty"},
    ]
    for r in rejections:
        if record_rejection(con, r):
            s.rejections.append(r)
    return s
