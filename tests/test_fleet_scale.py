"""What makes a fit's cost linear and its memory bounded in the number of procedures (issue
12) gives the results of the whole-array computation it replaces."""

from __future__ import annotations

import numpy as np
import pytest

import tsc.estimator as est
from tsc import TransitionStateClustering
from tsc.dpgmm import DPGMM
from tsc.regimes import (
    DynamicsMerge,
    demo_chunks,
    gather_window_rows,
    label_dtype,
    merge_same_dynamics,
    stacked_window_vectors,
    window_moments,
)


def _demos(n: int = 6, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = int(rng.integers(40, 90))
        levels = np.repeat(rng.normal(0, 3, (4, 3)), -(-t // 4), axis=0)[:t]
        out.append(levels + rng.normal(0, 0.3, (t, 3)))
    return out


@pytest.mark.parametrize("window", [1, 2])
def test_window_statistics_and_gathered_rows_equal_those_of_the_stacked_n_t(window):
    xs = _demos()
    z = stacked_window_vectors(xs, window)
    mean, sd, magnitude = window_moments(xs, window)
    np.testing.assert_allclose(mean, z.mean(axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sd, z.std(axis=0), rtol=1e-12)
    assert magnitude == pytest.approx(np.abs(z).max())
    idx = np.sort(np.random.default_rng(1).choice(z.shape[0], 40, replace=False))
    np.testing.assert_array_equal(gather_window_rows(xs, idx, window), z[idx])


def test_demo_chunks_cover_every_demo_once_within_the_row_budget():
    lengths = [5, 5, 5, 20, 1, 1, 9]
    chunks = demo_chunks(lengths, 10)
    assert [i for a, b in chunks for i in range(a, b)] == list(range(len(lengths)))
    assert all(sum(lengths[a:b]) <= 10 or b - a == 1 for a, b in chunks)
    assert label_dtype(20) is np.int8 and label_dtype(1000) is np.int16


def test_a_dp_gmm_fitted_on_gathered_subsample_rows_is_the_dp_gmm_fitted_on_all_rows():
    x = np.random.default_rng(2).normal(size=(3000, 4)) + np.repeat(np.eye(4) * 5, 750, axis=0)
    full = DPGMM(n_components=6, max_fit_samples=500, random_state=3).fit(x)
    seen: list[int] = []

    def take(idx):
        seen.append(len(idx))
        return x[idx]

    sampled = DPGMM(n_components=6, max_fit_samples=500, random_state=3).fit_sampled(3000, take)
    assert seen == [500]
    np.testing.assert_array_equal(sampled.means_, full.means_)
    np.testing.assert_array_equal(sampled.predict(x), full.predict(x))


def _merge_inputs(seed: int, n_demos: int) -> tuple:
    """Three Gaussians over 4-d n(t) and n_demos demos of 60 rows labelled by them."""
    rng = np.random.default_rng(seed)
    means = rng.normal(size=(3, 4))
    covs = np.stack([np.cov(rng.normal(size=(50, 4)), rowvar=False) + np.eye(4)
                     for _ in range(3)])
    rows = [rng.normal(size=(60, 4)) for _ in range(n_demos)]
    labels = [np.repeat(rng.permutation(3), 20) for _ in range(n_demos)]
    return means, covs, rows, labels


def test_the_dynamics_merge_fed_in_chunks_decides_as_when_fed_every_demo_at_once():
    means, covs, rows, labels = _merge_inputs(4, 8)
    whole = merge_same_dynamics(rows, labels, means, covs, 2, 1.0, 6)
    merge = DynamicsMerge(means, covs, 2, 6)
    for a, b in demo_chunks([len(r) for r in rows], 130):
        merge.add(rows[a:b], labels[a:b])
    assert merge.result(1.0) == whole
    for tol in (0.0, 10.0, 1e9):  # none, some and all pairs merged
        merge_all = DynamicsMerge(means, covs, 2, 6)
        merge_all.add(rows, labels)
        assert merge_all.result(tol) == merge_same_dynamics(rows, labels, means, covs, 2, tol, 6)


def test_a_fit_labelled_in_many_chunks_keeps_the_per_frame_labels_compact(monkeypatch):
    demos = _demos(12, seed=5)
    one = TransitionStateClustering(random_state=0, rho=0.5).fit(demos)
    # Beyond one chunk the scaler comes from column sums (rounding may differ), the labels
    # from chunks of two or three procedures.
    monkeypatch.setattr(est, "_CHUNK_ROWS", 150)
    many = TransitionStateClustering(random_state=0, rho=0.5).fit(demos)
    assert all(lab.dtype == np.int8 for lab in many.regime_labels_)
    assert [r.shape for r in many.regime_labels_] == [(x.shape[0],) for x in demos]
    np.testing.assert_allclose(many.scaler_mean_, one.scaler_mean_, atol=1e-12)
    np.testing.assert_allclose(many.scaler_scale_, one.scaler_scale_, rtol=1e-12)
    assert many.n_regimes_ == one.n_regimes_
    assert [t.tolist() for t in many.transitions_] == [t.tolist() for t in one.transitions_]


def test_the_dynamics_merge_scored_in_any_order_and_recorded_in_order_decides_as_added():
    means, covs, rows, labels = _merge_inputs(5, 9)
    added = DynamicsMerge(means, covs, 2, 6)
    for a, b in demo_chunks([len(r) for r in rows], 130):
        added.add(rows[a:b], labels[a:b])
    scored = DynamicsMerge(means, covs, 2, 6)
    chunks = demo_chunks([len(r) for r in rows], 130)
    results = {ab: scored.score(rows[ab[0]:ab[1]], labels[ab[0]:ab[1]]) for ab in chunks[::-1]}
    assert scored.result(1.0) == {}  # scoring records nothing
    for ab in chunks:
        scored.record(results[ab])
    for tol in (0.0, 1.0, 10.0, 1e9):
        assert scored.result(tol) == added.result(tol)


def test_relabelled_pruning_labelled_in_many_chunks_reuses_each_demos_change_points(monkeypatch):
    demos = _demos(12, seed=5)
    x = demos[3].copy()
    x[x.shape[0] // 2 :, 0] += 5.0  # half of one procedure somewhere nobody else goes
    demos[3] = x
    params = dict(random_state=0, rho=0.5, regime_changepoint_penalty=1.0,
                  regime_pruning="relabel")
    one = TransitionStateClustering(**params).fit(demos)
    assert one.regime_components_ is not None  # something was pruned, so relabelled
    monkeypatch.setattr(est, "_CHUNK_ROWS", 150)  # chunks of two or three procedures
    many = TransitionStateClustering(**params).fit(demos)
    np.testing.assert_array_equal(many.regime_components_, one.regime_components_)
    assert [t.tolist() for t in many.transitions_] == [t.tolist() for t in one.transitions_]
