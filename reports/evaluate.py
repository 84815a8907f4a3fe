"""``tsc-pipeline evaluate``: a task's current model against the recordings' gesture annotations.

Annotations (``/annotations/gesture``, the lake's gesture column) are only read here, after the
model is fitted: they never feed the model. Measured, as in the paper's Table 1 (section 5.6):

- the number of annotated surgeme segments per procedure (mean ± sd), and the number after the
  paper's compaction/pruning of surgemes ("segments + C/P": gestures present in fewer than
  ``rho`` of the procedures are merged into the preceding gesture, then immediately repeated
  gesture patterns, retries, are kept once), beside the number of TSC clusters;
- **TSC-Surgeme**: fraction of a procedure's TSC clusters whose extent holds exactly one
  surgeme switch; **Surgeme-TSC**: fraction of surgeme switches inside exactly one TSC cluster
  (on the compacted/pruned switches), averaged over procedures. A cluster's extent in a
  procedure is its kept transitions there ± the tolerance (:func:`local_surgeme_agreement`);
  the variant on the clusters' global time windows (``tsc.metrics.surgeme_agreement``) is
  reported beside it;
- boundary precision/recall/F1 of the kept transitions against the annotated gesture switches
  with a ± tolerance (seconds), NMI (geometric) and segmental edit score of the per-frame
  labels (TSC label of a frame = the cluster of the transition that opened its segment);
- which annotated switches were found, by the two gestures they join
  (:mod:`reports.switch_recall`; stored in ``evaluation_switches``);
- for boundary F1, TSC-Surgeme and Surgeme-TSC, a 95 % interval over the scored procedures
  (:mod:`tsc.intervals`: percentile bootstrap, the model held fixed): with a few dozen
  procedures a figure moves by several points with the procedures drawn, and a difference to
  a published figure means something only beside that spread.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import warehouse
from flows.defaults import DEFAULT_TOLERANCE_S
from ingest import lake
from reports.switch_recall import PairRecall, group_counts, pair_groups, switch_recall_by_pair
from schemas.lake import GESTURE_COLUMN, T_NS
from schemas.warehouse import EVALUATIONS
from tsc import intervals, metrics
from tsc.labels import filled_gestures
from tsc.labels import runs as label_runs
from tsc.types import KEPT
from warehouse import reads

DEFAULT_SURGEME_RHO = 0.8  # the paper's pruning threshold, applied to surgemes
FIRST_SEGMENT_LABEL = -1


class EvaluationError(Exception):
    """Nothing to evaluate (no model, no annotations) or inconsistent inputs."""


class NoAnnotationsError(EvaluationError):
    """The model's procedures carry no gesture annotation: nothing to score it against."""


@dataclass
class ProcedureLabels:
    """One annotated procedure, frame by frame on its kinematics clock."""

    procedure_id: str
    times_s: np.ndarray  # (T,) seconds from the procedure's start
    gestures: np.ndarray  # (T,) object: gesture label, "" or None = unlabelled
    pred: np.ndarray  # (T,) int: cluster opening the frame's segment, -1 in the first one
    kept_times_s: np.ndarray  # kept transitions, seconds from the start
    kept_clusters: list[int]


@dataclass
class Evaluation:
    """The evaluation of one model (one ``evaluations`` row plus the C/P segment counts)."""

    model_id: str
    task: str
    n_procedures: int
    tsc_surgeme: float
    surgeme_tsc: float
    boundary_precision: float
    boundary_recall: float
    boundary_f1: float
    boundary_tolerance_s: float
    nmi: float
    edit_score: float
    annotated_segments_mean: float
    annotated_segments_sd: float
    compacted_segments_mean: float
    compacted_segments_sd: float
    n_tsc_clusters: int
    tsc_segments_mean: float
    # The same two fractions with the clusters' global time windows (time_lo_s..time_hi_s,
    # recorded time: seconds from each procedure's start).
    window_tsc_surgeme: float = float("nan")
    window_surgeme_tsc: float = float("nan")
    # 95 % intervals over the scored procedures (percentile bootstrap, the model held fixed;
    # tsc.intervals): a difference smaller than this spread is not shown by these procedures.
    boundary_f1_ci_lo: float = float("nan")
    boundary_f1_ci_hi: float = float("nan")
    tsc_surgeme_ci_lo: float = float("nan")
    tsc_surgeme_ci_hi: float = float("nan")
    surgeme_tsc_ci_lo: float = float("nan")
    surgeme_tsc_ci_hi: float = float("nan")
    # Which annotated switches were found, by gesture pair (``evaluation_switches``): the
    # counts add up to the boundary recall's.
    switches: list[PairRecall] = field(default_factory=list)
    # Each kept cluster's part in TSC-Surgeme (``evaluation_clusters``).
    clusters: list[ClusterAgreement] = field(default_factory=list)
    # Procedures left out because their lake file could not be read: id -> why. The others
    # are scored (one damaged file does not lose the evaluation).
    unreadable: dict[str, str] = field(default_factory=dict)
    # The model's annotated procedures; n_procedures of them were scored (fewer when a run
    # scored a sample, :func:`scored_sample`, or a lake file was unreadable). 0: not counted.
    n_annotated_procedures: int = 0

    def row(self) -> dict[str, Any]:
        """The ``evaluations`` row (``evaluated_at`` left to the warehouse)."""
        d = asdict(self)
        # NaN (a fraction defined in no procedure) is stored as NULL.
        return {c: None if isinstance(d.get(c), float) and math.isnan(d[c]) else d.get(c)
                for c in EVALUATIONS.column_names}

    def switch_rows(self) -> list[dict[str, Any]]:
        """The ``evaluation_switches`` rows (``model_id`` and ``evaluated_at`` added when
        stored, as the ``evaluations`` row's)."""
        return [{"before_gesture": r.before, "after_gesture": r.after,
                 "n_switches": r.n_switches, "n_found": r.n_found,
                 "boundary_tolerance_s": self.boundary_tolerance_s} for r in self.switches]

    def cluster_rows(self) -> list[dict[str, Any]]:
        """The ``evaluation_clusters`` rows (keyed as :meth:`switch_rows`)."""
        return [{"cluster_id": c.cluster_id, "n_procedures": c.n_procedures,
                 "n_no_switch": c.n_no_switch, "n_one_switch": c.n_one_switch,
                 "n_several_switches": c.n_several_switches,
                 "boundary_tolerance_s": self.boundary_tolerance_s} for c in self.clusters]


def _runs(labels: np.ndarray) -> list[tuple[str, int, int]]:
    """(label, start, end) of each run of equal labels, end exclusive."""
    values, starts, lengths = label_runs(labels)
    return [(v, int(s), int(s + n)) for v, s, n in zip(values, starts, lengths, strict=True)]


def _collapse_repeats(
    runs: list[tuple[str, int, int]], max_block: int = 2
) -> list[tuple[str, int, int]]:
    """Drop immediately repeated blocks of up to ``max_block`` runs (``A B A B -> A B``, a
    retried motion), the repetition's frames going to the last run of the first copy: as TSC's
    loop compaction, the first attempt's switches are kept and the ones inside the loop
    disappear. Longer blocks are the task's own repetition (four throws), not a retry."""
    out: list[tuple[str, int, int]] = []
    for run in runs:
        out.append(run)
        changed = True
        while changed:
            changed = False
            for k in range(1, min(max_block, len(out) // 2) + 1):
                if [g for g, _, _ in out[-2 * k:-k]] == [g for g, _, _ in out[-k:]]:
                    end = out[-1][2]
                    del out[-k:]
                    g, s, _ = out[-1]
                    out[-1] = (g, s, end)
                    changed = True
                    break
    return out


def compact_surgemes(labels: Sequence[np.ndarray], rho: float) -> list[np.ndarray]:
    """The paper's surgeme compaction/pruning (section 5.6), per procedure.

    Pruning: a gesture used in fewer than ``rho`` of the procedures is merged into the
    preceding run (the next one at the start). Compaction: consecutive appearances of a
    gesture pattern are kept once (``G2 G3 G2 G3 -> G2 G3``, see :func:`_collapse_repeats`).
    """
    n = len(labels)
    used: dict[str, int] = {}
    for lab in labels:
        for g in set(lab.tolist()):
            used[g] = used.get(g, 0) + 1
    common = {g for g, k in used.items() if k >= rho * n}
    out = []
    for lab in labels:
        runs = _runs(lab)
        keep = [g in common for g, _, _ in runs]
        if not any(keep):  # nothing common: the procedure is one segment
            out.append(np.full(lab.size, runs[0][0] if runs else "", dtype=object))
            continue
        pruned = lab.copy()
        prev = next(r for r, k in zip(runs, keep, strict=True) if k)[0]
        for (g, s, e), k in zip(runs, keep, strict=True):
            if k:
                prev = g
            pruned[s:e] = prev
        new = pruned.copy()
        for g, s, e in _collapse_repeats(_runs(pruned)):
            new[s:e] = g
        out.append(new)
    return out


def _n_segments(labels: np.ndarray) -> int:
    return len(_runs(labels))


def _mean_sd(values: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return float("nan"), float("nan")
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def cluster_extents(times: np.ndarray, clusters: Sequence[int], switches: np.ndarray,
                    tolerance_s: float) -> tuple[list[int], np.ndarray]:
    """One procedure's kept clusters (sorted ids) and, per cluster and gesture switch, whether
    the switch lies within ``tolerance_s`` of one of the cluster's kept transitions there:
    ``(n_clusters, n_switches)`` booleans, the cluster's extent in that procedure."""
    times = np.asarray(times, dtype=float)
    sw = np.asarray(switches, dtype=float)
    cl = np.asarray(clusters, dtype=int)
    ids = sorted(set(cl.tolist()))
    near = np.abs(times[:, None] - sw[None, :]) <= tolerance_s  # (transitions, switches)
    return ids, np.array([near[cl == c].any(axis=0) for c in ids]).reshape(len(ids), sw.size)


def local_surgeme_scores(
    kept: Sequence[tuple[np.ndarray, Sequence[int]]],
    gesture_switches: Sequence[np.ndarray],
    tolerance_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Per procedure, TSC-Surgeme and Surgeme-TSC with each cluster's extent taken *in that
    procedure*: the times of its kept transitions there, ± ``tolerance_s``; NaN where
    undefined (TSC-Surgeme: no kept cluster; Surgeme-TSC: no switch; a procedure with
    switches but no kept cluster has Surgeme-TSC 0).

    ``kept[i]`` = (kept transition times, their cluster ids) of procedure ``i``.
    TSC-Surgeme = fraction of its clusters whose extent holds exactly one gesture switch,
    Surgeme-TSC = fraction of its switches inside exactly one cluster's extent.
    """
    if len(kept) != len(gesture_switches):
        raise EvaluationError(f"{len(kept)} procedures of transitions but "
                              f"{len(gesture_switches)} of gesture switches")
    ts = np.full(len(kept), np.nan)
    st = np.full(len(kept), np.nan)
    for i, ((times, clusters), sw) in enumerate(zip(kept, gesture_switches, strict=True)):
        sw = np.asarray(sw, dtype=float)
        ids, inside = cluster_extents(times, clusters, sw, tolerance_s)
        if not ids:
            if sw.size:
                st[i] = 0.0
            continue
        ts[i] = float(np.mean(inside.sum(axis=1) == 1))
        if sw.size:
            st[i] = float(np.mean(inside.sum(axis=0) == 1))
    return ts, st


@dataclass(frozen=True)
class ClusterAgreement:
    """One kept cluster's part in TSC-Surgeme (``evaluation_clusters``): of the scored
    procedures with a kept transition of it, in how many its extent holds no, one, or several
    compacted switches."""

    cluster_id: int
    n_no_switch: int
    n_one_switch: int
    n_several_switches: int

    @property
    def n_procedures(self) -> int:
        return self.n_no_switch + self.n_one_switch + self.n_several_switches


def cluster_agreement(
    kept: Sequence[tuple[np.ndarray, Sequence[int]]],
    gesture_switches: Sequence[np.ndarray],
    tolerance_s: float,
) -> list[ClusterAgreement]:
    """Per kept cluster (by id), the switches its extent holds in each procedure, counted as
    :func:`local_surgeme_scores` scores them (``kept``, ``gesture_switches``: as there)."""
    counts: dict[int, list[int]] = {}
    for (times, clusters), sw in zip(kept, gesture_switches, strict=True):
        ids, inside = cluster_extents(times, clusters, sw, tolerance_s)
        for cid, n in zip(ids, inside.sum(axis=1).tolist(), strict=True):
            counts.setdefault(cid, [0, 0, 0])[min(int(n), 2)] += 1
    return [ClusterAgreement(cid, *c) for cid, c in sorted(counts.items())]


def _defined_mean(v: np.ndarray) -> float:
    """Mean over the defined (non-NaN) values; 0 when none is defined."""
    d = v[~np.isnan(v)]
    return float(np.mean(d)) if d.size else 0.0


def local_surgeme_agreement(
    kept: Sequence[tuple[np.ndarray, Sequence[int]]],
    gesture_switches: Sequence[np.ndarray],
    tolerance_s: float,
) -> metrics.SurgemeAgreement:
    """TSC-Surgeme / Surgeme-TSC of :func:`local_surgeme_scores`, each averaged over the
    procedures where it is defined (as ``tsc.metrics.surgeme_agreement``).

    Why not (only) the clusters' ``time_lo_s``/``time_hi_s``: those are on the recording's
    clock (mean ± 2 sd of the members' recorded times, so they line up with ``t_s`` and the
    gesture switches even after a compacted loop), but they are one window per cluster for
    all procedures: a cluster gathering transitions from different throws (a repeated
    transition type) spans most of the procedure and holds several switches. The global-window
    variant is still reported (``window_tsc_surgeme``/``window_surgeme_tsc``).
    """
    ts, st = local_surgeme_scores(kept, gesture_switches, tolerance_s)
    return metrics.SurgemeAgreement(_defined_mean(ts), _defined_mean(st))


def _intervals(counts: np.ndarray, ts: np.ndarray, st: np.ndarray) -> dict[str, float]:
    """The ``*_ci_lo`` / ``*_ci_hi`` fields: 95 % bootstrap intervals over the procedures,
    from per-procedure boundary counts and TSC-Surgeme / Surgeme-TSC scores."""
    out: dict[str, float] = {}
    for name, (lo, hi) in (("boundary_f1", intervals.f1_interval(counts)),
                           ("tsc_surgeme", intervals.mean_interval(ts)),
                           ("surgeme_tsc", intervals.mean_interval(st))):
        out[f"{name}_ci_lo"], out[f"{name}_ci_hi"] = lo, hi
    return out


@dataclass(frozen=True)
class AnnotatedSwitches:
    """The annotated procedures of a set and their gesture switches, as Table 1 counts them."""

    procedures: list[ProcedureLabels]  # those with a gesture annotation, in the order given
    filled: list[np.ndarray]  # their per-frame gestures, unlabelled gaps filled
    compacted: list[np.ndarray]  # the same after the paper's compaction/pruning
    switch_s: list[np.ndarray]  # times of their annotated gesture switches
    compacted_switch_s: list[np.ndarray]  # times of the compacted switches (TSC-Surgeme's)


def annotated_switches(procs: Sequence[ProcedureLabels],
                       surgeme_rho: float = DEFAULT_SURGEME_RHO) -> AnnotatedSwitches:
    """The gesture switches of ``procs``' annotated procedures, before and after the paper's
    surgeme compaction (which looks at all of them at once: pruning keeps the gestures of at
    least ``surgeme_rho`` of the procedures)."""
    pairs = [(p, f) for p in procs if (f := filled_gestures(p.gestures)) is not None]
    used, filled = [p for p, _ in pairs], [f for _, f in pairs]
    compacted = compact_surgemes(filled, surgeme_rho) if filled else []
    return AnnotatedSwitches(
        procedures=used, filled=filled, compacted=compacted,
        switch_s=[metrics.switch_times(f, p.times_s) for p, f in pairs],
        compacted_switch_s=[metrics.switch_times(c, p.times_s)
                            for p, c in zip(used, compacted, strict=True)])


def evaluate_labels(
    procs: Sequence[ProcedureLabels],
    cluster_windows: dict[int, tuple[float, float]],
    *,
    model_id: str,
    task: str,
    n_tsc_clusters: int,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    surgeme_rho: float = DEFAULT_SURGEME_RHO,
) -> Evaluation:
    """All Table 1 measures from per-frame labels (pure: no files, no database)."""
    if tolerance_s < 0:
        raise EvaluationError(f"tolerance must be >= 0 s, got {tolerance_s}")
    for p in procs:
        if not (p.times_s.shape == p.gestures.shape == p.pred.shape):
            raise EvaluationError(f"procedure {p.procedure_id}: per-frame arrays differ in length")
    ann = annotated_switches(procs, surgeme_rho)
    if not ann.procedures:
        raise NoAnnotationsError(f"task {task!r}: no procedure of model {model_id} has "
                                 "gesture annotations (/annotations/gesture)")
    used, filled, compacted = ann.procedures, ann.filled, ann.compacted
    true_switch_s, cp_switch_s = ann.switch_s, ann.compacted_switch_s
    kept = [(p.kept_times_s, p.kept_clusters) for p in used]
    ts, st = local_surgeme_scores(kept, cp_switch_s, tolerance_s)
    windowed = metrics.surgeme_agreement(
        cluster_windows, cp_switch_s, [sorted(set(p.kept_clusters)) for p in used]
    )
    counts = metrics.boundary_matches(true_switch_s, [p.kept_times_s for p in used],
                                      tolerance_s)
    bounds = metrics.scores_from_counts(counts)
    vocab = {g: i for i, g in enumerate(sorted({g for f in filled for g in set(f.tolist())}))}
    true_ids = [np.array([vocab[g] for g in f], dtype=np.int64) for f in filled]
    pred_ids = [p.pred.astype(np.int64) for p in used]
    nmi = metrics.nmi(true_ids, pred_ids)
    edit = metrics.edit_score(true_ids, metrics.match_labels(true_ids, pred_ids))
    ann_mean, ann_sd = _mean_sd([_n_segments(f) for f in filled])
    cp_mean, cp_sd = _mean_sd([_n_segments(c) for c in compacted])
    tsc_mean, _ = _mean_sd([len(p.kept_times_s) + 1 for p in used])
    return Evaluation(
        model_id=model_id, task=task, n_procedures=len(used),
        tsc_surgeme=_defined_mean(ts), surgeme_tsc=_defined_mean(st),
        boundary_precision=bounds.precision, boundary_recall=bounds.recall,
        boundary_f1=bounds.f1, boundary_tolerance_s=float(tolerance_s),
        nmi=nmi, edit_score=edit,
        annotated_segments_mean=ann_mean, annotated_segments_sd=ann_sd,
        compacted_segments_mean=cp_mean, compacted_segments_sd=cp_sd,
        n_tsc_clusters=int(n_tsc_clusters), tsc_segments_mean=tsc_mean,
        window_tsc_surgeme=windowed.tsc_surgeme, window_surgeme_tsc=windowed.surgeme_tsc,
        **_intervals(counts, ts, st), switches=switch_recall_by_pair(used, tolerance_s),
        clusters=cluster_agreement(kept, cp_switch_s, tolerance_s),
    )


def frame_labels(
    t_ns: np.ndarray, segments: Sequence[dict[str, Any]]
) -> np.ndarray:
    """Per frame, the cluster that opened its segment (``-1`` in the first segment)."""
    segs = sorted(segments, key=lambda s: s["segment_index"])
    if not segs:
        raise EvaluationError("procedure has no segments")
    starts = np.array([s["start_ns"] for s in segs], dtype=np.int64)
    lab = np.array([FIRST_SEGMENT_LABEL if s["start_cluster_id"] is None
                    else int(s["start_cluster_id"]) for s in segs], dtype=np.int64)
    idx = np.clip(np.searchsorted(starts, np.asarray(t_ns, dtype=np.int64), "right") - 1,
                  0, len(segs) - 1)
    return lab[idx]


def scored_sample(procedure_ids: Sequence[str], max_procedures: int | None) -> set[str]:
    """The ``max_procedures`` of ``procedure_ids`` a sampled evaluation scores (all when
    ``None`` or not more): those whose id has the smallest SHA-256. A procedure's place in
    the order never changes, so as a fleet grows the sample keeps the procedures it had, but
    for the few new ones that come before them: successive nights score almost the same
    procedures, and their models' figures stay comparable."""
    if max_procedures is None or len(procedure_ids) <= max_procedures:
        return set(procedure_ids)
    ranked = sorted(procedure_ids, key=lambda pid: hashlib.sha256(pid.encode()).hexdigest())
    return set(ranked[:max_procedures])


@dataclass
class LoadedLabels:
    """What :func:`load_procedure_labels` read."""

    procedures: list[ProcedureLabels]
    unreadable: dict[str, str]  # procedure id -> why its lake file could not be read
    considered: list[str]  # every procedure id before the sample


def load_procedure_labels(
    con: Any, data_root: str | os.PathLike[str], model_id: str, task: str, *,
    annotated_only: bool = False, max_procedures: int | None = None,
) -> LoadedLabels:
    """Every procedure segmented by the model, with its annotation and TSC labels per frame;
    with ``annotated_only``, not those ingested without annotation (their lake files are
    not read: what scoring needs on a fleet with a few annotated recordings); with
    ``max_procedures``, only :func:`scored_sample`'s of them (the others are not read). A
    procedure whose lake file is missing or cannot be read is left out, and noted in
    ``unreadable``."""
    segs_by: dict[str, list[dict]] = {}
    for s in reads.model_segments(con, model_id):
        segs_by.setdefault(s["procedure_id"], []).append(s)
    trans_by: dict[str, list[dict]] = {}
    for t in reads.model_transitions(con, model_id):
        trans_by.setdefault(t["procedure_id"], []).append(t)
    procedures = reads.segmented_procedures(con, model_id, annotated_only=annotated_only)
    ids = [p["procedure_id"] for p in procedures]
    chosen = scored_sample(ids, max_procedures)
    out = []
    unreadable: dict[str, str] = {}
    for proc in (p for p in procedures if p["procedure_id"] in chosen):
        pid = proc["procedure_id"]
        try:
            kin = lake.read_kinematics(data_root, task, pid, columns=(T_NS, GESTURE_COLUMN))
        except lake.READ_ERRORS as exc:  # nothing to compare with; the others still are
            unreadable[pid] = f"{type(exc).__name__}: {exc}"
            continue
        t_ns = kin.column(T_NS).to_numpy().astype(np.int64)
        kept = [t for t in trans_by.get(pid, []) if t["status"] == KEPT]
        out.append(ProcedureLabels(
            procedure_id=pid,
            times_s=(t_ns - int(proc["start_ns"])) / 1e9,
            gestures=np.asarray(kin.column(GESTURE_COLUMN).to_pylist(), dtype=object),
            pred=frame_labels(t_ns, segs_by[pid]),
            kept_times_s=np.array([t["t_s"] for t in kept], dtype=float),
            kept_clusters=[int(t["cluster_id"]) for t in kept],
        ))
    return LoadedLabels(out, unreadable, ids)


def evaluate_task(
    data_root: str | os.PathLike[str],
    task: str,
    *,
    tolerance_s: float = DEFAULT_TOLERANCE_S,
    store: bool = True,
    wait_s: float = 30.0,
    max_procedures: int | None = None,
) -> Evaluation:
    """Evaluate ``task``'s current model on its annotated procedures (at most
    ``max_procedures`` of them, :func:`scored_sample`); store the row."""
    data_root = Path(data_root)
    with warehouse.reader(data_root, wait_s=wait_s) as con:
        model = warehouse.current_model(con, task)
        if model is None:
            raise EvaluationError(f"task {task!r} has no current model (run `tsc-pipeline run`)")
        model_id = str(model["model_id"])
        clusters = [c for c in reads.model_clusters(con, model_id) if not c["pruned"]]
        loaded = load_procedure_labels(con, data_root, model_id, task, annotated_only=True,
                                       max_procedures=max_procedures)
    procs, unreadable = loaded.procedures, loaded.unreadable
    if unreadable and not procs:
        first = min(unreadable)
        raise EvaluationError(f"task {task!r}: no lake file of model {model_id}'s annotated "
                              f"procedures could be read ({len(unreadable)}; {first}: "
                              f"{unreadable[first]})")
    windows = {int(c["cluster_id"]): (float(c["time_lo_s"]), float(c["time_hi_s"]))
               for c in clusters}
    ev = evaluate_labels(procs, windows, model_id=model_id, task=task,
                         n_tsc_clusters=len(clusters), tolerance_s=tolerance_s)
    ev.unreadable = unreadable
    ev.n_annotated_procedures = len(loaded.considered)
    if store:
        with warehouse.writer(data_root, wait_s=wait_s) as con:
            warehouse.record_evaluation(con, ev.row(), ev.switch_rows(), ev.cluster_rows())
    return ev


def percent_text(v: float) -> str:
    """A fraction as a whole percentage; "n/a" where undefined."""
    return "n/a" if v != v else f"{100 * v:.0f}"


def _pct_range(lo: float, hi: float) -> str:
    return f"{percent_text(lo)}–{percent_text(hi)}"


def fraction_text(v: float) -> str:
    """A fraction to two places; "n/a" where undefined (e.g. the precision of a model that
    predicted no boundary), never a made-up 1.00."""
    return "n/a" if v != v else f"{v:.2f}"


def _switch_lines(ev: Evaluation) -> list[str]:
    """Which switches were found, the frequent gesture pairs one by one, the rest summed."""
    parts = []
    for name, pairs in pair_groups(ev.switches):
        n, k = group_counts(pairs)
        parts.append(f"{name} {k} of {n} ({percent_text(k / n)} %)")
    if not parts:
        return []
    return [f"annotated switches found (±{ev.boundary_tolerance_s:g} s), by gesture pair: "
            + "; ".join(parts)]


def cluster_agreement_text(ev: Evaluation) -> str | None:
    """How many kept clusters hold one switch in most of their procedures, and which hold
    none in most (the clusters TSC-Surgeme loses); None without scored clusters."""
    if not ev.clusters:
        return None
    one = sum(2 * c.n_one_switch > c.n_procedures for c in ev.clusters)
    none = [c.cluster_id for c in ev.clusters if 2 * c.n_no_switch > c.n_procedures]
    text = (f"kept clusters holding one switch (±{ev.boundary_tolerance_s:g} s) in most of "
            f"their procedures: {one} of {len(ev.clusters)}")
    if none:
        text += f"; holding none in most: {len(none)} (clusters {', '.join(map(str, none))})"
    return text


def _scored_text(n_scored: int, n_annotated: int) -> str:
    if n_annotated <= n_scored:
        return f"{n_scored} annotated procedures"
    return f"{n_scored} of {n_annotated} annotated procedures scored"


def format_evaluation(ev: Evaluation) -> str:
    """The evaluation as the paper's Table 1 plus the boundary/NMI/edit line."""
    pct, frac = percent_text, fraction_text
    head = (f"{'task':<16} {'surgeme segments':>17} {'segments + C/P':>15} {'TSC clusters':>13} "
            f"{'TSC-Surgeme %':>14} {'Surgeme-TSC %':>14}")
    row = (f"{ev.task:<16} {ev.annotated_segments_mean:>9.1f} ± {ev.annotated_segments_sd:<5.1f} "
           f"{ev.compacted_segments_mean:>7.1f} ± {ev.compacted_segments_sd:<5.2f} "
           f"{ev.n_tsc_clusters:>13d} {pct(ev.tsc_surgeme):>14} {pct(ev.surgeme_tsc):>14}")
    tail = (f"boundaries ±{ev.boundary_tolerance_s:g} s: precision "
            f"{frac(ev.boundary_precision)}, recall {frac(ev.boundary_recall)}, F1 "
            f"{frac(ev.boundary_f1)}; NMI {ev.nmi:.2f}; "
            f"edit score {ev.edit_score:.2f}; TSC segments per procedure "
            f"{ev.tsc_segments_mean:.1f}")
    windows = (f"TSC-Surgeme / Surgeme-TSC above: each cluster's extent = its transitions in "
               f"each procedure ±{ev.boundary_tolerance_s:g} s; with the clusters' global time "
               f"windows instead: {pct(ev.window_tsc_surgeme)} / {pct(ev.window_surgeme_tsc)} %")
    spread = (f"95 % intervals over these procedures (bootstrap, model fixed): "
              f"TSC-Surgeme {_pct_range(ev.tsc_surgeme_ci_lo, ev.tsc_surgeme_ci_hi)} %, "
              f"Surgeme-TSC {_pct_range(ev.surgeme_tsc_ci_lo, ev.surgeme_tsc_ci_hi)} %, "
              f"boundary F1 {frac(ev.boundary_f1_ci_lo)}–{frac(ev.boundary_f1_ci_hi)}")
    left_out = [f"not scored, lake file unreadable: {pid}: {why}"
                for pid, why in sorted(ev.unreadable.items())]
    agreement = cluster_agreement_text(ev)
    return "\n".join([
        f"model {ev.model_id}: {_scored_text(ev.n_procedures, ev.n_annotated_procedures)}",
        *left_out, head, row, tail, windows, spread, *_switch_lines(ev),
        *([agreement] if agreement else []),
        "paper (JIGSAWS): needle passing 19.3 ± 3.2 | 14.4 ± 2.57 | 11 | 83 | 74; "
        "suturing 20.3 ± 3.5 | 15.9 ± 3.11 | 13 | 73 | 66",
    ])
