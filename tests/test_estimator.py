"""TransitionStateClustering: every step of Algorithm 1, invariants, bad input."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from sklearn.base import clone

from tsc import (
    Segment,
    Segmentation,
    TransitionCluster,
    TransitionState,
    TransitionStateClustering,
)
from tsc.compaction import compact_loops
from tsc.regimes import (
    absorb_pruned,
    merge_same_dynamics,
    smooth_labels,
    stacked_window_vectors,
    window_vectors,
)

WAYPOINTS = np.array([[0.0, 0, 0], [4, 0, 0], [4, 4, 0], [0, 4, 2], [0, 0, 4]])


def reach(points: np.ndarray, lengths: list[int], rng: np.random.Generator, noise: float):
    """Straight constant-velocity moves through ``points``; returns x and the move starts."""
    segs, starts, t = [], [], 0
    for a, b, n in zip(points[:-1], points[1:], lengths, strict=True):
        s = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
        segs.append(a + s * (b - a))
        starts.append(t)
        t += n
    x = np.vstack(segs)
    return x + rng.normal(0.0, noise, x.shape), np.array(starts[1:])


def reach_demos(n_demos: int = 8, seed: int = 0, noise: float = 0.05):
    rng = np.random.default_rng(seed)
    demos, truth = [], []
    for _ in range(n_demos):
        lengths = [int(v) for v in rng.integers(25, 35, size=len(WAYPOINTS) - 1)]
        pts = WAYPOINTS + rng.normal(0, 0.1, WAYPOINTS.shape)
        x, tr = reach(pts, lengths, rng, noise)
        demos.append(x)
        truth.append(tr)
    return demos, truth


def near(found: np.ndarray, target: int, tol: int) -> bool:
    return bool(np.any(np.abs(np.asarray(found) - target) <= tol))


def check_invariants(m: TransitionStateClustering, demos: list[np.ndarray]) -> None:
    assert len(m.segments_) == len(demos) == len(m.transitions_)
    for i, (x, segs, tr) in enumerate(zip(demos, m.segments_, m.transitions_, strict=True)):
        assert segs[0].start == 0 and segs[-1].end == x.shape[0]
        for a, b in zip(segs[:-1], segs[1:], strict=False):
            assert a.end == b.start and a.end_cluster == b.start_cluster
        assert all(s.start < s.end for s in segs)
        assert segs[0].start_cluster is None and segs[-1].end_cluster is None
        np.testing.assert_array_equal(tr, [s.start for s in segs[1:]])
        kept = sorted(s.frame for s in m.transition_states_ if s.demo == i and s.status == "kept")
        assert tr.tolist() == kept
    live = {c.cluster_id for c in m.clusters_ if not c.pruned}
    for s in m.transition_states_:
        assert s.status in ("kept", "pruned", "compacted")
        if s.status == "kept":
            assert s.cluster in live
        else:
            assert s.cluster is None


# ------------------------------------------------------------------ step by step


def test_window_vectors_stack_newest_first() -> None:
    x = np.arange(10.0).reshape(5, 2)
    n1 = window_vectors(x, 1)
    np.testing.assert_array_equal(n1[0], [2, 3, 0, 1])  # [x(1); x(0)]
    assert n1.shape == (4, 4)
    n2 = window_vectors(x, 2)
    np.testing.assert_array_equal(n2[0], [4, 5, 2, 3, 0, 1])
    assert n2.shape == (3, 6)
    with pytest.raises(ValueError, match="shorter than window"):
        window_vectors(x[:2], 2)


def test_stacked_window_vectors_equal_the_stacked_per_demo_windows() -> None:
    rng = np.random.default_rng(0)
    xs = [rng.normal(size=(n, 3)) for n in (5, 9, 4)]
    for w in (1, 3):
        by_hand = [np.hstack([x[k : len(x) - w + k] for k in range(w, -1, -1)]) for x in xs]
        np.testing.assert_array_equal(stacked_window_vectors(xs, w), np.vstack(by_hand))
        np.testing.assert_array_equal(window_vectors(xs[1], w), by_hand[1])
    with pytest.raises(ValueError, match="4 frames is shorter than window"):
        stacked_window_vectors(xs, 4)


def test_smoothing_removes_blips_and_keeps_real_changes() -> None:
    assert smooth_labels(np.array([0, 0, 0, 1, 0, 0, 0]), 3).tolist() == [0] * 7
    # a chattering boundary moves to the first long run of the new regime
    lab = np.array([0, 0, 0, 0, 1, 0, 1, 1, 1, 1])
    assert smooth_labels(lab, 3).tolist() == [0] * 6 + [1] * 4
    assert smooth_labels(np.array([2, 0, 0, 0, 0]), 3).tolist() == [0] * 5
    assert smooth_labels(lab, 1).tolist() == lab.tolist()


def test_pruned_regimes_take_a_neighbouring_kept_label_or_minus_one_if_all_are_pruned() -> None:
    lab = np.array([5, 5, 0, 0, 3, 3, 1, 1, 3, 0])
    assert absorb_pruned(lab, np.array([3, 5])).tolist() == [0, 0, 0, 0, 0, 0, 1, 1, 1, 0]
    assert absorb_pruned(np.array([3, 3]), np.array([3])).tolist() == [-1, -1]


def test_compaction_merges_a_repeated_attempt_and_shifts_later_times() -> None:
    rng = np.random.default_rng(0)
    a = np.linspace(0, 1, 20)[:, None] * np.ones((1, 2))
    back = a[::-1]
    tail = 3.0 + np.linspace(0, 1, 15)[:, None] * np.ones((1, 2))
    # regimes: 0 (start) | 1 (move a) | 0 (back) | 1 (move a again) | 2
    x = np.vstack([np.zeros((10, 2)), a, back, a + 0.01, tail]) + rng.normal(0, 1e-3, (85, 2))
    frames = np.array([10, 30, 50, 70])
    pairs = [(0, 1), (1, 0), (0, 1), (1, 2)]
    tau = np.arange(85, dtype=float)
    res = compact_loops(x, frames, pairs, tau, delta=0.01)
    assert res.compacted.tolist() == [True, True, False, False]
    # frames from the kept repetition on are shifted back by the removed attempt (40 frames)
    assert res.shift[49] == 0 and res.shift[50] == 40 and res.shift[84] == 40
    assert compact_loops(x, frames, pairs, tau, delta=0.0).compacted.sum() == 0
    far = np.vstack([np.zeros((10, 2)), a, back, a + 5.0, tail])
    assert compact_loops(far, frames, pairs, tau, delta=0.01).compacted.sum() == 0
    assert compact_loops(far, frames, pairs, tau, delta=np.inf).compacted.tolist()[:2] == [
        True,
        True,
    ]


# ------------------------------------------------------------------ the estimator


def test_fit_finds_the_moves_and_fills_the_documented_attributes() -> None:
    demos, truth = reach_demos()
    m = TransitionStateClustering(random_state=0).fit(demos)
    assert m.n_regimes_ >= 4
    assert all(isinstance(s, TransitionState) for s in m.transition_states_)
    assert all(isinstance(c, TransitionCluster) for c in m.clusters_)
    assert all(isinstance(s, Segment) for segs in m.segments_ for s in segs)
    check_invariants(m, demos)
    # every true move boundary is found (within 5 frames: a GMM boundary between two
    # elongated moves is fuzzy at the corner) in every demo, and nothing else
    for tr, found in zip(truth, m.transitions_, strict=True):
        assert len(found) == len(tr)
        for t in tr:
            assert near(found, int(t), 5), (tr, found)
    for c in m.clusters_:
        assert c.state_mean.shape == (3,) and c.state_cov.shape == (3, 3)
        assert np.all(np.linalg.eigvalsh(c.state_cov) > 0)
        assert c.time_lo <= c.time_hi and 1 <= c.n_demos <= len(demos)
        assert c.n_transitions >= c.n_demos
    # clusters are numbered by time
    mids = [0.5 * (c.time_lo + c.time_hi) for c in m.clusters_]
    assert mids == sorted(mids)
    assert len(m.regime_labels_) == len(demos)
    assert all(r.shape == (x.shape[0],) for r, x in zip(m.regime_labels_, demos, strict=True))


@pytest.mark.parametrize("noise", [0.05, 0.1])
def test_two_regime_switched_linear_system_finds_the_single_true_switch(noise: float) -> None:
    from tsc.baselines import GMMTimeSegmenter
    from tsc.metrics import labels_from_boundaries, segment_scores
    from tsc.synthetic import switched_linear_system

    data = switched_linear_system(10, noise=noise, seed=0)
    m = TransitionStateClustering(delta=0.0, random_state=0).fit(data.demos)
    check_invariants(m, data.demos)
    switch_clusters = set()
    for tr, found, demo in zip(data.transitions, m.transitions_, range(10), strict=True):
        # the state-dependent switch, up to the offset of a Gaussian boundary (~10 % of a demo)
        hits = [f for f in found if abs(int(f) - int(tr[0])) <= 12]
        assert hits, (tr, found)
        # the switch and nothing else (at low noise thanks to the regime merge, see below)
        assert len(found) == 1, found
        st_ = [s for s in m.transition_states_ if s.demo == demo and s.frame == hits[0]]
        switch_clusters.add(st_[0].cluster)
    assert len(switch_clusters) == 1  # the true switch is one transition state cluster

    def f1(transitions: list[np.ndarray]) -> float:
        pred = [labels_from_boundaries(t, len(x)) for t, x in
                zip(transitions, data.demos, strict=True)]
        return segment_scores(data.labels, pred).f1

    gmm = GMMTimeSegmenter(n_segments=2, random_state=0).fit(data.demos)
    assert f1(m.transitions_) >= f1(gmm.transitions_) - 0.05


def _ar1_gaussian(gain: float, offset: float, noise_var: float, mean: float, var: float):
    """The Gaussian of n(t) = [x(t+1); x(t)] for x(t) ~ N(mean, var) and
    x(t+1) = gain x(t) + offset + N(0, noise_var): its conditional is that AR(1) dynamics."""
    mu = np.array([gain * mean + offset, mean])
    cov = np.array([[gain**2 * var + noise_var, gain * var], [gain * var, var]])
    return mu, cov


def test_merge_same_dynamics_joins_components_of_one_dynamics_only() -> None:
    rng = np.random.default_rng(0)
    # 0 and 1: one dynamics x(t+1) = 0.9 x(t) (moving far from, then settling near, the fixed
    # point 0), covered by two Gaussians; 2: another fixed point (x(t+1) = 0.9 x(t) + 0.3).
    comps = [_ar1_gaussian(0.9, 0.0, 1e-4, 1.0, 0.1), _ar1_gaussian(0.9, 0.0, 1e-4, 0.1, 0.01),
             _ar1_gaussian(0.9, 0.3, 1e-4, 2.0, 0.1)]
    means = np.array([c[0] for c in comps])
    covs = np.array([c[1] for c in comps])
    rows, labels = [], []
    for _ in range(5):  # each demo: 10 rows of component 0, then 1, then 2
        parts = [rng.multivariate_normal(mu, cov, 10) for mu, cov in comps]
        rows.append(np.vstack(parts))
        labels.append(np.repeat([0, 1, 2], 10))
    rep = merge_same_dynamics(rows, labels, means, covs, n_next=1, tol=0.5, context=6)
    assert rep == {0: 0, 1: 0, 2: 2}
    # a fixed point moved by 0.05 (12.5 nats per frame at this noise) is another regime
    comps[1] = _ar1_gaussian(0.9, 0.05, 1e-4, 0.1, 0.01)
    means[1], covs[1] = comps[1]
    rows = [np.vstack([rng.multivariate_normal(mu, cov, 10) for mu, cov in comps])
            for _ in range(5)]
    assert merge_same_dynamics(rows, labels, means, covs, 1, 0.5, 6) == {0: 0, 1: 1, 2: 2}
    with pytest.raises(ValueError, match="context must be >= 1"):
        merge_same_dynamics(rows, labels, means, covs, 1, 0.5, 0)


def test_regime_merge_removes_the_moving_settling_split_and_keeps_true_switches() -> None:
    from tsc.synthetic import switched_linear_system

    split_without_merge = 0
    for noise in (0.02, 0.05, 0.5):
        for seed in range(3):
            data = switched_linear_system(10, noise=noise, seed=seed)
            m = TransitionStateClustering(delta=0.0, random_state=0).fit(data.demos)
            paper = TransitionStateClustering(
                delta=0.0, random_state=0, regime_merge_tol=None
            ).fit(data.demos)
            split_without_merge += paper.n_regimes_ > 2
            assert m.n_regimes_ == 2, (noise, seed, m.n_regimes_)  # never merged to one
            assert all(len(t) == 1 for t in m.transitions_), (noise, seed)
            # segment() maps the components through the same merge
            for x, t in zip(data.demos, m.transitions_, strict=True):
                np.testing.assert_array_equal(m.segment(x).transitions, t)
    assert split_without_merge >= 3  # the DP-GMM does split a regime at low noise


def test_regime_merge_works_through_the_pca_of_n_t() -> None:
    from tsc.synthetic import switched_linear_system

    data = switched_linear_system(10, noise=0.02, seed=0)
    kw = {"delta": 0.0, "random_state": 0, "regime_pca_dims": 3}
    paper = TransitionStateClustering(regime_merge_tol=None, **kw).fit(data.demos)
    m = TransitionStateClustering(**kw).fit(data.demos)
    assert paper.n_regimes_ == 3 and m.n_regimes_ == 2
    assert all(len(t) == 1 for t in m.transitions_)


def test_regime_pruning_removes_a_spurious_regime_seen_in_one_demo() -> None:
    demos, truth = reach_demos(n_demos=10, seed=1)
    x = demos[3]
    # demo 3 makes an excursion to a far place in the middle of its second move
    mid = int(truth[3][0]) + 12
    x = np.vstack([x[:mid], x[mid] + np.linspace(0, 1, 15)[:, None] * [[0, 0, 12.0]],
                   x[mid:]])
    demos[3] = x
    m = TransitionStateClustering(rho=0.8, random_state=0).fit(demos)
    check_invariants(m, demos)
    assert m.pruned_regimes_.size >= 1
    assert np.all(m.regime_demo_fraction_[m.pruned_regimes_[m.pruned_regimes_ < m.n_regimes_]]
                  < 0.8)
    exc = [s for s in m.transition_states_ if s.demo == 3 and mid - 2 <= s.frame <= mid + 17]
    assert exc and all(s.status == "pruned" for s in exc)
    off = TransitionStateClustering(rho=0.8, prune_regimes=False, random_state=0).fit(demos)
    assert off.pruned_regimes_.size < m.pruned_regimes_.size or any(
        s.status != "pruned" for s in off.transition_states_ if s.demo == 3 and
        mid - 2 <= s.frame <= mid + 17
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_relabelled_pruning_describes_an_unusual_demo_by_the_shared_regimes(seed: int) -> None:
    # Demo 3's operator is shakier after the first move: its noisier moves are regimes of
    # their own, seen in 1 of 10 demos. Absorbed (the paper), they leave it no transition;
    # relabelled by the kept regimes, it gets the same moves as everyone else.
    demos, truth = reach_demos(n_demos=10, seed=seed)
    first = int(truth[3][0])
    shaky = demos[3].copy()
    shaky[first:] += np.random.default_rng(seed + 100).normal(0.0, 0.2, shaky[first:].shape)
    demos[3] = shaky
    absorbed = TransitionStateClustering(random_state=0).fit(demos)
    relabelled = TransitionStateClustering(regime_pruning="relabel", random_state=0).fit(demos)
    check_invariants(relabelled, demos)
    assert absorbed.transitions_[3].size == 0
    found = relabelled.transitions_[3]
    assert found.size >= 2 and all(near(truth[3], int(f), 10) for f in found)
    for i in range(len(demos)):  # the usual demos are segmented as before
        if i != 3:
            np.testing.assert_array_equal(relabelled.transitions_[i], absorbed.transitions_[i])
    pruned_first = np.isin(absorbed.regime_map_, absorbed.pruned_regimes_)
    np.testing.assert_array_equal(relabelled.regime_components_, ~pruned_first)
    seg = relabelled.segment(demos[3])
    assert seg.transitions.size >= 2 and all(near(truth[3], int(f), 10) for f in seg.transitions)


def test_a_model_fitted_before_relabelled_pruning_existed_still_segments() -> None:
    demos, _ = reach_demos(n_demos=8, seed=2)
    m = TransitionStateClustering(random_state=0).fit(demos)
    expected = m.segment(demos[1]).transitions
    del m.regime_components_  # as a model file written by the code before has it
    np.testing.assert_array_equal(m.segment(demos[1]).transitions, expected)


def test_loop_compaction_in_fit_with_time_shift() -> None:
    rng = np.random.default_rng(5)
    demos = []
    for i in range(8):
        pts = WAYPOINTS + rng.normal(0, 0.05, WAYPOINTS.shape)
        x, _ = reach(pts, [30, 30, 30, 30], rng, 0.03)
        if i == 0:
            # a failed attempt, as the paper's synthetic loops: two thirds of move 1 -> 2, then
            # the state returns to the start of move 0 -> 1 and both moves are done again
            first, _ = reach(np.vstack([pts[0], pts[1], pts[1] + (pts[2] - pts[1]) * 2 / 3]),
                             [30, 20], rng, 0.03)
            x = np.vstack([first, x])
        demos.append(x)
    m = TransitionStateClustering(delta=0.5, random_state=0).fit(demos)
    check_invariants(m, demos)
    comp = [s for s in m.transition_states_ if s.demo == 0 and s.status == "compacted"]
    assert comp, "the failed attempt must be compacted"
    assert all(s.frame < 55 for s in comp)
    # demo 0 now segments like the others, and its later transition times are shifted back
    # by the removed 50 frames, into the other demos' time intervals
    assert len(m.transitions_[0]) == len(m.transitions_[1]) == 3
    kept0 = [s for s in m.transition_states_ if s.demo == 0 and s.status == "kept"]
    for s, ref in zip(kept0, m.transitions_[1], strict=True):
        assert abs(s.frame - 50 - ref) <= 5 and abs(s.shifted_time - ref) <= 5
        assert s.time == s.frame  # recorded time: the frame index, unshifted
    none = TransitionStateClustering(delta=0.5, compact=False, random_state=0).fit(demos)
    assert not any(s.status == "compacted" for s in none.transition_states_)
    tight = TransitionStateClustering(delta=0.0, random_state=0).fit(demos)
    assert not any(s.status == "compacted" for s in tight.transition_states_)


def test_cluster_windows_on_the_recorded_and_the_shifted_clock() -> None:
    # Half the demos start with a failed attempt (50 frames) that compaction removes: their
    # later transitions are recorded 50 frames late but shifted back into line.
    rng = np.random.default_rng(5)
    demos = []
    for i in range(8):
        pts = WAYPOINTS + rng.normal(0, 0.05, WAYPOINTS.shape)
        x, _ = reach(pts, [30, 30, 30, 30], rng, 0.03)
        if i < 4:
            first, _ = reach(np.vstack([pts[0], pts[1], pts[1] + (pts[2] - pts[1]) * 2 / 3]),
                             [30, 20], rng, 0.03)
            x = np.vstack([first, x])
        demos.append(x)
    times = [np.arange(len(x)) / 10.0 for x in demos]
    m = TransitionStateClustering(delta=0.5, random_state=0).fit(demos, times=times)
    looped = {s.demo for s in m.transition_states_ if s.status == "compacted"}
    assert looped == {0, 1, 2, 3}
    live = [c for c in m.clusters_ if not c.pruned]
    assert len(live) >= 3
    late = 0
    for c in live:
        mem = [s for s in m.transition_states_ if s.cluster == c.cluster_id]
        recorded = np.array([s.time for s in mem])
        sh = np.array([s.shifted_time for s in mem])
        for s in mem:
            assert s.time == times[s.demo][s.frame]
        # the documented rule, on each clock
        # (the rule, with windows never starting before the demos' first time stamp, 0 s)
        assert c.time_lo == pytest.approx(max(sh.mean() - 2 * sh.std(), 0.0))
        assert c.time_hi == pytest.approx(sh.mean() + 2 * sh.std())
        assert c.time_lo_recorded == pytest.approx(max(recorded.mean() - 2 * recorded.std(), 0.0))
        assert c.time_hi_recorded == pytest.approx(recorded.mean() + 2 * recorded.std())
        # the recorded window holds the members' recorded times
        inside = (c.time_lo_recorded <= recorded) & (recorded <= c.time_hi_recorded)
        assert np.all(inside), (c, recorded)
        if np.any(recorded - sh > 4.0):  # a cluster after the loops: the clocks disagree
            late += 1
            assert not np.all((c.time_lo <= recorded) & (recorded <= c.time_hi))
    assert late >= 2
    # segment() still matches on the shifted clock: a looped demo segments like the others
    seg = m.segment(demos[0], times=times[0])
    assert len(seg.transitions) == len(m.transitions_[0])


def test_loop_with_a_rare_return_motion_is_pruned_then_compacted() -> None:
    # The paper's order (section 4.4): the return motion of a failed attempt is an outlier
    # regime, pruned first; the repeated transitions around it are then compacted.
    rng = np.random.default_rng(6)
    demos = []
    for i in range(8):
        pts = WAYPOINTS + rng.normal(0, 0.05, WAYPOINTS.shape)
        x, _ = reach(pts, [30, 30, 30, 30], rng, 0.03)
        if i == 0:
            part = pts[1] + (pts[2] - pts[1]) * 2 / 3
            first, _ = reach(np.vstack([pts[0], pts[1], part, pts[0] + [0, -3.0, 0]]),
                             [30, 20, 25], rng, 0.03)
            back, _ = reach(np.vstack([pts[0] + [0, -3.0, 0], pts[0]]), [10], rng, 0.03)
            x = np.vstack([first, back, x])
        demos.append(x)
    m = TransitionStateClustering(delta=0.5, random_state=0).fit(demos)
    check_invariants(m, demos)
    d0 = [s for s in m.transition_states_ if s.demo == 0]
    assert any(s.status == "pruned" for s in d0)  # into/out of the return motion
    assert any(s.status == "compacted" for s in d0)  # the failed attempt
    assert len(m.transitions_[0]) == len(m.transitions_[1])
    kept0 = [s for s in d0 if s.status == "kept"]
    for s, ref in zip(kept0, m.transitions_[1], strict=True):
        assert abs(s.shifted_time - ref) <= 6  # shifted back by the removed attempt


def test_cluster_pruning_with_rho() -> None:
    demos, _ = reach_demos(n_demos=10, seed=2)
    # only half the demos make the last move
    demos = [x if i % 2 else x[:-28] for i, x in enumerate(demos)]
    m = TransitionStateClustering(rho=0.8, random_state=0).fit(demos)
    check_invariants(m, demos)
    assert any(c.pruned for c in m.clusters_) or m.pruned_regimes_.size > 0
    for c in m.clusters_:
        assert c.pruned == (c.n_demos / 10 < 0.8)
    loose = TransitionStateClustering(rho=0.4, random_state=0).fit(demos)
    assert sum(map(len, loose.transitions_)) > sum(map(len, m.transitions_))


def test_given_times_transition_and_cluster_times_are_in_those_seconds() -> None:
    demos, _ = reach_demos(n_demos=6, seed=3)
    times = [np.arange(x.shape[0]) / 30.0 + 100.0 for x in demos]
    m = TransitionStateClustering(compact=False, random_state=0).fit(demos, times=times)
    for s in m.transition_states_:
        assert s.time == pytest.approx(times[s.demo][s.frame])
    for c in m.clusters_:
        assert 100.0 <= 0.5 * (c.time_lo + c.time_hi) <= 100.0 + 200 / 30


def test_segment_a_new_demo_without_refitting() -> None:
    demos, truth = reach_demos(n_demos=11, seed=4)
    m = TransitionStateClustering(random_state=0).fit(demos[:10])
    before = [c.state_mean.copy() for c in m.clusters_]
    seg = m.segment(demos[10])
    assert isinstance(seg, Segmentation)
    assert seg.segments[0].start == 0 and seg.segments[-1].end == demos[10].shape[0]
    for t in truth[10]:
        assert near(seg.transitions, int(t), 5)
    live = {c.cluster_id for c in m.clusters_ if not c.pruned}
    for s in seg.transition_states:
        assert s.demo == 0
        assert (s.cluster in live) if s.status == "kept" else s.cluster is None
    assert all(np.array_equal(a, c.state_mean) for a, c in zip(before, m.clusters_, strict=True))
    # a training demo is segmented like fit did
    again = m.segment(demos[0])
    assert again.transitions.tolist() == m.transitions_[0].tolist()
    with pytest.raises(ValueError, match="dimension 2"):
        m.segment(demos[0][:, :2])
    with pytest.raises(ValueError, match="not fitted"):
        TransitionStateClustering().segment(demos[0])


def test_segment_joins_the_most_likely_cluster_not_the_nearest_by_mahalanobis() -> None:
    demos, _ = reach_demos(n_demos=4, seed=1)
    m = TransitionStateClustering(random_state=0).fit(demos)
    d = demos[0].shape[1]
    tight = TransitionCluster(cluster_id=0, state_mean=np.zeros(d), state_cov=0.01 * np.eye(d),
                              time_lo=0.0, time_hi=100.0, n_transitions=9, n_demos=4,
                              pruned=False)
    broad = TransitionCluster(cluster_id=1, state_mean=np.full(d, 0.2),
                              state_cov=4.0 * np.eye(d), time_lo=0.0, time_hi=100.0,
                              n_transitions=9, n_demos=4, pruned=False)
    m.clusters_ = [tight, broad]
    # inside both ellipsoids (every frame the ellipsoid test looks at), nearer the broad
    # one's centre in Mahalanobis terms
    x = np.full((3, d), 0.1)
    d2 = [float((x[1] - c.state_mean) @ np.linalg.inv(c.state_cov) @ (x[1] - c.state_mean))
          for c in m.clusters_]
    assert d2[1] < d2[0]
    state = TransitionState(demo=0, frame=1, time=50.0, regime_from=0, regime_to=1,
                            status="kept", cluster=None, state=x[1])
    m._join_clusters([state], x, period=1.0)
    assert state.status == "kept" and state.cluster == 0
    # same shape and size: the time decides (each cluster's interval centre and width)
    early = TransitionCluster(cluster_id=2, state_mean=np.zeros(d), state_cov=0.01 * np.eye(d),
                              time_lo=40.0, time_hi=56.0, n_transitions=9, n_demos=4,
                              pruned=False)
    m.clusters_ = [tight, early]
    state = TransitionState(demo=0, frame=1, time=50.0, regime_from=0, regime_to=1,
                            status="kept", cluster=None, state=x[1])
    m._join_clusters([state], x, period=1.0)
    assert state.cluster == 2


def test_far_away_demo_gets_no_kept_transitions() -> None:
    demos, _ = reach_demos(n_demos=8, seed=6)
    m = TransitionStateClustering(random_state=0).fit(demos)
    seg = m.segment(demos[0] + 100.0)
    assert all(s.status != "kept" for s in seg.transition_states)
    assert len(seg.segments) == 1


# ------------------------------------------------------------------ conventions


def test_sklearn_conventions_and_pickle() -> None:
    m = TransitionStateClustering(rho=0.7, delta=2.0, random_state=3)
    p = m.get_params()
    assert p["rho"] == 0.7 and p["delta"] == 2.0 and p["random_state"] == 3
    assert clone(m).set_params(window=2).get_params()["window"] == 2
    assert not hasattr(m, "transitions_")
    demos, _ = reach_demos(n_demos=4)
    m.fit(demos)
    m2 = pickle.loads(pickle.dumps(m))
    assert [t.tolist() for t in m2.transitions_] == [t.tolist() for t in m.transitions_]
    assert m2.segment(demos[1]).transitions.tolist() == m.segment(demos[1]).transitions.tolist()


def test_a_window_of_three_frames_still_finds_every_true_transition_within_four_frames() -> None:
    demos, truth = reach_demos(n_demos=6, seed=8)
    m = TransitionStateClustering(window=3, random_state=0).fit(demos)
    check_invariants(m, demos)
    for tr, found in zip(truth, m.transitions_, strict=True):
        for t in tr:
            assert near(found, int(t), 4)


@pytest.mark.parametrize(
    ("demos", "kwargs", "match"),
    [
        ([], {}, "no demos"),
        ([np.zeros((1, 2))], {}, "demo 0 has 1 frames, shorter than window"),
        ([np.zeros((5, 2))], {"window": 5}, "shorter than window"),
        ([np.zeros((5, 2)), np.zeros((5, 3))], {}, "demo 1 has dimension 3, demo 0 has dim"),
        ([np.array([[0.0, np.nan], [1, 1], [2, 2]])], {}, "demo 0 contains NaN or infinite"),
        ([np.array([[0.0, np.inf], [1, 1], [2, 2]])], {}, "NaN or infinite"),
        ([np.zeros((5, 2))], {"rho": 0.0}, "rho must be in"),
        ([np.zeros((5, 2))], {"rho": 1.5}, "rho must be in"),
        ([np.zeros((5, 2))], {"delta": -1.0}, "delta must be >= 0"),
        ([np.zeros((5, 2))], {"window": 0}, "window must be"),
        ([np.zeros((5, 2))], {"regime_merge_tol": -1.0}, "regime_merge_tol must be >= 0"),
        ([np.zeros((5, 2))], {"regime_pruning": "drop"}, "regime_pruning must be 'absorb' or"),
        ([np.zeros((5, 2, 2))], {}, "must be a \\(T, d\\) array"),
    ],
)
def test_fit_refuses_bad_demos_and_parameters_naming_the_problem(
        demos: list, kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        TransitionStateClustering(**kwargs).fit(demos)


def test_fit_refuses_times_of_the_wrong_count_shape_or_order() -> None:
    demos = [np.random.default_rng(0).normal(size=(10, 2))]
    with pytest.raises(ValueError, match="times has 2 arrays for 1 demos"):
        TransitionStateClustering().fit(demos, times=[np.arange(10.0)] * 2)
    with pytest.raises(ValueError, match="must have shape"):
        TransitionStateClustering().fit(demos, times=[np.arange(9.0)])
    with pytest.raises(ValueError, match="non-decreasing"):
        TransitionStateClustering().fit(demos, times=[np.arange(10.0)[::-1]])


@pytest.mark.parametrize(
    "demos",
    [
        [np.ones((50, 3)) for _ in range(4)],  # constant signal
        [np.zeros((2, 1))],  # the shortest valid demo
        [np.outer(np.arange(60.0), [1.0, 0.5]) for _ in range(3)],  # one regime, identical
    ],
    ids=["constant", "shortest", "one-regime"],
)
def test_degenerate_input_gives_one_segment_per_demo(demos: list[np.ndarray]) -> None:
    m = TransitionStateClustering(random_state=0).fit(demos)
    check_invariants(m, demos)
    assert all(len(s) == 1 for s in m.segments_)
    assert m.n_regimes_ >= 1


def test_identical_demos_give_identical_segmentations() -> None:
    demos, _ = reach_demos(n_demos=1, seed=9)
    m = TransitionStateClustering(random_state=0).fit(demos * 5)
    check_invariants(m, demos * 5)
    assert all(t.tolist() == m.transitions_[0].tolist() for t in m.transitions_)


# ------------------------------------------------------------------ properties


@st.composite
def demo_sets(draw):  # noqa: ANN201
    n_demos = draw(st.integers(1, 4))
    d = draw(st.integers(1, 3))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n_demos):
        n_pts = draw(st.integers(1, 4))
        pts = rng.normal(0, 3, size=(n_pts + 1, d))
        lengths = [draw(st.integers(2, 25)) for _ in range(n_pts)]
        segs = [a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a)
                for a, b, n in zip(pts[:-1], pts[1:], lengths, strict=True)]
        noise = draw(st.sampled_from([0.0, 0.01, 0.3]))
        x = np.vstack(segs) + rng.normal(0, noise, (sum(lengths), d))
        demos.append(x)
    return demos


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    demos=demo_sets(),
    rho=st.sampled_from([0.3, 0.8, 1.0]),
    delta=st.sampled_from([0.0, 0.5, np.inf]),
    window=st.integers(1, 2),
)
def test_invariants_hold_for_any_input(demos, rho, delta, window) -> None:  # noqa: ANN001
    demos = [x for x in demos if x.shape[0] >= window + 1] or [np.zeros((window + 1, 1))]
    if len({x.shape[1] for x in demos}) > 1:
        demos = [x for x in demos if x.shape[1] == demos[0].shape[1]]
    m = TransitionStateClustering(rho=rho, delta=delta, window=window, random_state=1)
    m.fit(demos)
    check_invariants(m, demos)
    again = clone(m).fit(demos)
    assert [t.tolist() for t in again.transitions_] == [t.tolist() for t in m.transitions_]
    assert [s.status for s in again.transition_states_] == [
        s.status for s in m.transition_states_
    ]
    assert [c.n_transitions for c in again.clusters_] == [c.n_transitions for c in m.clusters_]
    seg = m.segment(demos[0])
    assert seg.segments[0].start == 0 and seg.segments[-1].end == demos[0].shape[0]


# ------------------------------------------------------------------ surgical scale


def suturing_features(n_demos: int, seed: int) -> tuple[list, list, list]:
    """Per arm: position, rotation angle from the start, jaw, grasp, penetration (14 dims)."""
    from scipy.spatial.transform import Rotation

    from tsc.synthetic import simulate_task

    xs, times, truth = [], [], []
    for d in simulate_task("suturing", n_demos, seed=seed):
        step = 6  # 100 Hz -> 16.7 Hz
        cols = []
        for arm in ("PSM1", "PSM2"):
            a = d.arms[arm]
            q = Rotation.from_quat(a["orientation"])
            angle = np.linalg.norm((q[0].inv() * q).as_rotvec(), axis=1)
            cols += [a["position"], angle[:, None], a["jaw"][:, None],
                     a["grasp"].astype(float)[:, None], a["penetration"][:, None]]
        xs.append(np.hstack(cols)[::step])
        times.append(d.t_s[::step])
        reg = np.asarray(d.regimes)[::step]
        truth.append(times[-1][np.flatnonzero(reg[1:] != reg[:-1]) + 1])
    allx = np.vstack(xs)
    mu, sd = allx.mean(axis=0), allx.std(axis=0)
    return [(x - mu) / np.where(sd > 0, sd, 1) for x in xs], times, truth


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_simulated_suturing_boundaries_reach_f1_0_55_with_at_least_four_live_clusters(
        seed: int) -> None:
    from tsc.metrics import boundary_scores

    xs, times, truth = suturing_features(10, seed)
    m = TransitionStateClustering(random_state=0).fit(xs, times=times)
    check_invariants(m, xs)
    pred = [times[i][t] for i, t in enumerate(m.transitions_)]
    score = boundary_scores(truth, pred, tolerance=1.0)
    assert score.f1 >= 0.55, score
    assert sum(not c.pruned for c in m.clusters_) >= 4


def test_cluster_windows_never_start_before_the_recording() -> None:
    # Two demos dwell 9 s before their first move, six only 0.4 s: the first cluster's
    # mean - 2 sd is below 0 s (-0.96 s here); its window starts at 0 s, the demos' first
    # time stamp, not at a negative time.
    rng = np.random.default_rng(11)
    demos, times = [], []
    for first in [4, 4, 4, 4, 4, 4, 90, 90]:
        pts = WAYPOINTS + rng.normal(0, 0.05, WAYPOINTS.shape)
        x, _ = reach(pts, [first, 30, 30, 30], rng, 0.03)
        demos.append(x)
        times.append(np.arange(len(x)) / 10.0)
    # Seconds-only time sub-clustering (the window rule is what is tested): with the
    # default time_jitter_fraction the region visited twice per demo here splits by visit.
    m = TransitionStateClustering(time_jitter_fraction=None, random_state=0).fit(
        demos, times=times
    )
    first_cluster = m.clusters_[0]
    recorded = np.array([s.time for s in m.transition_states_ if s.cluster == 0])
    assert recorded.mean() - 2 * recorded.std() < 0.0
    assert first_cluster.time_lo_recorded == 0.0 and first_cluster.time_lo == 0.0
    for c in m.clusters_:
        assert c.time_lo >= 0.0 and c.time_lo_recorded >= 0.0
        assert c.time_lo <= c.time_hi and c.time_lo_recorded <= c.time_hi_recorded


def _time_subclusters(
    times_per_demo: list[list[float]], durations: list[float], **params: object
) -> list[int]:
    """Sizes of the clusters ``_cluster_transitions`` makes of transitions at one state."""
    from tsc.clock import demo_clocks
    from tsc.types import KEPT as _KEPT
    from tsc.types import TransitionState

    states = [
        TransitionState(demo=i, frame=int(10 * t), time=t, regime_from=0, regime_to=1,
                        status=_KEPT, cluster=None, state=np.zeros(2), shifted_time=t)
        for i, ts in enumerate(times_per_demo) for t in ts
    ]
    model = TransitionStateClustering(random_state=0, **params)
    # each demo's clock runs from 0 to its duration (no compacted loop)
    taus = [np.array([0.0, d]) for d in durations]
    clocks = demo_clocks(states, taus, [None] * len(taus))
    clusters = model._cluster_transitions(states, list(range(len(states))), taus, clocks, 0, 1)
    return sorted(c.n_transitions for c in clusters)


def test_time_subclusters_split_repeated_visits_not_jitter() -> None:
    rng = np.random.default_rng(3)
    durations = rng.uniform(60.0, 130.0, size=10)  # demos of very different speed
    three = [[f * d + rng.normal(0, 0.02 * d) for f in (0.2, 0.5, 0.8)] for d in durations]
    assert _time_subclusters(three, list(durations)) == [10, 10, 10]
    once = [[0.5 * d + rng.normal(0, 0.03 * d)] for d in durations]
    assert _time_subclusters(once, list(durations)) == [10]
    # four throws as in the simulated suturing (merge moves had joined them in pairs)
    r4 = np.random.default_rng(0)
    four = [[f * d + r4.normal(0, 0.02 * d) for f in (0.17, 0.41, 0.66, 0.89)]
            for d in durations]
    assert _time_subclusters(four, list(durations)) == [10, 10, 10, 10]
    # the seconds-only rule (time_jitter_fraction=None) keeps the three visits together
    assert _time_subclusters(three, list(durations), time_jitter_fraction=None) == [30]


def test_order_slots_split_consecutive_visits_that_time_smears_together() -> None:
    # Knot tying's case: two motion changes 4 s apart in one state region, whose times vary
    # across operators by more than that gap; the time DP-GMM does not tell them apart.
    rng = np.random.default_rng(2)
    durations = rng.uniform(40.0, 80.0, size=12)
    shift = rng.uniform(-0.12, 0.12, size=12)
    two = [[(0.3 + s) * d, (0.3 + s) * d + 4.0] for s, d in zip(shift, durations, strict=True)]
    assert _time_subclusters(two, list(durations)) == [24]  # both changes of every one in one
    assert _time_subclusters(two, list(durations), repeat_split="order") == [12, 12]
    # a procedure with only the second change joins the second slot, not the first
    late = [*two, [0.3 * 60.0 + 4.0]]
    assert _time_subclusters(late, [*durations, 60.0], repeat_split="order") == [12, 13]
    # a region visited once per procedure is split by time either way
    once = [[0.5 * d + rng.normal(0, 0.03 * d)] for d in durations]
    assert _time_subclusters(once, list(durations), repeat_split="order") == [12]


def test_order_slots_cut_only_what_the_time_split_left_repeated() -> None:
    # visits the time DP-GMM already tells apart are left as it split them
    rng = np.random.default_rng(3)
    durations = rng.uniform(60.0, 130.0, size=10)
    three = [[f * d + rng.normal(0, 0.02 * d) for f in (0.2, 0.5, 0.8)] for d in durations]
    assert _time_subclusters(three, list(durations), repeat_split="order") == [10, 10, 10]
    # a time sub-cluster that still holds both changes of most procedures is cut in two; the
    # 4 transitions the time split set apart stay together
    r1 = np.random.default_rng(1)
    d12 = r1.uniform(40.0, 80.0, size=12)
    shift = r1.uniform(-0.12, 0.12, size=12)
    two = [[(0.3 + s) * d, (0.3 + s) * d + 4.0] for s, d in zip(shift, d12, strict=True)]
    assert _time_subclusters(two, list(d12)) == [4, 20]
    assert _time_subclusters(two, list(d12), repeat_split="order") == [4, 9, 11]


def test_repeat_split_accepts_only_its_two_rules() -> None:
    with pytest.raises(ValueError, match="repeat_split must be 'time' or 'order', got 'rank'"):
        TransitionStateClustering(repeat_split="rank").fit([np.zeros((20, 2))] * 3)


def _step_demos(n_step: int, n_flat: int, seed: int = 0) -> list[np.ndarray]:
    """``n_step`` demos that jump from one rest point to another half-way, ``n_flat`` that
    never leave the first."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_step + n_flat):
        x = rng.normal(0.0, 0.05, (200, 2))
        if i < n_step:
            x[100:] += 5.0
        out.append(x)
    return out


def test_a_model_that_keeps_nothing_says_why_and_which_rho_would_keep_something() -> None:
    demos = _step_demos(4, 1)
    kept = TransitionStateClustering(rho=0.8, random_state=0).fit(demos)
    assert kept.empty_reason_ is None and any(not c.pruned for c in kept.clusters_)
    empty = TransitionStateClustering(rho=1.0, random_state=0).fit(demos)
    assert all(c.pruned for c in empty.clusters_)
    assert all(t.size == 0 for t in empty.transitions_)
    assert empty.empty_reason_ is not None
    assert "80% of the 5 procedures" in empty.empty_reason_
    assert "rho <= 0.80" in empty.empty_reason_ and "rho = 1.00" in empty.empty_reason_


def test_a_model_of_procedures_without_any_transition_says_so() -> None:
    m = TransitionStateClustering(random_state=0).fit(_step_demos(0, 3))
    assert m.clusters_ == [] and "no transition" in m.empty_reason_


def test_parameters_are_keyword_only_and_an_unfitted_model_says_so_in_scikit_learns_terms():
    from sklearn.exceptions import NotFittedError

    from tsc.dpgmm import DPGMM

    with pytest.raises(TypeError):
        TransitionStateClustering(1, 0.8)  # type: ignore[misc]
    with pytest.raises(TypeError):
        DPGMM(20)  # type: ignore[misc]
    with pytest.raises(NotFittedError, match="not fitted yet: call fit first"):
        TransitionStateClustering().segment(np.zeros((10, 2)))
    with pytest.raises(NotFittedError, match="not fitted yet"):
        DPGMM().predict(np.zeros((3, 2)))
