"""How much of a fit another random state would give again (beyond the paper).

TSC's DP-GMMs start from random draws, so a fit is one draw among several: on JIGSAWS, where
a procedure is cut hardly depends on the random state, but some kept clusters are made by one
draw and not by the others (README, "Which switches are missed": with random states 0-9 the
clusters whose transitions other fits do not keep are those that hold no annotated switch on
suturing, area under the ROC curve 0.93, though not on knot tying, 0.46).

A kept transition's *agreement* is the fraction of other fits (refits of the same procedures
with other random states) that keep a transition within ``window_s`` of it in the same
procedure; a kept cluster's *stability* is the mean agreement of its kept transitions, and its
*cohesion* the mean share of them that one cluster of a refit holds (the refits make these cuts
and group them together; cohesion 0.93 / 0.48 there). None needs an annotation: they say how
reproducible a model is, not whether it is right.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sklearn.base import clone

from tsc.types import KEPT, TransitionState


@dataclass(frozen=True)
class KeptTransitions:
    """One fit's kept transitions in one procedure: their times and clusters, in time order."""

    times: np.ndarray  # float, seconds (or frames) as the fit's ``times``
    clusters: np.ndarray  # int, the kept cluster of each


def kept_transitions(states: Sequence[TransitionState], n_demos: int) -> list[KeptTransitions]:
    """Per demo ``0 .. n_demos - 1``, the kept ones of a fit's ``transition_states_``."""
    by_demo: list[list[TransitionState]] = [[] for _ in range(n_demos)]
    for ts in states:
        if ts.status == KEPT:
            if not 0 <= ts.demo < n_demos:
                raise ValueError(f"a kept transition of demo {ts.demo}, outside 0..{n_demos - 1}")
            by_demo[ts.demo].append(ts)
    out = []
    for kept in by_demo:
        kept.sort(key=lambda ts: ts.time)
        out.append(KeptTransitions(np.array([ts.time for ts in kept], dtype=float),
                                   np.array([ts.cluster for ts in kept], dtype=np.int64)))
    return out


def refit_kept(estimator: Any, demos: Sequence[np.ndarray], times: Sequence[np.ndarray] | None,
               random_states: Sequence[int]) -> list[list[KeptTransitions]]:
    """Per random state, the kept transitions of ``estimator`` (its parameters, cloned) refitted
    on ``demos`` with that random state: what a fit of the same data would have given with
    another draw."""
    out = []
    for seed in random_states:
        refit = clone(estimator).set_params(random_state=int(seed)).fit(demos, times=times)
        out.append(kept_transitions(refit.transition_states_, len(demos)))
    return out


def transition_agreement(times: Sequence[np.ndarray],
                         others: Sequence[Sequence[np.ndarray]],
                         window_s: float) -> list[np.ndarray]:
    """Per procedure, per transition of ``times[i]``: the fraction of the fits in ``others``
    (each a sequence of per-procedure transition times, in the same procedure order) with a
    transition within ``window_s`` of it in procedure ``i``."""
    if not others:
        raise ValueError("agreement needs at least one other fit")
    if window_s < 0:
        raise ValueError(f"window_s must be >= 0, got {window_s}")
    for k, other in enumerate(others):
        if len(other) != len(times):
            raise ValueError(f"other fit {k} has {len(other)} procedures, not {len(times)}")
    out = []
    for i, t in enumerate(times):
        t = np.asarray(t, dtype=float)
        agree = np.zeros(t.size)
        for other in others:
            u = np.sort(np.asarray(other[i], dtype=float))
            agree += _has_one_within(t, u, window_s)
        out.append(agree / len(others))
    return out


def _has_one_within(t: np.ndarray, u: np.ndarray, window_s: float) -> np.ndarray:
    """For each of ``t``: whether the sorted ``u`` has a value within ``window_s`` of it."""
    return (_nearest_within(t, u, window_s) >= 0).astype(float)


def _nearest_within(t: np.ndarray, u: np.ndarray, window_s: float) -> np.ndarray:
    """For each of ``t``: the index of the nearest of the sorted ``u`` if it is within
    ``window_s``, else -1."""
    if not u.size:
        return np.full(t.size, -1, dtype=np.int64)
    j = np.searchsorted(u, t)
    right = np.minimum(j, u.size - 1)
    left = np.maximum(j - 1, 0)
    nearest = np.where(np.abs(u[left] - t) <= np.abs(u[right] - t), left, right)
    return np.where(np.abs(u[nearest] - t) <= window_s, nearest, -1)


def cluster_stability(clusters: Sequence[np.ndarray],
                      agreement: Sequence[np.ndarray]) -> dict[int, float]:
    """Per cluster id: the mean agreement of its transitions over every procedure
    (``clusters[i]`` and ``agreement[i]``: procedure ``i``'s transitions, in the same order).
    A cluster without transitions has no entry."""
    if len(clusters) != len(agreement):
        raise ValueError(f"{len(clusters)} procedures of clusters, {len(agreement)} of agreement")
    ids = np.concatenate([np.asarray(c, dtype=np.int64) for c in clusters] or [np.empty(0, int)])
    agree = np.concatenate([np.asarray(a, dtype=float) for a in agreement] or [np.empty(0)])
    if ids.shape != agree.shape:
        raise ValueError(f"{ids.size} transitions' clusters but {agree.size} agreements")
    return {int(c): float(agree[ids == c].mean()) for c in np.unique(ids)}


def cluster_cohesion(mine: Sequence[KeptTransitions],
                     refits: Sequence[Sequence[KeptTransitions]],
                     window_s: float) -> dict[int, float]:
    """Per kept cluster of ``mine`` (one fit's kept transitions per procedure): the mean over
    ``refits`` of the largest share of its transitions that one cluster of the refit holds.
    Each transition is matched to the refit's nearest kept transition within ``window_s`` in
    the same procedure; one without a match counts against. 1: every refit makes its cuts and
    groups them together; at most its stability (the share matched at all)."""
    if not refits:
        raise ValueError("cohesion needs at least one refit")
    for k, refit in enumerate(refits):
        if len(refit) != len(mine):
            raise ValueError(f"refit {k} has {len(refit)} procedures, not {len(mine)}")
    ids = np.concatenate([k.clusters for k in mine] or [np.empty(0, np.int64)])
    totals = dict.fromkeys((int(c) for c in np.unique(ids)), 0.0)
    for refit in refits:
        matched = np.concatenate([_matched_clusters(m, r, window_s)
                                  for m, r in zip(mine, refit, strict=True)]
                                 or [np.empty(0, np.int64)])
        for c in totals:
            theirs = matched[(ids == c) & (matched >= 0)]
            most = np.unique(theirs, return_counts=True)[1].max() if theirs.size else 0
            totals[c] += most / np.count_nonzero(ids == c)
    return {c: float(v / len(refits)) for c, v in totals.items()}


def _matched_clusters(mine: KeptTransitions, refit: KeptTransitions,
                      window_s: float) -> np.ndarray:
    """For each of ``mine``'s transitions, the refit's cluster of its match (-1: none)."""
    if not refit.times.size:
        return np.full(mine.times.size, -1, dtype=np.int64)
    order = np.argsort(refit.times, kind="stable")
    nearest = _nearest_within(mine.times, refit.times[order], window_s)
    return np.where(nearest >= 0, refit.clusters[order][np.maximum(nearest, 0)], -1)

