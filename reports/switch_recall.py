"""Which annotated gesture switches a segmentation finds, by the two gestures they join.

Boundary recall says how many switches were found, not which: on JIGSAWS suturing nearly all
the switches TSC misses are of one kind (needle positioning to needle pushing, "G2 > G3"). A
switch counts as found when boundary F1's one-to-one matching pairs it with a predicted
boundary within the tolerance (``tsc.metrics.matched_boundaries``), so the counts over all
pairs add up to the boundary recall's numerator.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tsc import metrics
from tsc.labels import filled_gestures

#: A gesture pair is shown on its own from this share of the switches; the rest are summed.
FREQUENT_PAIR_SHARE = 0.05


class AnnotatedPrediction(Protocol):
    """What is read of a procedure (``reports.evaluate.ProcedureLabels`` has it)."""

    times_s: np.ndarray
    gestures: np.ndarray
    kept_times_s: np.ndarray


@dataclass(frozen=True)
class PairRecall:
    """The switches from gesture ``before`` to gesture ``after`` and how many were found."""

    before: str
    after: str
    n_switches: int
    n_found: int

    @property
    def recall(self) -> float:
        return self.n_found / self.n_switches if self.n_switches else float("nan")


def switch_recall_by_pair(
    procs: Sequence[AnnotatedPrediction],
    tolerance_s: float,
    boundaries_s: Sequence[np.ndarray] | None = None,
) -> list[PairRecall]:
    """Per gesture pair, the annotated switches of ``procs`` and those found, most frequent
    pair first (ties by name). The predicted boundaries are each procedure's kept
    transitions, or ``boundaries_s[i]`` (seconds from its start) when given; procedures
    without annotation are left out."""
    if tolerance_s < 0:
        raise ValueError(f"tolerance must be >= 0 s, got {tolerance_s}")
    if boundaries_s is not None and len(boundaries_s) != len(procs):
        raise ValueError(f"{len(boundaries_s)} boundary arrays for {len(procs)} procedures")
    counts: dict[tuple[str, str], list[int]] = {}
    for i, p in enumerate(procs):
        gestures = filled_gestures(p.gestures)
        if gestures is None:
            continue
        frames = metrics.boundaries_from_labels(gestures)
        predicted = p.kept_times_s if boundaries_s is None else boundaries_s[i]
        found = metrics.matched_boundaries(p.times_s[frames], predicted, tolerance_s)
        for frame, hit in zip(frames.tolist(), found.tolist(), strict=True):
            c = counts.setdefault((str(gestures[frame - 1]), str(gestures[frame])), [0, 0])
            c[0] += 1
            c[1] += int(hit)
    out = [PairRecall(a, b, n, k) for (a, b), (n, k) in counts.items()]
    return sorted(out, key=lambda r: (-r.n_switches, r.before, r.after))


def pair_groups(
    recalls: Sequence[PairRecall], share: float = FREQUENT_PAIR_SHARE
) -> list[tuple[str, list[PairRecall]]]:
    """How a summary shows ``recalls``: each pair holding at least ``share`` of all the
    switches on its own line (``"G2 → G3"``, in their order), then the others on one line
    (``"18 other pairs"``), each line with the pairs it sums; empty without switches."""
    total = sum(r.n_switches for r in recalls)
    if not total:
        return []
    shown = [r for r in recalls if r.n_switches >= share * total]
    rest = [r for r in recalls if r not in shown]
    groups = [(f"{r.before} → {r.after}", [r]) for r in shown]
    return groups + ([(f"{len(rest)} other pairs", rest)] if rest else [])


def group_counts(pairs: Sequence[PairRecall]) -> tuple[int, int]:
    """(switches, found) summed over ``pairs``."""
    return sum(r.n_switches for r in pairs), sum(r.n_found for r in pairs)
