"""Where TSC-Surgeme is lost on real recordings, and whether a rule without the annotations
could see it (``benchmarks/jigsaws_diagnose.py``; README, "Which switches are missed").

TSC-Surgeme counts, in each procedure, the kept clusters whose transitions there come within
the tolerance of exactly one compacted gesture switch (``reports.evaluate.cluster_extents``).
This module breaks that figure down by (procedure, cluster) pair and by cluster, over the fits
of several random states, and asks of each statistic a pruning rule could read from a fit (its
support, its width on the aligned clock, its state covariance, the stability of its
transitions across random states, ...) how well it tells the clusters that hold one switch in
most of their procedures from those that do not: the area under the ROC curve (0.5: no better
than chance; above 0.5 the statistic is higher in the clusters that hold a switch). Dropping
the clusters wide on the aligned clock, or the unstable ones (the statistics that separate
best on suturing), shows what such a rule trades.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from sklearn.metrics import roc_auc_score

from flows.defaults import STABILITY_WINDOW_S
from jigsaws_bench import core
from reports.evaluate import ProcedureLabels, annotated_switches, cluster_agreement
from tsc.stability import (
    KeptTransitions,
    cluster_cohesion,
    cluster_stability,
    transition_agreement,
)

#: The statistics of a kept cluster a rule could read without annotations: name -> meaning.
STATISTICS: dict[str, str] = {
    "support": "fraction of the fitted procedures with a kept transition of it",
    "transitions_per_procedure": "its kept transitions per procedure that has one",
    "aligned_width": "its window on the aligned clock (`fraction_hi - fraction_lo`, 4 sd)",
    "log_det_covariance": "log-determinant of its state covariance",
    "slot": "1 for a slot of a repeated region (`repeat_split=\"order\"`), else 0",
    "stability": "mean over its transitions of the fraction of the other random states' fits "
                 "that keep a transition within 0.5 s in the same procedure",
    "cohesion": "mean over the other random states' fits of the largest share of its "
                "transitions that one of their clusters holds (matched within 0.5 s)",
}
#: The statistics whose trade-off is shown: name -> (drop the clusters above the threshold,
#: else below; thresholds). The two that separate best on suturing.
TRADEOFFS: dict[str, tuple[bool, tuple[float, ...]]] = {
    "aligned_width": (True, (0.25, 0.20, 0.16, 0.12)),
    "stability": (False, (0.6, 0.7, 0.8)),
    "cohesion": (False, (0.4, 0.5, 0.6, 0.7)),
}
TOLERANCE_S = core.TOLERANCES_S[0]


@dataclass(frozen=True)
class Fit:
    """One refit: its random state, the estimator and its prediction per procedure."""

    random_state: int
    estimator: Any
    labels: list[ProcedureLabels]

    @property
    def kept_clusters(self) -> list[Any]:
        return [c for c in self.estimator.clusters_ if not c.pruned]


@dataclass(frozen=True)
class ClusterRow:
    """One kept cluster of one fit: in how many annotated procedures its extent holds 0, 1 or
    2+ compacted switches, and its :data:`STATISTICS`."""

    random_state: int
    cluster_id: int
    held: tuple[int, int, int]
    statistics: dict[str, float]

    @property
    def holds_a_switch(self) -> bool:
        """Exactly one switch in most of the annotated procedures it appears in."""
        return 2 * self.held[1] > sum(self.held)


def refits(procs: Sequence[core.BenchProcedure], states: Sequence[int],
           overrides: dict[str, Any] | None = None) -> list[Fit]:
    """The pipeline's TSC refitted once per random state."""
    fits = []
    for seed in states:
        est = core.fit_tsc(procs, seed, overrides)
        fits.append(Fit(int(seed), est, core.fitted_labels(procs, est)))
    return fits


def transition_stability(fits: Sequence[Fit], window_s: float = STABILITY_WINDOW_S
                         ) -> list[list[np.ndarray]]:
    """Per fit, per procedure, per kept transition: the fraction of the *other* fits with a
    kept transition within ``window_s`` of it in the same procedure (NaN with one fit;
    ``tsc.stability.transition_agreement``, as ``tsc-pipeline stability`` measures it)."""
    times = [[k.times for k in kept_of(fit)] for fit in fits]
    out = []
    for i, mine in enumerate(times):
        others = [t for j, t in enumerate(times) if j != i]
        out.append(transition_agreement(mine, others, window_s) if others
                   else [np.full(t.size, np.nan) for t in mine])
    return out


def _agreement(fit: Fit, tolerance_s: float) -> dict[int, tuple[int, int, int]]:
    """Per kept cluster: in how many annotated procedures its extent holds 0, 1, 2+ compacted
    switches (``reports.evaluate.cluster_agreement``, as ``evaluate`` stores it)."""
    ann = annotated_switches(fit.labels)
    kept = [(p.kept_times_s, p.kept_clusters) for p in ann.procedures]
    return {a.cluster_id: (a.n_no_switch, a.n_one_switch, a.n_several_switches)
            for a in cluster_agreement(kept, ann.compacted_switch_s, tolerance_s)}


def kept_of(fit: Fit) -> list[KeptTransitions]:
    """A fit's kept transitions per procedure, as ``tsc.stability`` takes them."""
    return [KeptTransitions(np.asarray(p.kept_times_s, dtype=float),
                            np.asarray(p.kept_clusters, dtype=np.int64)) for p in fit.labels]


def transition_cohesion(fits: Sequence[Fit], window_s: float = STABILITY_WINDOW_S
                        ) -> list[dict[int, float]]:
    """Per fit, per kept cluster: its cohesion against the *other* fits
    (``tsc.stability.cluster_cohesion``; empty with one fit)."""
    kept = [kept_of(fit) for fit in fits]
    return [cluster_cohesion(mine, [k for j, k in enumerate(kept) if j != i], window_s)
            if len(kept) > 1 else {} for i, mine in enumerate(kept)]


def cluster_rows(fit: Fit, stability: Sequence[np.ndarray],
                 tolerance_s: float = TOLERANCE_S,
                 cohesion: Mapping[int, float] | None = None) -> list[ClusterRow]:
    """One :class:`ClusterRow` per kept cluster of ``fit`` (``stability``: its entry of
    :func:`transition_stability`; ``cohesion``: of :func:`transition_cohesion`)."""
    held = _agreement(fit, tolerance_s)
    n_procs = len(fit.labels)
    rows = []
    by_cluster = cluster_stability([k.clusters for k in kept_of(fit)], stability)
    for c in fit.kept_clusters:
        width = (np.nan if c.fraction_lo is None else float(c.fraction_hi - c.fraction_lo))
        rows.append(ClusterRow(
            random_state=fit.random_state, cluster_id=int(c.cluster_id),
            held=held.get(int(c.cluster_id), (0, 0, 0)),
            statistics={
                "support": c.n_demos / n_procs,
                "transitions_per_procedure": c.n_transitions / max(c.n_demos, 1),
                "aligned_width": width,
                "log_det_covariance": float(np.linalg.slogdet(c.state_cov)[1]),
                "slot": float(c.region is not None),
                "stability": by_cluster.get(int(c.cluster_id), np.nan),
                "cohesion": (cohesion or {}).get(int(c.cluster_id), np.nan),
            }))
    return rows


def separability(rows: Sequence[ClusterRow], statistic: str) -> float:
    """Area under the ROC curve of ``statistic`` for :attr:`ClusterRow.holds_a_switch`, over
    the annotated clusters with a defined value (NaN when one class is empty)."""
    pairs = [(r.holds_a_switch, r.statistics[statistic]) for r in rows
             if sum(r.held) and np.isfinite(r.statistics[statistic])]
    return _auc([h for h, _ in pairs], [v for _, v in pairs])


def _auc(positive: Sequence[bool], score: Sequence[float]) -> float:
    """Area under the ROC curve of ``score`` for ``positive``; NaN when one class is empty."""
    y = np.asarray(positive, dtype=bool)
    if y.size == 0 or y.all() or not y.any():
        return float("nan")
    return float(roc_auc_score(y, np.asarray(score, dtype=float)))


def stability_separability(fits: Sequence[Fit], stability: Sequence[Sequence[np.ndarray]],
                           tolerance_s: float = TOLERANCE_S) -> float:
    """Area under the ROC curve of a kept transition's stability for its lying within
    ``tolerance_s`` of a compacted switch, over every fit's annotated procedures."""
    near, score = [], []
    for fit, per_proc in zip(fits, stability, strict=True):
        ann = annotated_switches(fit.labels)
        by_id = dict(zip((p.procedure_id for p in ann.procedures), ann.compacted_switch_s,
                         strict=True))
        for p, s in zip(fit.labels, per_proc, strict=True):
            if p.procedure_id not in by_id:
                continue
            t = np.asarray(p.kept_times_s, dtype=float)
            sw = by_id[p.procedure_id]
            near.extend((np.abs(t[:, None] - sw[None, :]) <= tolerance_s).any(axis=1).tolist())
            score.extend(s.tolist())
    return _auc(near, score)


def without_clusters(labels: Sequence[ProcedureLabels], dropped: set[int]
                     ) -> list[ProcedureLabels]:
    """``labels`` with the kept transitions of the ``dropped`` clusters removed."""
    out = []
    for p in labels:
        keep = np.array([int(c) not in dropped for c in p.kept_clusters], dtype=bool)
        out.append(replace(p, kept_times_s=np.asarray(p.kept_times_s)[keep],
                           kept_clusters=[c for c, k in zip(p.kept_clusters, keep, strict=True)
                                          if k]))
    return out


def tradeoff(fits: Sequence[Fit], rows: Sequence[ClusterRow], statistic: str,
             thresholds: Sequence[float], drop_above: bool) -> list[tuple[float, np.ndarray]]:
    """Per threshold (NaN first: nothing dropped), the mean over the fits of (kept clusters,
    boundary F1, TSC-Surgeme, Surgeme-TSC) at ±1 s once every kept cluster whose ``statistic``
    lies above (``drop_above``), else below, the threshold is dropped."""
    out = []
    for thr in (np.nan, *thresholds):
        per_fit = []
        for fit in fits:
            mine = [r for r in rows if r.random_state == fit.random_state]
            value = {r.cluster_id: r.statistics[statistic] for r in mine}
            dropped = {c for c, v in value.items()
                       if np.isfinite(thr) and (v > thr if drop_above else v < thr)}
            n = len(fit.kept_clusters) - len(dropped)
            ev = core.evaluations(without_clusters(fit.labels, dropped),
                                  n_clusters=n)[TOLERANCE_S]
            per_fit.append((n, ev.boundary_f1, ev.tsc_surgeme, ev.surgeme_tsc))
        out.append((float(thr), np.mean(np.array(per_fit, dtype=float), axis=0)))
    return out


def _breakdown_lines(rows: Sequence[ClusterRow], n_fits: int) -> list[str]:
    held = np.array([r.held for r in rows], dtype=float).sum(axis=0)
    share = 100 * held / max(held.sum(), 1)
    lost = sum(2 * r.held[0] > sum(r.held) for r in rows)
    return [f"(procedure, kept cluster) pairs whose cluster's transitions there come within "
            f"±{TOLERANCE_S:g} s of 0 / 1 / 2+ compacted switches: **{share[0]:.0f} / "
            f"{share[1]:.0f} / {share[2]:.0f} %**; clusters holding none in most of their "
            f"procedures: {lost / n_fits:.1f} of {len(rows) / n_fits:.1f} per fit.", ""]


def report(task: str, fits: Sequence[Fit], rows: Sequence[ClusterRow], transition_auc: float,
           tradeoffs: Sequence[tuple[str, bool, list[tuple[float, np.ndarray]]]]) -> str:
    """The Markdown section of one task."""
    states = ", ".join(str(f.random_state) for f in fits)
    held = sum(r.holds_a_switch for r in rows)
    lines = [f"### {task}, random states {states}", "", *_breakdown_lines(rows, len(fits)),
             f"How well a statistic of a kept cluster tells the {held} clusters that hold one "
             f"switch in most of their procedures from the other {len(rows) - held} (area "
             "under the ROC curve; 0.5 is chance, above 0.5 the statistic is higher in those "
             "that hold a switch):", "",
             "| statistic | what it is | AUC |", "| --- | --- | ---: |"]
    for name, meaning in STATISTICS.items():
        lines.append(f"| `{name}` | {meaning} | {separability(rows, name):.2f} |")
    lines += ["", f"A kept transition's stability as a test of its lying within ±{TOLERANCE_S:g}"
              f" s of a compacted switch: AUC {transition_auc:.2f}.", ""]
    for statistic, drop_above, table in tradeoffs:
        side = "above" if drop_above else "below"
        lines += [f"Dropping the clusters whose `{statistic}` is {side} a threshold (means over "
                  "the fits; the first row drops nothing):", "",
                  f"| {side} | kept clusters | F1 ±1 s | TSC-Surgeme % | Surgeme-TSC % |",
                  "| ---: | ---: | ---: | ---: | ---: |"]
        for thr, (n, f1, ts, st) in table:
            shown = "—" if np.isnan(thr) else f"{thr:.2f}"
            lines.append(f"| {shown} | {n:.1f} | {f1:.3f} | {100 * ts:.1f} | {100 * st:.1f} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def diagnose(task: str, procs: Sequence[core.BenchProcedure], states: Sequence[int],
             overrides: Mapping[str, Any] | None = None) -> str:
    """Refit, break down and report one task (:func:`report`); two random states at least."""
    if len(states) < 2:
        raise ValueError("the stability of a transition needs two random states at least, "
                         f"got {len(states)}")
    fits = refits(procs, states, dict(overrides or {}))
    stability = transition_stability(fits)
    cohesion = transition_cohesion(fits)
    rows = [r for fit, s, c in zip(fits, stability, cohesion, strict=True)
            for r in cluster_rows(fit, s, cohesion=c)]
    tables = [(name, above, tradeoff(fits, rows, name, thresholds, above))
              for name, (above, thresholds) in TRADEOFFS.items()]
    return report(task, fits, rows, stability_separability(fits, stability), tables)
