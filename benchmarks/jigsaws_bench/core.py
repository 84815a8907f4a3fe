"""The array-level core of ``benchmarks/jigsaws.py``: baselines on the pipeline's features and
one scoring of every row (TSC's and the baselines') with the product's own evaluation.

Every row is scored by :func:`reports.evaluate.evaluate_labels`, the function behind
``tsc-pipeline evaluate``, on the lake's kinematics clock (30 Hz) against the annotated gesture
switches: boundary precision/recall/F1 at ±1 s and ±2 s, frame NMI (geometric, pooled) and the
segmental edit score; plus the change-point NMI of TSC-DL (:func:`tsc.metrics.changepoint_nmi`).
A baseline sees exactly what TSC saw: the standardised feature rows the pipeline wrote to
``lake/features/task=<task>/`` at the model rate; its labels are held from each model row to
the next on the lake clock, and its boundaries are the lake times of the rows that start a
new segment.

No file, database or Prefect here except :func:`load_task`, which reads one task's lake.
"""

from __future__ import annotations

import logging
import math
import time
import tracemalloc
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from ingest import features as F
from ingest import lake
from reports.evaluate import Evaluation, ProcedureLabels, evaluate_labels
from schemas.lake import GESTURE_COLUMN, T_S
from tsc import intervals, metrics
from tsc.baselines import (
    ChangePointSegmenter,
    GMMHMMSegmenter,
    GMMTimeSegmenter,
    KMeansSegmenter,
)
from tsc.labels import filled_gestures

logging.getLogger("hmmlearn").setLevel(logging.ERROR)  # EM runs that stop improving

TOLERANCES_S: tuple[float, float] = (1.0, 2.0)
CHANCE_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
#: The change-point peers' penalty factor ``c`` (pen = c * d * log T for the linear kernel,
#: c * log T for rbf): 1, BIC with unit noise variance on standardised features; not tuned.
CHANGE_POINT_PENALTY = 1.0
#: Fewest model rows of a change-point segment (0.5 s at the default 10 Hz model rate).
CHANGE_POINT_MIN_SIZE = 5
#: Random states of the "TSC over seeds" row: the product fits with 0; how far do the figures
#: move with the fit's random state (the DP-GMMs' subsamples and seeding)?
TSC_SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
#: Folds of the "TSC on unseen procedures" row: procedure ``i`` (in id order, so every fold
#: mixes operators) is in fold ``i % UNSEEN_FOLDS``.
UNSEEN_FOLDS = 5
#: Cluster ids of fold ``k``'s model are offset by ``k * _FOLD_ID_STRIDE``: each fold fits
#: its own clusters, so a pooled measure (frame NMI, edit score) must not read fold 0's
#: cluster 3 and fold 1's cluster 3 as one label.
_FOLD_ID_STRIDE = 1000


@dataclass
class BenchProcedure:
    """One procedure as the benchmark sees it: TSC's inputs and the annotation."""

    procedure_id: str
    X: np.ndarray  # (n, d) standardised features at the model rate, as the pipeline wrote them
    columns: list[str]  # the d feature columns of X (the same in every procedure of a task)
    rows: np.ndarray  # (n,) lake kinematics frame of each feature row
    times_s: np.ndarray  # (T,) seconds from the procedure's start, every lake frame
    gestures: np.ndarray  # (T,) object: annotated gesture, "" or None = unlabelled


@dataclass
class Row:
    """One method's scores on one task (fractions in [0, 1]; NaN = undefined)."""

    method: str
    n_scored: int  # annotated procedures scored
    precision_1s: float
    recall_1s: float
    f1_1s: float
    precision_2s: float
    recall_2s: float
    f1_2s: float
    nmi: float  # frame NMI, geometric, pooled over procedures
    changepoint_nmi: float  # TSC-DL's: segment index per frame, per procedure, mean
    edit_score: float
    # Table 1's measures on every row (a boundary's cluster: TSC's cluster, else the label of
    # the segment it starts); NaN without any prediction
    tsc_surgeme: float
    surgeme_tsc: float
    boundaries_mean: float  # predicted boundaries per scored procedure
    n_no_boundary: int  # scored procedures with no predicted boundary
    time_s: float = float("nan")
    peak_mb: float = float("nan")
    # what was scored (for the figure's timelines; the chance row keeps its first seed's)
    predictions: list[ProcedureLabels] = field(default_factory=list, repr=False)


def load_task(data_root: str | Path, task: str) -> list[BenchProcedure]:
    """Every procedure with features of ``task`` in the lake: features and annotation."""
    out = []
    for pid in lake.list_feature_procedures(data_root, task):
        feat = F.read_features(data_root, task, pid)
        kin = lake.read_kinematics(data_root, task, pid)
        out.append(BenchProcedure(
            procedure_id=pid, X=feat.X, columns=list(feat.columns),
            rows=np.asarray(feat.frame, dtype=np.int64),
            times_s=kin.column(T_S).to_numpy().astype(np.float64),
            gestures=np.asarray(kin.column(GESTURE_COLUMN).to_pylist(), dtype=object)))
    return out


def gesture_vocabulary(procs: Sequence[BenchProcedure]) -> list[str]:
    """The distinct annotated gestures of a task (its ``k``), G2 before G10."""
    seen: set[str] = set()
    for p in procs:
        f = filled_gestures(p.gestures)
        if f is not None:
            seen.update(str(g) for g in f)
    return sorted(seen, key=lambda g: (len(g), g))


def procedure_labels(proc: BenchProcedure, labels: np.ndarray,
                     boundaries: np.ndarray) -> ProcedureLabels:
    """A prediction at the model rows (label per row, rows starting a segment) on the lake
    clock, as ``reports.evaluate`` takes it; each boundary's "cluster" is its new label."""
    labels = np.asarray(labels, dtype=np.int64)
    b = np.asarray(boundaries, dtype=np.int64)
    if labels.shape != (proc.rows.size,):
        raise ValueError(f"{proc.procedure_id}: {labels.size} labels for {proc.rows.size} rows")
    held = np.searchsorted(proc.rows, np.arange(proc.times_s.size), side="right") - 1
    return ProcedureLabels(
        procedure_id=proc.procedure_id, times_s=proc.times_s, gestures=proc.gestures,
        pred=labels[np.clip(held, 0, None)], kept_times_s=proc.times_s[proc.rows[b]],
        kept_clusters=[int(v) for v in labels[b]])


def boundary_frames(p: ProcedureLabels) -> np.ndarray:
    """Predicted boundaries of ``p`` as lake frames (the first frame at or after each)."""
    f = np.searchsorted(p.times_s, np.asarray(p.kept_times_s, dtype=float) - 1e-9)
    return np.unique(f[(f > 0) & (f < p.times_s.size)])


def evaluations(procs: Sequence[ProcedureLabels],
                cluster_windows: dict[int, tuple[float, float]] | None = None, *,
                n_clusters: int = 0, name: str = "") -> dict[float, Evaluation]:
    """``reports.evaluate.evaluate_labels`` at each of :data:`TOLERANCES_S`. Without
    ``cluster_windows`` (a baseline: its labels have no time window) every label's window is
    the whole procedure (only the "global window" variant of TSC-Surgeme uses them)."""
    if cluster_windows is None:
        used = {int(c) for p in procs for c in p.kept_clusters}
        cluster_windows = {c: (0.0, math.inf) for c in used}
    return {tol: evaluate_labels(procs, cluster_windows, model_id=name, task=name,
                                 n_tsc_clusters=n_clusters, tolerance_s=tol)
            for tol in TOLERANCES_S}


def score(method: str, procs: Sequence[ProcedureLabels], *,
          evaluated: dict[float, Evaluation] | None = None, time_s: float = float("nan"),
          peak_mb: float = float("nan")) -> Row:
    """All the benchmark's measures of one method's predictions (annotated procedures only).
    ``evaluated``: :func:`evaluations` of ``procs`` if already computed."""
    ev = evaluated if evaluated is not None else evaluations(procs, name=method)
    scored = [(p, f) for p in procs if (f := filled_gestures(p.gestures)) is not None]
    pred_b = [boundary_frames(p) for p, _ in scored]
    cp_nmi = metrics.changepoint_nmi([metrics.boundaries_from_labels(f) for _, f in scored],
                                     pred_b, [p.times_s.size for p, _ in scored])
    one, two = ev[TOLERANCES_S[0]], ev[TOLERANCES_S[1]]
    # Precision of no prediction at all is undefined (issue 9): n/a, not evaluate's 1.0.
    defined = any(b.size for b in pred_b)
    return Row(
        method=method, n_scored=len(scored),
        precision_1s=one.boundary_precision if defined else math.nan,
        recall_1s=one.boundary_recall, f1_1s=one.boundary_f1,
        precision_2s=two.boundary_precision if defined else math.nan,
        recall_2s=two.boundary_recall, f1_2s=two.boundary_f1,
        nmi=one.nmi, changepoint_nmi=cp_nmi, edit_score=one.edit_score,
        tsc_surgeme=one.tsc_surgeme if defined else math.nan,
        surgeme_tsc=one.surgeme_tsc if defined else math.nan,
        boundaries_mean=float(np.mean([b.size for b in pred_b])),
        n_no_boundary=sum(b.size == 0 for b in pred_b), time_s=time_s, peak_mb=peak_mb,
        predictions=list(procs))


def boundary_counts(procs: Sequence[ProcedureLabels],
                    tolerance_s: float = TOLERANCES_S[0]) -> dict[str, np.ndarray]:
    """Per annotated procedure id, ``[matches, switches, boundaries]`` at ``tolerance_s``:
    what the boundary F1 of :func:`evaluations` sums (``tsc.metrics.boundary_matches``)."""
    out: dict[str, np.ndarray] = {}
    for p in procs:
        f = filled_gestures(p.gestures)
        if f is not None:
            out[p.procedure_id] = metrics.boundary_matches(
                [metrics.switch_times(f, p.times_s)], [p.kept_times_s], tolerance_s)[0]
    return out


def f1_lead_interval(a: Row, b: Row, tolerance_s: float = TOLERANCES_S[0]
                     ) -> tuple[float, float]:
    """95 % interval of F1(a) - F1(b) at ``tolerance_s`` over the procedures both scored,
    the same procedures drawn for both (``tsc.intervals.f1_difference_interval``)."""
    ca, cb = boundary_counts(a.predictions, tolerance_s), boundary_counts(b.predictions,
                                                                          tolerance_s)
    ids = sorted(ca.keys() & cb.keys())
    if not ids:
        return math.nan, math.nan
    return intervals.f1_difference_interval(np.array([ca[i] for i in ids]),
                                            np.array([cb[i] for i in ids]))


def tsc_prediction(procs: Sequence[BenchProcedure], seed: int,
                   overrides: dict[str, Any] | None = None
                   ) -> tuple[list[ProcedureLabels], int]:
    """The pipeline's TSC (``flows.training_flow``'s estimator and parameters, with
    ``overrides`` on top) fitted in this process on the same features with
    ``random_state=seed``; per procedure, the cluster that opens each segment, and the number
    of kept clusters."""
    est = fit_tsc(procs, seed, overrides)
    return fitted_labels(procs, est), sum(not c.pruned for c in est.clusters_)


def fitted_labels(procs: Sequence[BenchProcedure], est: Any) -> list[ProcedureLabels]:
    """Per procedure, the prediction of the TSC fit ``est`` made on ``procs``."""
    return [procedure_labels(p, _labels_of(p, segments), kept)
            for p, segments, kept in zip(procs, est.segments_, est.transitions_, strict=True)]


def fit_tsc(procs: Sequence[BenchProcedure], seed: int,
             overrides: dict[str, Any] | None = None) -> Any:
    """The pipeline's TSC (``flows.training_flow``'s estimator and parameters, ``overrides``
    replacing any of them) fitted on ``procs`` with ``random_state=seed``."""
    from flows.training_flow import _estimator, model_params

    params = {**model_params(random_state=seed), **(overrides or {})}
    est = _estimator(params, procs[0].columns)
    return est.fit([p.X for p in procs], times=[p.times_s[p.rows] for p in procs])


def _labels_of(p: BenchProcedure, segments: Sequence[Any], offset: int = 0) -> np.ndarray:
    """The cluster that opens each model row's segment (-1 before the first transition)."""
    labels = np.full(p.rows.size, -1, dtype=np.int64)
    for seg in segments:
        if seg.start_cluster is not None:
            labels[seg.start:seg.end] = offset + seg.start_cluster
    return labels


@dataclass
class UnseenPrediction:
    """:func:`tsc_unseen_prediction`'s result."""

    procedures: list[ProcedureLabels]  # in the order of the procedures given
    cluster_windows: dict[int, tuple[float, float]]  # every fold model's kept clusters
    n_clusters: list[int]  # kept clusters of each fold's model


def tsc_unseen_prediction(procs: Sequence[BenchProcedure], folds: int = UNSEEN_FOLDS,
                          seed: int = 0) -> UnseenPrediction:
    """What ``tsc-pipeline segment`` gives a procedure its model never saw: for each fold,
    the pipeline's TSC fitted on the other folds' procedures, then each procedure of the fold
    segmented by that model's ``segment`` (no refit). The features are the pipeline's, whose
    task standardiser saw every procedure (a per-column centring and scaling, after each
    procedure's own standardisation)."""
    if len(procs) < 2 or folds < 2:
        raise ValueError(f"unseen procedures need >= 2 folds of >= 1 procedure, got "
                         f"{len(procs)} procedures in {folds} folds")
    fold_of = np.arange(len(procs)) % min(folds, len(procs))
    out: list[ProcedureLabels | None] = [None] * len(procs)
    windows: dict[int, tuple[float, float]] = {}
    n_clusters = []
    for k in np.unique(fold_of).tolist():
        est = fit_tsc([p for p, f in zip(procs, fold_of, strict=True) if f != k], seed)
        offset = k * _FOLD_ID_STRIDE
        live = [c for c in est.clusters_ if not c.pruned]
        windows.update({offset + c.cluster_id: (c.time_lo_recorded, c.time_hi_recorded)
                        for c in live})
        n_clusters.append(len(live))
        for i in np.flatnonzero(fold_of == k).tolist():
            p = procs[i]
            seg = est.segment(p.X, times=p.times_s[p.rows])
            out[i] = procedure_labels(p, _labels_of(p, seg.segments, offset), seg.transitions)
    return UnseenPrediction([p for p in out if p is not None], windows, n_clusters)


def tsc_seed_rows(
    procs: Sequence[BenchProcedure], seeds: Sequence[int] = TSC_SEEDS,
) -> tuple[list[Row], list[Evaluation], list[int]]:
    """:func:`tsc_prediction` for each seed: its row, its Table 1 evaluation (±1 s), and
    its number of kept clusters."""
    rows, table1, n_clusters = [], [], []
    for seed in seeds:
        (pred, n), t, mb = timed(lambda seed=seed: tsc_prediction(procs, seed))
        ev = evaluations(pred, n_clusters=n, name=f"seed {seed}")
        rows.append(score(f"TSC seed {seed}", pred, evaluated=ev, time_s=t, peak_mb=mb))
        table1.append(ev[TOLERANCES_S[0]])
        n_clusters.append(n)
    return rows, table1, n_clusters


def timed(fn: Callable[[], Any]) -> tuple[Any, float, float]:
    """``fn()``, its wall time (s) and its peak traced allocation (MB, tracemalloc)."""
    tracemalloc.start()
    t0 = time.perf_counter()
    try:
        out = fn()
        elapsed = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()
    return out, elapsed, peak


def mean_row(rows: Sequence[Row], method: str) -> Row:
    """Field-by-field mean of several rows (the chance seeds); NaN-aware."""
    vals: dict[str, Any] = {"method": method, "predictions": rows[0].predictions}
    for f in fields(Row):
        if f.name in vals:
            continue
        a = np.array([getattr(r, f.name) for r in rows], dtype=float)
        m = float(np.nanmean(a)) if np.isfinite(a).any() else float("nan")
        vals[f.name] = round(m) if f.type in ("int", int) else m
    return Row(**vals)


def chance_prediction(procs: Sequence[BenchProcedure], k: int,
                      seed: int) -> list[ProcedureLabels]:
    """Uniformly random boundaries, as many as the procedure's annotated switches, among its
    model rows; each segment gets a label drawn uniformly from ``k``. Unannotated procedures
    are not scored and get none."""
    rng = np.random.default_rng(seed)
    out = []
    for p in procs:
        f = filled_gestures(p.gestures)
        n_true = 0 if f is None else metrics.boundaries_from_labels(f).size
        n = min(n_true, p.rows.size - 1)
        b = np.sort(rng.choice(np.arange(1, p.rows.size), size=n, replace=False))
        seg = rng.integers(0, max(k, 1), size=n + 1)
        out.append(procedure_labels(p, seg[metrics.labels_from_boundaries(b, p.rows.size)], b))
    return out


def chance_row(procs: Sequence[BenchProcedure], k: int,
               seeds: Sequence[int] = CHANCE_SEEDS) -> Row:
    """The chance row: the mean over ``seeds`` of :func:`chance_prediction`'s scores."""
    rows = []
    for s in seeds:
        pred, t, mb = timed(lambda s=s: chance_prediction(procs, k, s))
        rows.append(score("chance", pred, time_s=t, peak_mb=mb))
    return mean_row(rows, f"chance (uniform boundaries, mean of {len(seeds)} seeds)")


def baselines(k: int, seed: int = 0) -> dict[str, Callable[[], Any]]:
    """The fitted baselines, by row name: each a factory of an unfitted segmenter."""
    cp = dict(n_segments=k, random_state=seed, penalty=CHANGE_POINT_PENALTY,
              min_size=CHANGE_POINT_MIN_SIZE)
    return {
        f"K-Means (k={k})": lambda: KMeansSegmenter(n_segments=k, random_state=seed),
        f"GMM+T (k={k})": lambda: GMMTimeSegmenter(n_segments=k, random_state=seed),
        f"GMM+HMM (k={k})": lambda: GMMHMMSegmenter(n_segments=k, random_state=seed),
        "PELT, l2 (ruptures), pen = d log T": lambda: ChangePointSegmenter(kernel="linear", **cp),
        "PELT, rbf (ruptures), pen = log T": lambda: ChangePointSegmenter(kernel="rbf", **cp),
    }


def baseline_row(name: str, make: Callable[[], Any], procs: Sequence[BenchProcedure]) -> Row:
    """Fit one baseline on every procedure's features (times: the rows' lake times), score it
    on the annotated ones; time and peak memory are the fit's."""
    demos = [p.X for p in procs]
    times = [p.times_s[p.rows] for p in procs]
    model, t, mb = timed(lambda: make().fit(demos, times))
    pred = [procedure_labels(p, y, b) for p, y, b in
            zip(procs, model.labels_, model.transitions_, strict=True)]
    return score(name, pred, time_s=t, peak_mb=mb)


def task_rows(procs: Sequence[BenchProcedure], *, seed: int = 0,
              chance_seeds: Sequence[int] = CHANCE_SEEDS,
              only: Sequence[str] | None = None) -> list[Row]:
    """Chance and every baseline on one task's procedures, k = its number of gestures.
    ``only``: row-name prefixes to run (default all)."""
    k = len(gesture_vocabulary(procs))
    if k == 0:
        raise ValueError("no annotated procedure: nothing to score the baselines against")
    with threadpool_limits(limits=1):  # one BLAS thread: several times faster on 2 busy cores
        rows = [chance_row(procs, k, chance_seeds)]
        for name, make in baselines(k, seed).items():
            if only is None or any(name.startswith(o) for o in only):
                rows.append(baseline_row(name, make, procs))
    return rows
