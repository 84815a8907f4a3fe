"""Bootstrap intervals over demonstrations (tsc.intervals), checked against a direct
resampling loop over the metrics themselves."""

from __future__ import annotations

import numpy as np
import pytest

from tsc import intervals, metrics


def _demos(seed: int, n: int = 12):
    """Per demo: true boundaries and predictions (some near, some not), in seconds."""
    rng = np.random.default_rng(seed)
    true, pred = [], []
    for _ in range(n):
        t = np.sort(rng.uniform(0, 100, rng.integers(0, 8)))
        near = t[rng.random(t.size) < 0.7]
        near = near + rng.normal(0, 0.6, near.size)
        far = rng.uniform(0, 100, rng.integers(0, 4))
        true.append(t)
        pred.append(np.sort(np.concatenate([near, far])))
    return true, pred


def _draws(n: int, n_resamples: int, seed: int) -> np.ndarray:
    """The demos each resample draws (the same generator and call as the module)."""
    return np.random.default_rng(seed).integers(0, n, size=(n_resamples, n))


def _reference_interval(values: list[float], level: float = 0.95) -> tuple[float, float]:
    v = np.asarray([x for x in values if not np.isnan(x)])
    tail = 100 * (1 - level) / 2
    return tuple(float(x) for x in np.percentile(v, [tail, 100 - tail]))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_f1_interval_equals_boundary_scores_on_each_resample(seed):
    true, pred = _demos(seed)
    counts = metrics.boundary_matches(true, pred, 1.0)
    draws = _draws(len(true), 300, seed=7)
    ref = [metrics.boundary_scores([true[i] for i in d], [pred[i] for i in d], 1.0).f1
           for d in draws]
    got = intervals.f1_interval(counts, n_resamples=300, seed=7)
    assert got == pytest.approx(_reference_interval(ref), abs=1e-12)


def test_boundary_scores_are_the_sum_of_the_per_demo_counts():
    true, pred = _demos(5)
    counts = metrics.boundary_matches(true, pred, 1.0)
    assert counts.shape == (len(true), 3)
    assert counts[:, 1].tolist() == [t.size for t in true]
    assert counts[:, 2].tolist() == [p.size for p in pred]
    direct = [metrics.boundary_scores([t], [p], 1.0) for t, p in zip(true, pred, strict=True)]
    for row, prf, p in zip(counts, direct, pred, strict=True):
        if p.size:
            assert row[0] == round(prf.precision * p.size)
    whole = metrics.boundary_scores(true, pred, 1.0)
    m, nt, npred = counts.sum(axis=0)
    assert whole.precision == pytest.approx(m / npred)
    assert whole.recall == pytest.approx(m / nt)
    assert whole.f1 == pytest.approx(2 * whole.precision * whole.recall
                                     / (whole.precision + whole.recall))


def test_f1_from_counts_keeps_boundary_scores_edge_cases():
    # nothing predicted, nothing there, both empty
    assert metrics.boundary_scores([np.array([1.0])], [np.array([])], 1.0).f1 == 0.0
    assert metrics.boundary_scores([np.array([])], [np.array([1.0])], 1.0).f1 == 0.0
    assert metrics.boundary_scores([np.array([])], [np.array([])], 1.0).f1 == 1.0
    assert metrics.f1_from_counts(np.array([[0, 0, 0], [2, 4, 4]])).tolist() == [1.0, 0.5]


def test_mean_interval_leaves_undefined_demos_out_of_each_resample():
    rng = np.random.default_rng(3)
    v = rng.uniform(0, 1, 15)
    v[[2, 7, 11]] = np.nan
    draws = _draws(v.size, 400, seed=1)
    ref = [np.nanmean(v[d]) if (~np.isnan(v[d])).any() else np.nan for d in draws]
    assert intervals.mean_interval(v, n_resamples=400, seed=1) == pytest.approx(
        _reference_interval(ref), abs=1e-12)


def test_interval_holds_the_estimate_and_narrows_with_more_demos():
    true, pred = _demos(11, n=40)
    small = metrics.boundary_matches(true[:10], pred[:10], 1.0)
    large = metrics.boundary_matches(true, pred, 1.0)
    lo_s, hi_s = intervals.f1_interval(small)
    lo_l, hi_l = intervals.f1_interval(large)
    assert lo_l <= metrics.boundary_scores(true, pred, 1.0).f1 <= hi_l
    assert hi_l - lo_l < hi_s - lo_s


def test_identical_demos_give_no_spread_and_a_method_does_not_lead_itself():
    counts = np.tile([[3, 4, 5]], (9, 1))
    assert intervals.f1_interval(counts) == pytest.approx((6 / 9, 6 / 9))
    true, pred = _demos(4)
    c = metrics.boundary_matches(true, pred, 1.0)
    assert intervals.f1_difference_interval(c, c) == (0.0, 0.0)


def test_paired_difference_is_the_difference_on_the_same_draws():
    true, pred_a = _demos(8)
    _, pred_b = _demos(9)
    a = metrics.boundary_matches(true, pred_a, 1.0)
    b = metrics.boundary_matches(true, pred_b, 1.0)
    draws = _draws(len(true), 250, seed=2)
    ref = [metrics.f1_from_counts(a[d].sum(0)) - metrics.f1_from_counts(b[d].sum(0))
           for d in draws]
    assert intervals.f1_difference_interval(a, b, n_resamples=250, seed=2) == pytest.approx(
        _reference_interval(ref), abs=1e-12)


def test_the_same_seed_gives_the_same_interval():
    true, pred = _demos(6)
    c = metrics.boundary_matches(true, pred, 1.0)
    assert intervals.f1_interval(c, seed=3) == intervals.f1_interval(c, seed=3)


@pytest.mark.parametrize(("call", "message"), [
    (lambda: intervals.resampled_sums(np.zeros((0, 3))), "at least one demonstration"),
    (lambda: intervals.resampled_sums(np.zeros(3)), "got shape"),
    (lambda: intervals.resampled_sums(np.ones((2, 3)), n_resamples=0), "n_resamples"),
    (lambda: intervals.f1_interval(np.ones((2, 3)), level=1.0), "level must be in"),
    (lambda: intervals.f1_difference_interval(np.ones((2, 3)), np.ones((3, 3))),
     "differ in shape"),
    (lambda: metrics.boundary_matches([np.array([1.0])], [], 1.0), "1 demos but"),
    (lambda: metrics.boundary_matches([np.array([1.0])], [np.array([1.0])], -1.0),
     "tolerance must be >= 0"),
])
def test_bad_input_is_refused_with_the_reason(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_all_undefined_gives_no_interval():
    lo, hi = intervals.mean_interval(np.array([np.nan, np.nan]))
    assert np.isnan(lo) and np.isnan(hi)
