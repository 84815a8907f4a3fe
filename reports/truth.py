"""A current model's kept boundaries scored against a simulator's true transitions (what
``tsc-pipeline demo`` prints after its run; the demo's ``truth.json`` gives them)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import warehouse
from flows.defaults import DEFAULT_TOLERANCE_S
from tsc.metrics import PRF, boundary_scores
from tsc.types import KEPT
from warehouse.reads import model_transitions


def truth_boundary_scores(
    data_root: str | os.PathLike[str], truth: Mapping[str, Mapping[str, Any]], task: str,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
) -> tuple[PRF, int]:
    """Boundary precision/recall/F1 (``tsc.metrics.boundary_scores``, ±``tolerance_s``) of
    ``task``'s current model's kept transitions against ``truth`` (procedure id -> ``task``
    and ``transitions_ns``, ns since the epoch). Every procedure of ``truth`` the model was
    fitted on counts, one with no kept transition too. Returns ``(PRF, procedures compared)``."""
    truth = {pid: t for pid, t in truth.items() if t["task"] == task}
    with warehouse.reader(data_root) as con:
        current = warehouse.current_model(con, task)
        if current is None:
            raise ValueError(f"task {task!r} has no current model in {data_root}")
        rows = model_transitions(con, current["model_id"])
        trained = set(warehouse.model_procedure_ids(con, current["model_id"]))
    pred: dict[str, list[float]] = {}
    for r in rows:
        if r["status"] == KEPT and r["procedure_id"] in truth:
            pred.setdefault(r["procedure_id"], []).append(r["t_ns"] / 1e9)
    ids = sorted(pid for pid in truth if pid in trained)
    true_s = [[t / 1e9 for t in truth[pid]["transitions_ns"]] for pid in ids]
    pred_s = [pred.get(pid, []) for pid in ids]
    return boundary_scores(true_s, pred_s, tolerance_s), len(ids)
