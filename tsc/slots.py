"""Repeated visits of one state region, told apart by their order in each demo (beyond the
paper; ``repeat_split="order"``, step 7, the pipeline's).

A transition cluster is one transition per demo. The paper splits a state region by a DP-GMM
over its transitions' times, which separates repeated visits (suturing's four throws) only
where demos agree on when they happen: knot tying's consecutive motion changes 3-5 s apart in
one small workspace, made by operators of different speed, stay in one time sub-cluster that
the median demo visits ``m >= 2`` times. Such a sub-cluster (a region, here) is cut into ``m``
slots: the slots' times are the
median visit times of the demos with exactly ``m`` visits (on the axis given, the fraction of
each demo's duration), and each demo's visits take slots in their time order, each the slot
that makes the order-preserving assignment closest in time (a demo with fewer visits skips
the slots it lacks; one with more shares slots between neighbours). ``segment`` gives a new
demo's transitions the slots of a region the same way (:func:`reassign_in_order`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from tsc.clock import DemoClock
from tsc.types import KEPT, TransitionCluster, TransitionState


def _visits_by_demo(times: np.ndarray, demo: np.ndarray) -> list[np.ndarray]:
    """The indices of each demo's visits, in time order (ties in index order): one sort, not a
    scan of every visit per demo."""
    order = np.lexsort((times, demo))
    cuts = np.flatnonzero(np.diff(demo[order]) != 0) + 1
    return np.split(order, cuts)


def _slot_times_of(times: np.ndarray, visits: list[np.ndarray], m: int) -> np.ndarray:
    full = [times[idx] for idx in visits if idx.size == m]
    if full:
        return np.median(np.vstack(full), axis=0)
    return np.quantile(times, (np.arange(m) + 0.5) / m)


def slot_times(times: np.ndarray, demo: np.ndarray, m: int) -> np.ndarray:
    """The ``m`` slot times: per visit rank, the median time over the demos with exactly ``m``
    visits; without such a demo, the ``(k + 0.5) / m`` quantiles of all the times."""
    times = np.asarray(times, dtype=np.float64)
    return _slot_times_of(times, _visits_by_demo(times, np.asarray(demo)), m)


def assign_ordered(times: np.ndarray, slots: np.ndarray) -> np.ndarray:
    """The slot of each of one demo's visits (``times`` sorted ascending): the assignment that
    keeps their order and minimises the summed distance to the slots' times. Visits take
    distinct slots while there are no more visits than slots, else neighbours may share.

    Dynamic programme over (visit, slot), O(n m^2) for n visits and m slots."""
    t = np.asarray(times, dtype=np.float64)
    s = np.asarray(slots, dtype=np.float64)
    n, m = t.size, s.size
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    strict = n <= m  # each visit its own slot
    cost = np.abs(t[:, None] - s[None, :])
    total = np.full((n, m), np.inf)
    back = np.zeros((n, m), dtype=np.int64)
    total[0] = cost[0]
    for k in range(1, n):
        for j in range(m):
            last = j - 1 if strict else j  # the previous visit's slot is at most this
            if last < 0:
                continue
            prev = int(np.argmin(total[k - 1, : last + 1]))
            total[k, j] = cost[k, j] + total[k - 1, prev]
            back[k, j] = prev
    out = np.zeros(n, dtype=np.int64)
    out[-1] = int(np.argmin(total[-1]))
    for k in range(n - 1, 0, -1):
        out[k - 1] = back[k, out[k]]
    return out


def ordered_slots(times: np.ndarray, demo: np.ndarray, m: int) -> np.ndarray:
    """The slot (0 .. m-1) of every visit of one region: :func:`slot_times`, then each demo's
    visits by :func:`assign_ordered` in their time order."""
    times = np.asarray(times, dtype=np.float64)
    visits = _visits_by_demo(times, np.asarray(demo))
    slots = _slot_times_of(times, visits, m)
    out = np.zeros(times.size, dtype=np.int64)
    for idx in visits:
        out[idx] = assign_ordered(times[idx], slots)
    return out


def regions(clusters: Sequence[TransitionCluster]) -> dict[int, list[TransitionCluster]]:
    """The slots of each region among ``clusters``, in time order (a model file written before
    regions has the class default, None, for every cluster: no region)."""
    found: dict[int, list[TransitionCluster]] = {}
    for c in clusters:
        if c.region is not None and c.fraction_lo is not None and c.fraction_hi is not None:
            found.setdefault(c.region, []).append(c)
    return {r: sorted(slots, key=lambda c: c.fraction_lo + c.fraction_hi)
            for r, slots in found.items()}


def regions_as_one(clusters: Sequence[TransitionCluster]) -> list[TransitionCluster]:
    """What ``segment`` tests a new transition against before :func:`reassign_in_order`:
    ``clusters`` with each region's slots replaced by one cluster under its first slot's id,
    the region as the time split left it: the slots' pooled ellipsoid (their moments weighted
    by their transitions) and the hull of their windows. A slot is a share of its region's
    transitions, so its own ellipsoid and window are narrower than where a new procedure's
    visit may fall, and which slot it is, is decided by order, as in ``fit``."""
    by_region = regions(clusters)
    first = {slots[0].cluster_id: slots for slots in by_region.values()}
    in_region = {c.cluster_id for slots in by_region.values() for c in slots}
    out: list[TransitionCluster] = []
    for c in clusters:
        if c.cluster_id in first:
            out.append(_pooled(first[c.cluster_id]))
        elif c.cluster_id not in in_region:
            out.append(c)
    return out


def _pooled(slots: list[TransitionCluster]) -> TransitionCluster:
    """One cluster of a region's slots: the mean and covariance of the mixture of their
    Gaussians (weighted by transitions), the hull of their windows, under the first's id."""
    w = np.array([c.n_transitions for c in slots], dtype=np.float64)
    w /= w.sum()
    means = np.stack([c.state_mean for c in slots])
    mean = w @ means
    spread = means - mean
    cov = sum(wk * (c.state_cov + np.outer(d, d)) for wk, c, d in zip(w, slots, spread,
                                                                       strict=True))
    return replace(
        slots[0], state_mean=mean, state_cov=cov,
        time_lo=min(c.time_lo for c in slots), time_hi=max(c.time_hi for c in slots),
        time_lo_recorded=min(c.time_lo_recorded for c in slots),
        time_hi_recorded=max(c.time_hi_recorded for c in slots),
        fraction_lo=min(c.fraction_lo for c in slots),
        fraction_hi=max(c.fraction_hi for c in slots),
        n_transitions=sum(c.n_transitions for c in slots),
        n_demos=max(c.n_demos for c in slots))


def reassign_in_order(states: Sequence[TransitionState],
                      clusters: Sequence[TransitionCluster],
                      clock: DemoClock | None) -> None:
    """``segment``'s counterpart of :func:`ordered_slots`, once each of a new demo's
    ``states`` has joined its likeliest kept cluster (a region's slots tested as one,
    :func:`regions_as_one`): within each region (the kept slots of one time sub-cluster,
    ``TransitionCluster.region``), the demo's transitions that joined one of its
    slots take them by :func:`assign_ordered` in their time order, the slots' times being the
    centres of their fraction windows. ``clock``: the demo's fraction axis (``tsc.clock``);
    without it, or in a model without regions, nothing changes."""
    if clock is None:
        return
    for slots in regions(clusters).values():
        ids = {c.cluster_id for c in slots}
        mine = sorted((s for s in states if s.status == KEPT and s.cluster in ids),
                      key=lambda s: s.shifted_time)
        if not mine:
            continue
        centres = np.array([0.5 * (c.fraction_lo + c.fraction_hi) for c in slots])
        f = clock.fraction(np.array([s.shifted_time for s in mine]))
        for s, k in zip(mine, assign_ordered(f, centres), strict=True):
            s.cluster = slots[k].cluster_id
