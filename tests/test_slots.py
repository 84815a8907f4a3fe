"""tsc.slots: repeated visits of one state region told apart by their order in each demo."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from tsc.clock import DemoClock
from tsc.clustering import _robust_cov
from tsc.slots import (
    assign_ordered,
    ordered_slots,
    reassign_in_order,
    regions_as_one,
    slot_times,
)
from tsc.types import KEPT, TransitionCluster, TransitionState


def _best_by_enumeration(times: np.ndarray, slots: np.ndarray) -> float:
    """Reference: the least summed distance over every order-preserving assignment (distinct
    slots while there are no more visits than slots, else non-decreasing)."""
    n, m = len(times), len(slots)
    if n <= m:
        candidates = itertools.combinations(range(m), n)
    else:
        candidates = itertools.combinations_with_replacement(range(m), n)
    return min(float(np.abs(times - slots[list(c)]).sum()) for c in candidates)


@pytest.mark.parametrize("seed", range(40))
def test_assignment_is_the_cheapest_order_preserving_one(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 6)), int(rng.integers(1, 5))
    times = np.sort(rng.uniform(0, 1, n))
    slots = np.sort(rng.uniform(0, 1, m))
    got = assign_ordered(times, slots)
    assert np.all(np.diff(got) > 0) if n <= m else np.all(np.diff(got) >= 0)
    assert got.min() >= 0 and got.max() < m
    assert np.abs(times - slots[got]).sum() == pytest.approx(_best_by_enumeration(times, slots))


def test_a_demo_with_a_visit_missing_skips_the_slot_it_lacks() -> None:
    slots = np.array([0.2, 0.5, 0.8])
    assert assign_ordered(np.array([0.22, 0.79]), slots).tolist() == [0, 2]
    assert assign_ordered(np.array([0.45, 0.85]), slots).tolist() == [1, 2]
    # more visits than slots: neighbours share, the order is kept
    assert assign_ordered(np.array([0.1, 0.25, 0.5, 0.8]), slots).tolist() == [0, 0, 1, 2]
    assert assign_ordered(np.array([]), slots).tolist() == []


def test_slot_times_are_the_median_visits_of_the_demos_with_the_typical_count() -> None:
    times = np.array([0.1, 0.4, 0.3, 0.6, 0.9, 0.2, 0.5])
    demo = np.array([0, 0, 1, 1, 1, 2, 2])
    # demos 0 and 2 have two visits (the median count); demo 1's three do not count
    assert slot_times(times, demo, 2).tolist() == pytest.approx([0.15, 0.45])
    # no demo with exactly m visits: the quantiles of all the times
    assert slot_times(times, demo, 4) == pytest.approx(
        np.quantile(times, [0.125, 0.375, 0.625, 0.875]))


def test_visits_smeared_across_demos_keep_their_order() -> None:
    rng = np.random.default_rng(0)
    # two visits 0.08 apart, each demo shifted by up to 0.2: the times overlap across demos
    shift = rng.uniform(-0.2, 0.2, 12)
    times = np.concatenate([[0.4 + s, 0.48 + s] for s in shift])
    demo = np.repeat(np.arange(12), 2)
    slot = ordered_slots(times, demo, 2)
    assert slot.tolist() == [0, 1] * 12


def _cluster(cid: int, lo: float, hi: float, region: int | None) -> TransitionCluster:
    return TransitionCluster(cluster_id=cid, state_mean=np.zeros(2), state_cov=np.eye(2),
                             time_lo=lo * 100, time_hi=hi * 100, n_transitions=10, n_demos=10,
                             pruned=False, fraction_lo=lo, fraction_hi=hi, region=region)


def _state(time: float, cluster: int) -> TransitionState:
    return TransitionState(demo=0, frame=int(time), time=time, regime_from=0, regime_to=1,
                           status=KEPT, cluster=cluster, state=np.zeros(2))


def test_segment_gives_a_regions_slots_to_a_new_demos_transitions_in_their_order() -> None:
    # slots 1 and 2 of region 7 (times 0.3 and 0.6 of the duration); cluster 5 is no slot
    clusters = [_cluster(1, 0.2, 0.4, 7), _cluster(2, 0.5, 0.7, 7), _cluster(5, 0.0, 1.0, None)]
    # both of the demo's changes in region 7 joined slot 2 as the likeliest, on a slow clock
    states = [_state(40.0, 2), _state(55.0, 2), _state(50.0, 5)]
    reassign_in_order(states, clusters, clock=DemoClock(0.0, 100.0))
    assert [s.cluster for s in states] == [1, 2, 5]
    # one change only: the slot closest to its time, whatever it joined
    lone = [_state(33.0, 2)]
    reassign_in_order(lone, clusters, clock=DemoClock(0.0, 100.0))
    assert lone[0].cluster == 1


def test_a_model_without_regions_is_segmented_as_before() -> None:
    old = _cluster(1, 0.2, 0.4, None)
    del old.__dict__["region"]  # a model file written before regions existed
    states = [_state(60.0, 1)]
    reassign_in_order(states, [old, _cluster(2, 0.5, 0.7, None)], clock=DemoClock(0.0, 100.0))
    assert states[0].cluster == 1
    reassign_in_order(states, [_cluster(3, 0.5, 0.7, 4)], clock=None)
    assert states[0].cluster == 1


def _slot_of(cid: int, points: np.ndarray, fractions: tuple[float, float],
             region: int | None) -> TransitionCluster:
    return TransitionCluster(
        cluster_id=cid, state_mean=points.mean(axis=0), state_cov=np.cov(points.T, bias=True),
        time_lo=100 * fractions[0], time_hi=100 * fractions[1], n_transitions=len(points),
        n_demos=len(points), pruned=False, fraction_lo=fractions[0], fraction_hi=fractions[1],
        region=region)


def test_a_new_transition_is_tested_against_the_region_its_slots_were_cut_from() -> None:
    rng = np.random.default_rng(4)
    early, late = rng.normal(0, 1, (6, 3)), rng.normal(3, 2, (10, 3))
    other = _slot_of(9, rng.normal(-5, 1, (5, 3)), (0.0, 1.0), None)
    slots = [_slot_of(4, late, (0.5, 0.7), 2), _slot_of(3, early, (0.25, 0.45), 2), other]
    joined = regions_as_one(slots)
    assert [c.cluster_id for c in joined] == [3, 9]  # the region under its earliest slot's id
    region, union = joined[0], np.vstack([early, late])
    np.testing.assert_allclose(region.state_mean, union.mean(axis=0))
    np.testing.assert_allclose(region.state_cov, np.cov(union.T, bias=True))
    assert (region.fraction_lo, region.fraction_hi) == (0.25, 0.7)
    assert (region.time_lo, region.time_hi) == (25.0, 70.0)
    assert region.n_transitions == 16
    assert joined[1] is other
    assert slots[1].state_cov.shape == (3, 3) and slots[1].fraction_hi == 0.45  # untouched


def test_an_ellipsoid_fitted_on_two_transitions_is_the_fallback_not_a_line() -> None:
    # Ledoit-Wolf's shrinkage is 0 for two points: its estimate has rank 1
    rng = np.random.default_rng(0)
    fallback = np.diag(rng.uniform(1, 2, 5))
    np.testing.assert_array_equal(_robust_cov(rng.normal(size=(2, 5)), fallback), fallback)
    three = _robust_cov(rng.normal(size=(3, 5)), fallback)
    assert np.linalg.matrix_rank(three) == 5 and not np.allclose(three, fallback)
