"""Baselines: the estimator's interface, and recovery of the 2-regime switch."""

from __future__ import annotations

import re

import numpy as np
import pytest

from tsc.baselines import GMMHMMSegmenter, GMMTimeSegmenter, KMeansSegmenter
from tsc.metrics import boundary_scores, segment_scores
from tsc.synthetic import switched_linear_system

ALL = (KMeansSegmenter, GMMTimeSegmenter, GMMHMMSegmenter)


@pytest.fixture(scope="module")
def low_noise():
    return switched_linear_system(8, noise=0.01, seed=3)


@pytest.mark.parametrize("cls", ALL)
def test_fitted_attributes_follow_the_estimator_interface(cls, low_noise) -> None:
    m = cls(n_segments=2, random_state=0).fit(low_noise.demos)
    assert len(m.labels_) == len(m.transitions_) == len(low_noise.demos)
    for x, lab, tr in zip(low_noise.demos, m.labels_, m.transitions_, strict=True):
        assert lab.shape == (x.shape[0],) and lab.dtype == np.int64
        assert set(np.unique(lab)) <= {0, 1}
        assert tr.dtype == np.int64 and np.all(np.diff(tr) > 0)
        # transitions_ are exactly the frames where the label changes (first row of the new
        # segment).
        np.testing.assert_array_equal(tr, np.flatnonzero(lab[1:] != lab[:-1]) + 1)
    assert m.n_segments_ == 2


@pytest.mark.parametrize("cls", (GMMTimeSegmenter, GMMHMMSegmenter))
def test_recovers_the_two_regime_switch_at_low_noise(cls, low_noise) -> None:
    m = cls(n_segments=2, random_state=0).fit(low_noise.demos)
    s = segment_scores(low_noise.labels, m.labels_)
    assert s.f1 > 0.85, s
    # One switch per demo, near the true one (demos are ~100 frames). It comes late: the
    # first frames of regime 1 leave the spiral's centre fast and still look like regime 0.
    assert all(len(t) == 1 for t in m.transitions_)
    err = np.array([p[0] - t[0] for p, t in zip(m.transitions_, low_noise.transitions,
                                                 strict=True)])
    assert np.median(np.abs(err)) <= 12 and np.abs(err).max() <= 25, err
    assert boundary_scores(low_noise.transitions, m.transitions_, tolerance=25).f1 == 1.0


def test_kmeans_separates_the_regimes_spatially(low_noise) -> None:
    m = KMeansSegmenter(n_segments=2, random_state=0).fit(low_noise.demos)
    s = segment_scores(low_noise.labels, m.labels_)
    assert s.f1 > 0.85, s
    # Without time or dynamics the split is purely spatial: the spiral's far start can land
    # in the other cluster, so K-Means may cut a demo more than once.
    assert all(len(t) >= 1 for t in m.transitions_)


@pytest.mark.parametrize("cls", ALL)
def test_one_segment_has_no_transitions(cls, low_noise) -> None:
    m = cls(n_segments=1, random_state=0).fit(low_noise.demos)
    assert all(t.size == 0 for t in m.transitions_)
    assert segment_scores(low_noise.labels, m.labels_).recall == 1.0


@pytest.mark.parametrize("cls", ALL)
def test_seeded_fits_are_reproducible(cls, low_noise) -> None:
    a = cls(n_segments=3, random_state=4).fit(low_noise.demos)
    b = cls(n_segments=3, random_state=4).fit(low_noise.demos)
    for la, lb in zip(a.labels_, b.labels_, strict=True):
        np.testing.assert_array_equal(la, lb)


def test_gmm_time_uses_times_when_given() -> None:
    # Two demos at different rates: with times, normalised time lines them up the same way.
    data = switched_linear_system(4, noise=0.01, seed=5)
    times = [np.arange(len(x)) * (0.01 if i % 2 else 0.033) for i, x in enumerate(data.demos)]
    m = GMMTimeSegmenter(2, random_state=0).fit(data.demos, times=times)
    assert segment_scores(data.labels, m.labels_).f1 > 0.9


@pytest.mark.parametrize("cls", ALL)
def test_bad_input_is_rejected_clearly(cls) -> None:
    good = [np.zeros((10, 2)), np.ones((10, 2))]
    with pytest.raises(ValueError, match="no demos"):
        cls().fit([])
    with pytest.raises(ValueError, match="wrap it in a list"):
        cls().fit(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="demo 1 has dimension 3, demo 0 has dimension 2"):
        cls().fit([np.zeros((10, 2)), np.zeros((10, 3))])
    bad = np.zeros((10, 2))
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="demo 0 contains NaN"):
        cls().fit([bad])
    with pytest.raises(ValueError, match="n_segments must be a positive int"):
        cls(n_segments=0).fit(good)
    with pytest.raises(ValueError, match="exceeds the 20 frames"):
        cls(n_segments=21).fit(good)
    with pytest.raises(ValueError, match="times has 1 arrays for 2 demos"):
        cls().fit(good, times=[np.arange(10)])


# --- the acceptance: TSC against the baselines on the paper's system ---------------


def _mean_f1(method, kw: dict, seeds: range) -> float:
    """Mean segment F1 of ``method(demos, seed) -> labels`` over seeded data sets."""
    scores = []
    for seed in seeds:
        data = switched_linear_system(seed=100 + seed, **kw)
        scores.append(segment_scores(data.labels, method(data.demos, seed)).f1)
    return float(np.mean(scores))


def _tsc(demos, seed):
    from tsc import TransitionStateClustering

    # The paper's settings: rho = 0.8, "delta = 0: merge all repeated transitions", which is
    # delta = inf under the estimator's d <= delta compaction rule.
    m = TransitionStateClustering(rho=0.8, delta=np.inf, random_state=seed).fit(demos)
    out = []
    for segs, x in zip(m.segments_, demos, strict=True):
        lab = np.empty(len(x), dtype=np.int64)
        for s in segs:  # label a segment by the transition cluster that starts it
            lab[s.start:s.end] = -1 if s.start_cluster is None else s.start_cluster
        out.append(lab)
    return out


def _base(cls, k):
    return lambda demos, seed: cls(n_segments=k, random_state=seed).fit(demos).labels_


@pytest.mark.slow
def test_tsc_matches_gmm_k2_and_beats_k3_at_moderate_noise() -> None:
    kw = {"n_demos": 10, "noise": 0.1}
    seeds = range(3)
    tsc = _mean_f1(_tsc, kw, seeds)
    gmm_t2 = _mean_f1(_base(GMMTimeSegmenter, 2), kw, seeds)
    k3 = {cls.__name__: _mean_f1(_base(cls, 3), kw, seeds) for cls in ALL}
    assert tsc >= gmm_t2 - 0.05, (tsc, gmm_t2)
    assert tsc > max(k3.values()), (tsc, k3)


@pytest.mark.slow
def test_tsc_is_best_under_spurious_regimes() -> None:
    # Without the regime merge (regime_merge_tol=None, the paper's algorithm) TSC's F1 here is
    # bimodal over seeds (~0.98 or ~0.89): the regime DP-GMM splits true regime 1 into
    # "moving" and "settling" halves present in every demo, which rho cannot prune. With the
    # merge (the default) seeds 0-9 give TSC 0.965 (min 0.891) against ~0.915 for the best
    # baselines. The mean over 8 seeds is asserted, as one seed may still keep the split.
    kw = {"n_demos": 10, "noise": 0.05, "spurious_rate": 0.6}
    seeds = range(8)
    tsc = _mean_f1(_tsc, kw, seeds)
    others = {f"{cls.__name__} k={k}": _mean_f1(_base(cls, k), kw, seeds)
              for cls in ALL for k in (2, 3)}
    assert tsc > max(others.values()), (tsc, others)


@pytest.mark.parametrize(
    ("demos", "times", "message"),
    [
        ([], None, "no demos: fit needs at least one (T, d) array"),
        (np.zeros((10, 2)), None, "got a single 2-D array: wrap it in a list"),
        ([np.zeros((10, 2)), np.zeros((10, 3))], None,
         "demo 1 has dimension 3, demo 0 has dimension 2"),
        ([np.full((10, 2), np.inf)], None, "demo 0 contains NaN or infinite values"),
        ([np.zeros((10, 2, 2))], None, "demo 0 must be a (T, d) array, got shape (10, 2, 2)"),
        ([np.zeros((10, 2))], [np.arange(9)],
         "times[0] must have shape (10,) like demo 0, got (9,)"),
        ([np.zeros((10, 2))], [np.arange(10)[::-1]], "times[0] is not non-decreasing"),
    ],
)
def test_baselines_and_tsc_reject_bad_demos_with_one_message(demos, times, message) -> None:
    """One check of the demos (tsc.demos): the same input, the same message, saying what is
    wrong (only the fewest frames differ: TSC needs window + 1)."""
    from tsc import TransitionStateClustering

    messages = set()
    for est in (*(cls() for cls in ALL), TransitionStateClustering()):
        with pytest.raises(ValueError, match=re.escape(message)) as err:
            est.fit(demos, times)
        messages.add(str(err.value))
    assert len(messages) == 1, messages
