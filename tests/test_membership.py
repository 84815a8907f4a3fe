"""Which kept cluster a new demonstration's transition joins (tsc.membership): the time is
compared on the fraction axis (tsc.clock), where operators of different speeds agree."""

from __future__ import annotations

import numpy as np
import pytest

from tsc import TransitionStateClustering
from tsc.clock import DemoClock, demo_clocks, fractions
from tsc.membership import join_clusters
from tsc.types import KEPT, PRUNED, TransitionCluster, TransitionState

D = 3


def _cluster(cid: int, seconds: tuple[float, float],
             fraction: tuple[float, float] | None) -> TransitionCluster:
    """Same state distribution for every cluster: only the time can tell them apart."""
    lo, hi = fraction if fraction is not None else (None, None)
    return TransitionCluster(cluster_id=cid, state_mean=np.zeros(D), state_cov=np.eye(D),
                             time_lo=seconds[0], time_hi=seconds[1], n_transitions=10,
                             n_demos=10, pruned=False, fraction_lo=lo, fraction_hi=hi)


def _state(t: float) -> TransitionState:
    return TransitionState(demo=0, frame=1, time=t, regime_from=0, regime_to=1, status=KEPT,
                           cluster=None, state=np.zeros(D))


def _join(states, clusters, span):
    clock = None if span is None else DemoClock(*span)
    join_clusters(states, np.zeros((3, D)), clusters, chi2_quantile=0.99, time_margin=0.5,
                  time_sd_factor=2.0, jitter=1, period=0.1, clock=clock)


# Fitted on 100 s procedures: a first visit at 20-30 s (fraction 0.2-0.3), a second at
# 60-70 s (0.6-0.7).
def _fitted() -> list[TransitionCluster]:
    return [_cluster(0, (20.0, 30.0), (0.2, 0.3)), _cluster(1, (60.0, 70.0), (0.6, 0.7))]


def test_a_slower_operator_joins_the_visit_at_the_same_place_in_the_task():
    # a procedure twice as slow (200 s): its second visit is at 130 s, its first at 50 s
    second, first = _state(130.0), _state(50.0)
    _join([second, first], _fitted(), span=(0.0, 200.0))
    assert (second.status, second.cluster) == (KEPT, 1)
    assert (first.status, first.cluster) == (KEPT, 0)


def test_on_seconds_the_same_transitions_would_miss_or_join_the_wrong_visit():
    # without the procedure's span (or with a model fitted before fraction windows) the
    # seconds decide: 130 s fits no visit, and 65 s (the first visit of a procedure 2.6x as
    # slow) takes the second visit's cluster
    late, early_slow = _state(130.0), _state(65.0)
    _join([late, early_slow], _fitted(), span=None)
    assert late.status == PRUNED
    assert early_slow.cluster == 1
    old = [_cluster(0, (20.0, 30.0), None), _cluster(1, (60.0, 70.0), None)]
    again = _state(65.0)
    _join([again], old, span=(0.0, 260.0))
    assert again.cluster == 1
    on_fraction = _state(65.0)
    _join([on_fraction], _fitted(), span=(0.0, 260.0))
    assert on_fraction.cluster == 0  # 65 / 260 = 0.25: the first visit


def test_a_time_outside_every_widened_fraction_window_is_pruned():
    s = _state(90.0)  # 0.45 of 200 s: between the visits, beyond both margins
    _join([s], _fitted(), span=(0.0, 200.0))
    assert s.status == PRUNED


def test_fitted_fraction_windows_are_mean_and_sds_of_the_members_fractions():
    rng = np.random.default_rng(0)
    demos, times = [], []
    for k in range(8):
        n = 300 + 40 * k  # operators of different speeds: 30 to 58 s at 10 Hz
        t = np.arange(n) / 10.0
        x = np.zeros((n, 2))
        for lo, hi in ((0.2, 0.4), (0.6, 0.8)):  # the same two moves, at the same fractions
            a, b = int(lo * n), int(hi * n)
            x[a:b, 0] = np.linspace(0.0, 1.0, b - a)
        x[:, 1] = np.sin(np.linspace(0, 3, n))
        demos.append(x + 0.01 * rng.normal(size=x.shape))
        times.append(t)
    m = TransitionStateClustering(random_state=0, rho=0.5).fit(demos, times)
    clocks = demo_clocks(m.transition_states_, times, [None] * len(times))
    live = [c for c in m.clusters_ if not c.pruned]
    assert live
    for c in live:
        members = [s for s in m.transition_states_
                   if s.status == KEPT and s.cluster == c.cluster_id]
        f = fractions(np.array([s.shifted_time for s in members]),
                      np.array([s.demo for s in members]), clocks)
        half = m.time_sd_factor * f.std()
        assert (c.fraction_lo, c.fraction_hi) == pytest.approx((f.mean() - half, f.mean() + half))
        assert 0.0 <= f.min() and f.max() <= 1.0
    # a training procedure is segmented as fit did, now through the fraction windows
    again = m.segment(demos[3], times=times[3])
    assert again.transitions.tolist() == m.transitions_[3].tolist()


def test_a_new_procedure_slow_in_its_first_phase_joins_by_its_aligned_time():
    # fitted visits at 0.2-0.3 and 0.6-0.7 of the reference; the new procedure spends its
    # first half on what took the reference a tenth (its warp, as DTW would find it), so its
    # visits come at 0.6 and 0.83 of its own duration
    grid = np.linspace(0.0, 1.0, 101)
    warp = np.interp(grid, [0.0, 0.5, 1.0], [0.0, 0.1, 1.0])
    aligned = DemoClock(0.0, 100.0, warp=warp)
    first, second = _state(60.0), _state(83.0)  # 0.28 and 0.69 of the reference
    join_clusters([first, second], np.zeros((3, D)), _fitted(), chi2_quantile=0.99,
                  time_margin=0.5, time_sd_factor=2.0, jitter=1, period=0.1, clock=aligned)
    assert (first.cluster, second.cluster) == (0, 1)
    # on the fraction of its duration the first visit takes the second's cluster and the
    # second fits no window
    again_first, again_second = _state(60.0), _state(83.0)
    _join([again_first, again_second], _fitted(), span=(0.0, 100.0))
    assert again_first.cluster == 1
    assert again_second.status == PRUNED
