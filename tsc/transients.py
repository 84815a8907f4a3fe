"""One boundary for a change the regime model could not resolve (beyond the paper).

The change-point search puts no two regime changes closer than its shortest segment
(``min_segment_frames``). On real recordings a gesture switch often comes with two kept
transitions exactly that far apart: one motion change spread over a short transient (the arm
slows, the jaw opens, the next motion starts), which the search can only cut at both ends.
Which end an annotator marks differs by task (JIGSAWS: the first on suturing, the second on
knot tying), so neither end is the better guess; the middle of the transient is the one
within half its length of both.

:func:`merge_transients` makes each such pair one kept transition at its middle frame, in
the cluster of the first (clusters are fitted, and new transitions joined to them, on the
states at the regime changes, before this step); the second is pruned.

A cluster can lose the transitions of some demos that way (the second ends of transients
gather in clusters of their own): :func:`thinned_clusters` finds those whose kept transitions
then come from fewer than ``rho`` of the demos, which the estimator prunes, as the paper prunes
a cluster of too few demos (section 5.3).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from tsc.clustering import below_rho
from tsc.types import COMPACTED, KEPT, PRUNED, TransitionCluster, TransitionState


def merge_transients(states: Sequence[TransitionState], x: np.ndarray, tau: np.ndarray,
                     max_frames: int) -> int:
    """In place, on the transitions of one demo ``x`` (times ``tau``): every two consecutive
    kept transitions at most ``max_frames`` apart, with no compacted loop between them,
    become one (pairs taken from the earliest; a merged transition is not merged again).
    The first moves to the middle frame ``(a + b) // 2``, with that frame's time, state and
    compaction shift kept; the second is pruned. Returns the number of pairs merged."""
    ordered = sorted((s for s in states if s.status in (KEPT, COMPACTED)),
                     key=lambda s: s.frame)
    merged = 0
    previous: TransitionState | None = None
    for s in ordered:
        if s.status != KEPT:
            previous = None  # a compacted loop in between: the two are not one change
            continue
        if previous is not None and s.frame - previous.frame <= max_frames:
            mid = (previous.frame + s.frame) // 2
            shift = previous.time - previous.shifted_time
            previous.frame = int(mid)
            previous.time = float(tau[mid])
            previous.shifted_time = float(tau[mid] - shift)
            previous.state = np.array(x[mid], copy=True)
            s.status, s.cluster = PRUNED, None
            merged += 1
            previous = None
            continue
        previous = s
    return merged


def thinned_clusters(states: Iterable[TransitionState], clusters: Sequence[TransitionCluster],
                     n_demos: int, rho: float) -> list[int]:
    """Ids of the kept ``clusters`` whose kept ``states`` come from fewer than a fraction
    ``rho`` of the ``n_demos`` demos (the cluster-pruning rule, on what the merge left)."""
    demos: dict[int, set[int]] = {}
    for s in states:
        if s.status == KEPT and s.cluster is not None:
            demos.setdefault(int(s.cluster), set()).add(s.demo)
    return [c.cluster_id for c in clusters if not c.pruned
            and below_rho(len(demos.get(c.cluster_id, ())) / n_demos, rho)]
