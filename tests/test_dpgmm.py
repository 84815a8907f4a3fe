"""The fast variational DP-GMM."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.base import clone
from sklearn.metrics import adjusted_rand_score
from sklearn.mixture import BayesianGaussianMixture

from tsc.dpgmm import DPGMM


def blobs(n: int = 3000, k: int = 5, d: int = 4, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    centers = rng.normal(size=(k, d)) * 6
    y = rng.integers(0, k, size=n)
    return centers[y] + rng.normal(size=(n, d)), y


def test_recovers_the_number_of_clusters_and_the_labels() -> None:
    x, y = blobs()
    m = DPGMM(n_components=20, random_state=0).fit(x)
    assert m.n_active_ == 5
    assert adjusted_rand_score(y, m.predict(x)) > 0.98
    assert m.means_.shape == (m.weights_.size, 4)
    assert m.covariances_.shape == (m.weights_.size, 4, 4)
    assert m.weights_.sum() == pytest.approx(1.0)
    # the five used components carry nearly all the weight
    assert np.sort(m.weights_)[-5:].sum() > 0.97


def test_merge_moves_are_what_empties_redundant_components() -> None:
    x, _ = blobs()
    plain = DPGMM(n_components=20, merge=False, random_state=0).fit(x)
    merged = DPGMM(n_components=20, random_state=0).fit(x)
    assert merged.n_active_ < plain.n_active_
    assert merged.n_merges_ > 0


def test_e_step_matches_scikit_learn_given_the_same_posterior() -> None:
    # Load our fitted variational posterior into scikit-learn's model: the responsibilities
    # of the two implementations must agree (same model, same update equations).
    x, _ = blobs(n=1500, k=3, d=3, seed=3)
    m = DPGMM(n_components=6, merge=False, dtype="float64", random_state=0).fit(x)
    k = m.weights_.size
    sk = BayesianGaussianMixture(
        n_components=k, weight_concentration_prior_type="dirichlet_process"
    )
    sk.weight_concentration_ = m.weight_concentration_
    sk.mean_precision_ = m.mean_precision_
    sk.means_ = m.means_
    sk.precisions_cholesky_ = m.precisions_cholesky_
    sk.degrees_of_freedom_ = m.degrees_of_freedom_
    sk.covariances_ = m.covariances_
    sk.weights_ = m.weights_
    sk.n_features_in_ = 3
    sk.converged_ = True
    np.testing.assert_allclose(m.predict_proba(x), sk.predict_proba(x), atol=1e-6)


def test_deterministic_given_random_state_and_subsample_labels_every_row() -> None:
    x, y = blobs(n=6000)
    a = DPGMM(n_components=10, max_fit_samples=1000, random_state=7).fit(x)
    b = clone(a).fit(x)
    np.testing.assert_array_equal(a.predict(x), b.predict(x))
    np.testing.assert_allclose(a.means_, b.means_)
    lab = a.predict(x)
    assert lab.shape == (6000,)
    assert adjusted_rand_score(y, lab) > 0.95
    p = a.predict_proba(x[:50])
    np.testing.assert_allclose(p.sum(axis=1), 1.0)


def smooth_lagged(seed: int, n: int = 8000, d: int = 14, k: int = 30) -> np.ndarray:
    """n(t)-like rows: [x(t+1); x(t)] of a smoothed path through k centres, so the two
    halves are nearly collinear (the case where float32 rounding moved the EM)."""
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(k, d))
    visit = np.repeat(rng.integers(k, size=n // 40 + 1), 40)[: n + 1]
    x = centres[visit] + rng.normal(scale=0.5, size=(n + 1, d))
    kernel = np.ones(10) / 10
    x = np.column_stack([np.convolve(x[:, j], kernel, mode="same") for j in range(d)])
    return np.hstack([x[1:], x[:-1]])


def test_dtype_only_sets_how_rows_are_labelled_the_fit_is_the_same() -> None:
    # The EM runs in float64 whatever dtype says (float32 EM gave a different fit of the
    # same data on another machine), so both dtypes fit the very same posterior.
    x = smooth_lagged(0)
    a = DPGMM(n_components=20, max_iter=500, tol=1e-4, dtype="float32", random_state=0).fit(x)
    b = DPGMM(n_components=20, max_iter=500, tol=1e-4, dtype="float64", random_state=0).fit(x)
    for name in ("means_", "covariances_", "weights_", "precisions_cholesky_"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert (a.n_iter_, a.n_merges_, a.n_active_) == (b.n_iter_, b.n_merges_, b.n_active_)
    # labelling in float32 can only differ from float64 at near-ties
    assert np.mean(a.predict(x) == b.predict(x)) > 0.999


def test_the_fit_does_not_depend_on_the_blas_thread_count() -> None:
    threadpoolctl = pytest.importorskip("threadpoolctl")
    with threadpoolctl.threadpool_limits(2, user_api="blas"):
        threads = [i["num_threads"] for i in threadpoolctl.threadpool_info()
                   if i["user_api"] == "blas"]
    if not threads or max(threads) < 2:
        pytest.skip(f"this machine's BLAS runs {threads or 'no'} thread(s): nothing to compare")
    fits = []
    for n_threads in (1, 2):
        with threadpoolctl.threadpool_limits(n_threads, user_api="blas"):
            fits.append([DPGMM(n_components=20, max_iter=500, tol=1e-4, random_state=seed)
                         .fit(smooth_lagged(seed)) for seed in (0, 1)])
    for one, two in zip(*fits, strict=True):
        np.testing.assert_allclose(one.means_, two.means_, rtol=0, atol=1e-9)
        np.testing.assert_allclose(one.covariances_, two.covariances_, rtol=0, atol=1e-9)


def test_constant_data_fits_one_component_and_one_or_two_rows_still_fit_and_predict() -> None:
    const = np.ones((200, 3))
    m = DPGMM(n_components=10, random_state=0).fit(const)
    assert m.n_active_ == 1
    assert np.unique(m.predict(const)).size == 1
    tiny = np.array([[0.0, 1.0], [5.0, 5.0]])
    m = DPGMM(n_components=10, random_state=0).fit(tiny)
    assert m.predict(tiny).shape == (2,)
    one = DPGMM(n_components=3).fit(np.zeros((1, 2)))
    assert one.predict(np.zeros((4, 2))).tolist() == [0, 0, 0, 0]


def test_bad_data_and_parameters_are_refused_with_a_message_naming_the_problem() -> None:
    with pytest.raises(ValueError, match="NaN or infinite"):
        DPGMM().fit(np.array([[0.0, np.nan], [1.0, 2.0]]))
    with pytest.raises(ValueError, match="2-D"):
        DPGMM().fit(np.zeros(5))
    with pytest.raises(ValueError, match="no rows"):
        DPGMM().fit(np.zeros((0, 2)))
    with pytest.raises(ValueError, match="not fitted"):
        DPGMM().predict(np.zeros((2, 2)))
    m = DPGMM(n_components=2).fit(np.random.default_rng(0).normal(size=(50, 2)))
    with pytest.raises(ValueError, match="3 features, the model was fitted on 2"):
        m.predict(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="n_components"):
        DPGMM(n_components=0).fit(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="dtype"):
        DPGMM(dtype="float16").fit(np.zeros((3, 2)))


def test_predict_among_some_components_is_the_argmax_of_their_posteriors_only() -> None:
    rng = np.random.default_rng(3)
    x = np.vstack([rng.normal(c, 0.3, size=(200, 2)) for c in ([0, 0], [4, 0], [0, 4])])
    model = DPGMM(n_components=6, random_state=0).fit(x)
    k = model.means_.shape[0]  # the fit may have emptied and dropped some
    assert k >= 2
    allowed = np.zeros(k, dtype=bool)
    allowed[np.unique(model.predict(x))[1:]] = True  # the first used component is left out
    log_proba = model.predict_log_proba(x)
    expected = np.flatnonzero(allowed)[np.argmax(log_proba[:, allowed], axis=1)]
    np.testing.assert_array_equal(model.predict(x, allowed), expected)
    assert set(np.unique(expected)) <= set(np.flatnonzero(allowed))
    np.testing.assert_array_equal(model.predict(x, np.ones(k, dtype=bool)), model.predict(x))
    with pytest.raises(ValueError, match=f"boolean mask of the {k} components with at least one"):
        model.predict(x, np.zeros(k, dtype=bool))
    with pytest.raises(ValueError, match=f"got shape \\({k + 1},\\)"):
        model.predict(x, np.ones(k + 1, dtype=bool))
