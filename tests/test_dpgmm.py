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


def test_float32_and_float64_agree() -> None:
    x, _ = blobs(n=2000)
    a = DPGMM(n_components=8, dtype="float32", random_state=0).fit(x)
    b = DPGMM(n_components=8, dtype="float64", random_state=0).fit(x)
    assert adjusted_rand_score(a.predict(x), b.predict(x)) > 0.99


def test_degenerate_inputs() -> None:
    const = np.ones((200, 3))
    m = DPGMM(n_components=10, random_state=0).fit(const)
    assert m.n_active_ == 1
    assert np.unique(m.predict(const)).size == 1
    tiny = np.array([[0.0, 1.0], [5.0, 5.0]])
    m = DPGMM(n_components=10, random_state=0).fit(tiny)
    assert m.predict(tiny).shape == (2,)
    one = DPGMM(n_components=3).fit(np.zeros((1, 2)))
    assert one.predict(np.zeros((4, 2))).tolist() == [0, 0, 0, 0]


def test_bad_input_messages() -> None:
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
