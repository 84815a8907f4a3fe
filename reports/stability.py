"""``tsc-pipeline stability --task TASK``: how reproducible the current model of a task is.

The model's procedures are refitted with other random states (the model's own estimator and
parameters, cloned, on the features it was fitted on), and each of the model's kept
transitions is compared with the refits' (``tsc.stability``): a kept cluster whose transitions
most refits keep again is part of what the data say; one that only this random state made is
a draw. No annotation is read, so it works on any fleet; it costs ``refits`` fits of the task.
The rows go to ``cluster_stability`` (named query ``cluster_stability``).

The features are read under the data root's run lock (a nightly run rewrites them when a
task's procedures change) and checked against the model: every candidate transition's state
must be the lake's feature row it was fitted on, else the model is older than the features
and the assessment is refused (run ``tsc-pipeline run`` first). The refits run without the
lock; the rows are stored only if the model is still current.
"""

from __future__ import annotations

import os
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import warehouse
from flows.artifacts import load_model, model_path
from flows.defaults import STABILITY_REFITS, STABILITY_WINDOW_S
from ingest import features as F
from ingest import lake
from tsc.stability import (
    cluster_cohesion,
    cluster_stability,
    kept_transitions,
    refit_kept,
    transition_agreement,
)
from warehouse import reads

#: How many of the least stable clusters the printed assessment names.
LEAST_SHOWN = 3


class StabilityError(Exception):
    """The stability of a task's model cannot be assessed (no model, stale features...)."""


@dataclass
class ClusterStability:
    """One kept cluster's stability (``cluster_stability`` row without its keys)."""

    cluster_id: int
    n_procedures: int  # procedures with a kept transition of it
    n_transitions: int
    stability: float  # the share of its transitions refits keep (tsc.stability)
    cohesion: float  # the share refits keep in one cluster (tsc.stability.cluster_cohesion)


@dataclass
class StabilityAssessment:
    """What :func:`assess_stability` measured."""

    task: str
    model_id: str
    random_state: Any  # the model's own
    refit_random_states: list[int]
    window_s: float
    n_procedures: int
    clusters: list[ClusterStability] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def mean_stability(self) -> float | None:
        """The kept clusters' mean stability (None without a kept cluster)."""
        return float(np.mean([c.stability for c in self.clusters])) if self.clusters else None

    @property
    def mean_cohesion(self) -> float | None:
        """The kept clusters' mean cohesion (None without a kept cluster)."""
        return float(np.mean([c.cohesion for c in self.clusters])) if self.clusters else None

    def least_stable(self, n: int = LEAST_SHOWN) -> list[ClusterStability]:
        """The ``n`` least stable kept clusters, least first."""
        return sorted(self.clusters, key=lambda c: (c.stability, c.cluster_id))[:n]

    def rows(self) -> list[dict[str, Any]]:
        """The ``cluster_stability`` rows (``assessed_at`` is set when stored)."""
        states = ",".join(str(s) for s in self.refit_random_states)
        return [{"model_id": self.model_id, "cluster_id": c.cluster_id,
                 "n_procedures": c.n_procedures, "n_transitions": c.n_transitions,
                 "stability": c.stability, "cohesion": c.cohesion,
                 "n_refits": len(self.refit_random_states),
                 "refit_random_states": states, "window_s": self.window_s}
                for c in self.clusters]


@dataclass
class _Fitted:
    """The current model with the demos and times it was fitted on."""

    model_id: str
    estimator: Any
    demos: list[np.ndarray]
    times: list[np.ndarray]


def _fitted_states(est: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per demo of ``est``'s fit, the frames of its candidate transitions and their states
    (one pass over them: a fleet's fit has ~10^5)."""
    by_demo: list[tuple[list[int], list[np.ndarray]]] = [([], []) for _ in range(est.n_demos_)]
    for ts in est.transition_states_:
        by_demo[ts.demo][0].append(ts.frame)
        by_demo[ts.demo][1].append(ts.state)
    return [(np.asarray(f, dtype=np.int64), np.asarray(x, dtype=float)) for f, x in by_demo]


def _check_features(model_id: str, est: Any, demo: int, fitted: tuple[np.ndarray, np.ndarray],
                    x: np.ndarray, where: str) -> None:
    """Refuse features that are not those ``est`` was fitted on (rows or values differ)."""
    n_rows = est.segments_[demo][-1].end if est.segments_[demo] else None
    if n_rows is not None and n_rows != x.shape[0]:
        raise StabilityError(f"{where}: {x.shape[0]} feature rows, model {model_id} was fitted "
                             f"on {n_rows}; run `tsc-pipeline run` to retrain it first")
    frames, states = fitted
    if frames.size and (frames.max() >= x.shape[0] or states.shape[1:] != x.shape[1:]
                        or not np.allclose(x[frames], states, rtol=0, atol=1e-9)):
        raise StabilityError(f"{where}: the features changed since model {model_id} was "
                             "fitted; run `tsc-pipeline run` to retrain it first")


def _load_fitted(data_root: Path, task: str, wait_s: float, hold_run_lock: bool) -> _Fitted:
    """The current model of ``task`` and its features, read under the run lock (taken here
    unless the caller, a run, holds it)."""
    warehouse.require_warehouse(data_root)  # before the lock, which would create the folder
    lock = warehouse.run_lock(data_root, wait_s=wait_s) if hold_run_lock else nullcontext()
    with lock, warehouse.reader(data_root) as con:
        model = warehouse.current_model(con, task)
        if model is None:
            raise StabilityError(f"task {task!r} has no current model (run `tsc-pipeline run`)")
        model_id = str(model["model_id"])
        start_ns = {p["procedure_id"]: int(p["start_ns"])
                    for p in reads.segmented_procedures(con, model_id)}
        apath = model_path(data_root, task, model_id)
        try:
            artifact = load_model(apath, model_id=model_id)
        except (FileNotFoundError, ValueError) as exc:
            raise StabilityError(f"model {model_id}: {exc}") from exc
        est = artifact.get("model")
        if est is None or not hasattr(est, "transition_states_"):
            raise StabilityError(f"{apath}: artifact has no fitted estimator")
        pids = list(artifact.get("procedure_ids") or [])
        if len(pids) != est.n_demos_:
            raise StabilityError(f"{apath}: names {len(pids)} procedures, model {model_id} "
                                 f"was fitted on {est.n_demos_}")
        demos, times = [], []
        for demo, (pid, fitted) in enumerate(zip(pids, _fitted_states(est), strict=True)):
            try:
                ff = F.read_features(data_root, task, pid)
            except FileNotFoundError as exc:
                raise StabilityError(f"model {model_id}: {exc}") from exc
            where = f"{lake.features_path(data_root, task, pid)} (procedure {pid})"
            _check_features(model_id, est, demo, fitted, ff.X, where)
            if pid not in start_ns:
                raise StabilityError(f"model {model_id}: procedure {pid} of its file is not "
                                     "among its procedures in the warehouse")
            demos.append(ff.X)
            times.append((np.asarray(ff.t_ns, dtype=np.int64) - start_ns[pid]) / 1e9)
    return _Fitted(model_id, est, demos, times)


def _refit_states(model_state: Any, refits: int) -> list[int]:
    """The random states of the refits: the ``refits`` integers after the model's own."""
    base = model_state if isinstance(model_state, int | np.integer) else 0
    return [int(base) + k for k in range(1, refits + 1)]


def assess_stability(
    data_root: str | os.PathLike[str],
    task: str,
    *,
    refits: int = STABILITY_REFITS,
    random_states: list[int] | None = None,
    window_s: float = STABILITY_WINDOW_S,
    store: bool = True,
    wait_s: float = 30.0,
    hold_run_lock: bool = True,
) -> StabilityAssessment:
    """Refit ``task``'s current model with ``random_states`` (default: the ``refits`` after
    the model's own) and measure each kept cluster's stability; store the rows.
    ``hold_run_lock=False`` is for a run, which holds the data root's run lock itself."""
    if random_states is None and refits < 1:
        raise StabilityError(f"refits must be >= 1, got {refits}")
    if window_s < 0:
        raise StabilityError(f"window_s must be >= 0, got {window_s}")
    data_root = Path(data_root)
    started = time.perf_counter()
    fitted = _load_fitted(data_root, task, wait_s, hold_run_lock)
    est = fitted.estimator
    states = (list(random_states) if random_states is not None
              else _refit_states(est.random_state, refits))
    if not states:
        raise StabilityError("no random state to refit with")
    assessment = StabilityAssessment(task, fitted.model_id, est.random_state, states, window_s,
                                     len(fitted.demos), _measure(fitted, states, window_s))
    assessment.seconds = time.perf_counter() - started
    if store:
        _store(data_root, assessment, wait_s)
    return assessment


def _measure(fitted: _Fitted, states: list[int], window_s: float) -> list[ClusterStability]:
    """Refit ``fitted`` with ``states`` and measure each kept cluster; a model that kept
    nothing (flagged empty) has nothing to compare, and no refit is paid for."""
    mine = kept_transitions(fitted.estimator.transition_states_, len(fitted.demos))
    if not any(k.times.size for k in mine):
        return []
    refitted = refit_kept(fitted.estimator, fitted.demos, fitted.times, states)
    agreement = transition_agreement([k.times for k in mine],
                                     [[k.times for k in fit] for fit in refitted], window_s)
    clusters = [k.clusters for k in mine]
    cohesion = cluster_cohesion(mine, refitted, window_s)
    return [ClusterStability(cid, sum(int(np.any(c == cid)) for c in clusters),
                             sum(int(np.sum(c == cid)) for c in clusters), value, cohesion[cid])
            for cid, value in sorted(cluster_stability(clusters, agreement).items())]


def _store(data_root: Path, assessment: StabilityAssessment, wait_s: float) -> None:
    with warehouse.writer(data_root, wait_s=wait_s) as con:
        current = warehouse.current_model(con, assessment.task)
        if current is None or str(current["model_id"]) != assessment.model_id:
            now = None if current is None else current["model_id"]
            raise StabilityError(f"task {assessment.task!r}: the current model changed to "
                                 f"{now} while model {assessment.model_id} was refitted; "
                                 "nothing stored, run the assessment again")
        warehouse.record_stability(con, assessment.rows())


def format_stability(a: StabilityAssessment) -> str:
    """The assessment as ``tsc-pipeline stability`` prints it."""
    states = ", ".join(str(s) for s in a.refit_random_states)
    lines = [f"model {a.model_id}: {len(a.clusters)} kept clusters on {a.n_procedures} "
             f"procedures, refitted with random states {states} (the model's is "
             f"{a.random_state}) in {a.seconds:.1f} s",
             f"a kept transition agrees where a refit keeps one within {a.window_s:g} s of it "
             "in the same procedure; a cluster's stability is the share of its transitions "
             "that agree, its cohesion the share a refit keeps in one cluster (means over the "
             "refits)",
             f"{'cluster':>7}  {'procedures':>10}  {'transitions':>11}  {'stability':>9}  "
             f"{'cohesion':>8}"]
    for c in a.clusters:
        lines.append(f"{c.cluster_id:>7}  {c.n_procedures:>10}  {c.n_transitions:>11}  "
                     f"{c.stability:>9.2f}  {c.cohesion:>8.2f}")
    if not a.clusters:
        lines.append("no kept cluster: the model kept no transition, nothing to assess")
    else:
        lines.append(f"mean stability {a.mean_stability:.2f}, mean cohesion "
                     f"{a.mean_cohesion:.2f}; "
                     "least stable: " + ", ".join(f"cluster {c.cluster_id} ({c.stability:.2f})"
                                                 for c in a.least_stable()))
    return "\n".join(lines)
