"""One boundary for a transient: two kept transitions at the shortest segment apart."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from tsc import TransitionStateClustering
from tsc.clock import demo_clocks
from tsc.transients import merge_transients, thinned_clusters
from tsc.types import COMPACTED, KEPT, PRUNED, TransitionCluster, TransitionState

RATE_HZ = 10.0


def _demo(n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    tau = np.arange(n) / RATE_HZ
    x = np.stack([tau, np.sin(tau)], axis=1)
    return x, tau


def _state(x: np.ndarray, tau: np.ndarray, frame: int, cluster: int | None,
           status: str = KEPT, shift: float = 0.0) -> TransitionState:
    return TransitionState(demo=0, frame=frame, time=float(tau[frame]), regime_from=0,
                           regime_to=1, status=status, cluster=cluster,
                           state=x[frame].copy(), shifted_time=float(tau[frame] - shift))


def test_two_kept_transitions_at_the_shortest_segment_become_one_at_their_middle():
    x, tau = _demo()
    states = [_state(x, tau, 40, 3, shift=1.0), _state(x, tau, 55, 5, shift=1.0)]
    assert merge_transients(states, x, tau, max_frames=15) == 1
    first, second = states
    assert (first.status, first.cluster, first.frame) == (KEPT, 3, 47)
    assert first.time == tau[47] and first.shifted_time == pytest.approx(tau[47] - 1.0)
    np.testing.assert_array_equal(first.state, x[47])  # state is x(frame), as for any other
    assert (second.status, second.cluster, second.frame) == (PRUNED, None, 55)


def test_transitions_further_apart_than_the_limit_are_left_alone():
    x, tau = _demo()
    states = [_state(x, tau, 40, 3), _state(x, tau, 56, 5)]
    assert merge_transients(states, x, tau, max_frames=15) == 0
    assert [(s.status, s.cluster, s.frame) for s in states] == [(KEPT, 3, 40), (KEPT, 5, 56)]


def test_pairs_are_taken_from_the_earliest_and_a_merged_transition_is_not_merged_again():
    x, tau = _demo()
    # Given out of order: the merge follows the frames, not the list.
    states = [_state(x, tau, f, c) for f, c in ((70, 2), (40, 0), (55, 1), (85, 3))]
    assert merge_transients(states, x, tau, max_frames=15) == 2
    by_frame = {s.cluster if s.status == KEPT else ("pruned", s.frame): s.frame for s in states}
    # 40+55 -> 47 (cluster 0); 70+85 -> 77 (cluster 2): the merged 47 does not take 70.
    assert by_frame == {0: 47, ("pruned", 55): 55, 2: 77, ("pruned", 85): 85}


def test_pruned_transitions_are_ignored_and_a_compacted_loop_between_keeps_both():
    x, tau = _demo()
    pruned_between = [_state(x, tau, 40, 0), _state(x, tau, 45, None, PRUNED),
                      _state(x, tau, 52, 1)]
    assert merge_transients(pruned_between, x, tau, max_frames=15) == 1
    assert pruned_between[0].frame == 46 and pruned_between[2].status == PRUNED
    loop_between = [_state(x, tau, 40, 0), _state(x, tau, 45, None, COMPACTED),
                    _state(x, tau, 52, 1)]
    assert merge_transients(loop_between, x, tau, max_frames=15) == 0
    assert [s.status for s in loop_between] == [KEPT, COMPACTED, KEPT]


def _transient_demos(seed: int, long_demos: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Demos of three holds, each switch passing through a brief distinct state (1 s, the
    shortest segment of the fit below), which the change points cut at both ends; in the
    first ``long_demos`` of the six the transients last 2.5 s instead, longer than the
    merge's limit, so that only there both ends are kept."""
    rs = np.random.RandomState(seed)
    xs, ts = [], []
    for k in range(6):
        n = 25 if k < long_demos else 9
        plan = ((0.0, 0.0, 40), (0.5, 1.5, n), (1.0, -1.0, 40), (1.5, 2.5, n), (2.0, 0.0, 40))
        x = np.concatenate([np.tile([a, b], (m + (rs.randint(3) if m == 40 else 0), 1))
                            for a, b, m in plan])
        xs.append(x + 0.02 * rs.randn(*x.shape))
        ts.append(np.arange(len(x)) / RATE_HZ)
    return xs, ts


#: The pipeline's kind of fit, on the 10-frame transients of :func:`_transient_demos`.
PARAMS = dict(rho=0.5, min_segment_frames=10, regime_changepoint_penalty=1.0,
              regime_pruning="relabel", regime_merge_tol=None, random_state=0)


@pytest.mark.parametrize("seed", [0, 1])
def test_fit_and_segment_give_no_two_boundaries_within_the_limit_and_the_segments_follow(seed):
    xs, ts = _transient_demos(seed)
    plain = TransitionStateClustering(**PARAMS).fit(xs, ts)
    merged = TransitionStateClustering(**PARAMS, transient_frames=10).fit(xs, ts)
    # The plain fit cuts the ramps at both ends: pairs within the limit, which the merge joins.
    assert any(np.any(np.diff(f) <= 10) for f in plain.transitions_)
    for frames, segments in zip(merged.transitions_, merged.segments_, strict=True):
        assert np.all(np.diff(frames) > 10)
        assert [s.start for s in segments[1:]] == frames.tolist()
    new = merged.segment(xs[0], ts[0])
    assert np.all(np.diff(new.transitions) > 10)
    assert [s.start for s in new.segments[1:]] == new.transitions.tolist()
    kept = [s for s in merged.transition_states_ if s.status == KEPT]
    assert all(np.array_equal(s.state, xs[s.demo][s.frame]) for s in kept)
    # The clusters are those of the plain fit: the merge comes after them.
    assert [c.cluster_id for c in merged.clusters_] == [c.cluster_id for c in plain.clusters_]
    assert sum(len(f) for f in merged.transitions_) <= sum(len(f) for f in plain.transitions_)


def test_without_the_parameter_every_kept_transition_is_a_boundary_as_in_the_paper():
    assert TransitionStateClustering().transient_frames is None
    with pytest.raises(ValueError, match="transient_frames"):
        TransitionStateClustering(transient_frames=0).fit([np.zeros((20, 2))])


def test_a_model_file_from_before_the_parameter_segments_every_kept_transition():
    xs, ts = _transient_demos(0)
    plain = TransitionStateClustering(**PARAMS).fit(xs, ts)
    old = copy.deepcopy(plain)
    del old.transient_frames  # as unpickled from a file written before it existed
    np.testing.assert_array_equal(old.segment(xs[0], ts[0]).transitions,
                                  plain.segment(xs[0], ts[0]).transitions)
    merged = TransitionStateClustering(**PARAMS, transient_frames=10).fit(xs, ts)
    fewer = merged.segment(xs[0], ts[0]).transitions
    assert len(fewer) < len(old.segment(xs[0], ts[0]).transitions)


def _cluster(cid: int, pruned: bool = False) -> TransitionCluster:
    return TransitionCluster(cluster_id=cid, state_mean=np.zeros(2), state_cov=np.eye(2),
                             time_lo=0.0, time_hi=1.0, n_transitions=3, n_demos=3,
                             pruned=pruned)


def test_a_cluster_is_thinned_when_its_kept_transitions_come_from_fewer_than_rho_demos():
    x, tau = _demo()
    states = [_state(x, tau, 10, 0), _state(x, tau, 30, 1), _state(x, tau, 50, 2)]
    for demo, s in enumerate(states):
        s.demo = demo
    states += [replace(states[0], demo=1), replace(states[0], demo=2),
               replace(states[1], demo=1, status=PRUNED, cluster=None)]
    clusters = [_cluster(0), _cluster(1), _cluster(2, pruned=True), _cluster(3)]
    # kept support: cluster 0 in 3 of 3 demos, 1 in 1 (its demo-1 transition was merged
    # away), 3 in none; cluster 2 was pruned before
    assert thinned_clusters(states, clusters, 3, rho=0.5) == [1, 3]
    assert thinned_clusters(states, clusters, 3, rho=1 / 3) == [3]


@pytest.mark.parametrize("seed", [0, 1])
def test_clusters_the_merge_leaves_under_rho_are_pruned_and_their_transitions_rejoined(seed):
    xs, ts = _transient_demos(seed, long_demos=2)
    plain = TransitionStateClustering(**PARAMS).fit(xs, ts)
    merged = TransitionStateClustering(**PARAMS, transient_frames=10).fit(xs, ts)
    assert plain.thinned_clusters_ == []
    # The clusters of the transients' second ends keep transitions only in the two demos
    # whose transients were too long to merge: under rho, so pruned.
    assert merged.thinned_clusters_
    live = {c.cluster_id for c in merged.clusters_ if not c.pruned}
    assert live == {c.cluster_id for c in plain.clusters_ if not c.pruned} - set(
        merged.thinned_clusters_)
    support: dict[int, set[int]] = {}
    for s in merged.transition_states_:
        assert (s.cluster in live) if s.status == KEPT else s.cluster is None
        if s.status == KEPT:
            support.setdefault(s.cluster, set()).add(s.demo)
    assert all(len(support.get(c, ())) >= 0.5 * len(xs) for c in live)
    # A thinned cluster's transitions are treated as segment() treats a new demo's.
    orphans = [s for s in plain.transition_states_
               if s.status == KEPT and s.cluster in merged.thinned_clusters_ and s.demo < 2]
    assert orphans
    fitted = {(s.demo, s.frame): (s.status, s.cluster) for s in merged.transition_states_}
    for s in orphans:
        new = {t.frame: (t.status, t.cluster)
               for t in merged.segment(xs[s.demo], ts[s.demo]).transition_states}
        assert fitted[(s.demo, s.frame)] == new[s.frame]


def test_a_thinned_clusters_transition_joins_the_kept_cluster_that_contains_it():
    xs, ts = _transient_demos(0, long_demos=2)
    m = TransitionStateClustering(**PARAMS, transient_frames=10).fit(xs, ts)
    # One kept transition (of a long transient: not merged, still at its regime change) moved
    # into a cluster of its own, as if the merge had taken the cluster's other members: that
    # cluster is thinned, and the transition goes back to the kept cluster whose ellipsoid
    # and time window it was fitted in.
    s = next(t for t in m.transition_states_ if t.status == KEPT and t.demo == 0)
    home = s.cluster
    m.clusters_.append(replace(next(c for c in m.clusters_ if c.cluster_id == home),
                               cluster_id=99, n_demos=1))
    s.cluster = 99
    first = np.searchsorted([t.demo for t in m.transition_states_], np.arange(len(xs) + 1))
    m._prune_thinned(m.transition_states_, xs, ts, first.tolist(),
                     demo_clocks(m.transition_states_, ts, [None] * len(ts)))
    assert m.thinned_clusters_ == [99]
    assert next(c for c in m.clusters_ if c.cluster_id == 99).pruned
    assert (s.status, s.cluster) == (KEPT, home)


def test_a_model_the_merge_thins_to_nothing_says_so():
    x, tau = _demo()
    # Each cluster holds the first end of one demo's transient and the second end of the
    # other's: after the merge each keeps one demo of two, under rho = 1.
    states = [_state(x, tau, 40, 0), _state(x, tau, 55, None, PRUNED),
              _state(x, tau, 40, 1), _state(x, tau, 55, None, PRUNED)]
    states[2].demo = states[3].demo = 1
    m = TransitionStateClustering(rho=1.0, transient_frames=15)
    m.clusters_ = [_cluster(0), _cluster(1)]
    m.transition_states_ = states
    m._prune_thinned(states, [x, x], [tau, tau], [0, 2, 4],
                     demo_clocks(states, [tau, tau], [None, None]))
    assert m.thinned_clusters_ == [0, 1] and all(c.pruned for c in m.clusters_)
    assert all(s.status == PRUNED and s.cluster is None for s in states)
    assert "after one boundary per transient (transient_frames = 15)" in m._empty_reason(2)
