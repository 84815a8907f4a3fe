"""A fast variational Dirichlet-process Gaussian mixture (stick-breaking, full covariances).

The model and its mean-field updates are those of scikit-learn's ``BayesianGaussianMixture``
with ``weight_concentration_prior_type="dirichlet_process"`` (Blei & Jordan 2006; Bishop ch.
10 for the Normal-Wishart part), and the same default priors, so the two are comparable. What
makes it fast on the long, highly autocorrelated n(t) series of TSC:

* the variational EM runs on a random subsample of at most ``max_fit_samples`` rows (a few
  thousand independent frames say as much about 30 regimes as 80,000 correlated ones), then
  every row is assigned with the fitted posterior;
* k-means++ seeding followed by a few Lloyd iterations starts EM near a good optimum;
* the E-step for all components is one matrix product ``X @ [P_1 .. P_K]`` (``P_k`` the
  precision Cholesky factors; float64 in EM, float32 by default when every row is labelled)
  and the M-step one weighted product, instead of per-sample Python or per-component work;
* the convergence test is relative: the change of the mean per-sample log normaliser, so the
  tolerance does not shrink with N (scikit-learn's absolute ``tol`` effectively never stops).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import ClassVar

import numpy as np
from scipy.special import digamma, gammaln
from sklearn.base import BaseEstimator
from sklearn.cluster import kmeans_plusplus
from sklearn.utils import check_random_state
from sklearn.utils.validation import check_is_fitted

from tsc.params import Constraint, Interval, Options, check_params

_CHUNK_ROWS = 8192
#: Seeds drawn from a random state lie in [0, SEED_MAX) (what numpy's legacy seeding accepts).
SEED_MAX = int(np.iinfo(np.int32).max)


def _check_X(X: np.ndarray, n_features: int | None = None, what: str = "X") -> np.ndarray:
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"{what} must be a 2-D array (n_samples, n_features), got shape {X.shape}")
    if X.shape[0] == 0:
        raise ValueError(f"{what} has no rows")
    if n_features is not None and X.shape[1] != n_features:
        raise ValueError(f"{what} has {X.shape[1]} features, the model was fitted on {n_features}")
    if not np.isfinite(X).all():
        raise ValueError(f"{what} contains NaN or infinite values")
    return X


class DPGMM(BaseEstimator):
    """Variational DP-GMM (truncated stick-breaking) with full covariances.

    Parameters
    ----------
    n_components : truncation level K of the stick-breaking process (upper bound on clusters).
    weight_concentration_prior : DP concentration alpha; ``None`` means ``1 / n_components``
        (scikit-learn's default). Larger values favour more clusters.
    mean_precision_prior : beta_0 of the Normal-Wishart prior (default 1.0).
    degrees_of_freedom_prior : nu_0; ``None`` means ``n_features``.
    covariance_prior : W_0^{-1}; ``None`` means the empirical covariance of the data; a float
        scales that empirical covariance.
    reg_covar : added to the diagonal of every covariance.
    max_iter, tol : EM stops when the mean per-sample log normaliser changes by less than tol.
    max_fit_samples : EM runs on at most this many randomly chosen rows (``None``: all rows).
    n_init_kmeans_iter : Lloyd iterations after k-means++ seeding.
    dtype : "float32" (fast) or "float64" for the per-sample products of labelling rows
        (``predict``). The variational EM on the subsample always runs in float64: in
        float32 its rounding, which depends on the BLAS kernel and thread count, grew over
        the iterations into a different fit of the same data on another machine.
    merge, max_merge_rounds : after EM converges, greedy merge moves on the components'
        sufficient statistics (accepted when the evidence plus DP partition term rises), then
        EM again; repeated up to ``max_merge_rounds`` times. ``merge=False`` is plain VB.
    random_state : seed for the subsample and the seeding.

    Fitted attributes: ``means_``, ``covariances_``, ``weights_``, ``precisions_cholesky_``,
    ``n_active_`` (components that win at least one training row), ``converged_``,
    ``weight_concentration_`` (Beta posteriors of the sticks), ``mean_precision_``,
    ``degrees_of_freedom_`` (as scikit-learn names them), ``n_iter_`` (all EM iterations),
    ``n_merges_``, ``lower_bound_`` (mean log normaliser of the last E-step).
    """

    def __init__(
        self,
        *,
        n_components: int = 20,
        weight_concentration_prior: float | None = None,
        mean_precision_prior: float = 1.0,
        degrees_of_freedom_prior: float | None = None,
        covariance_prior: float | np.ndarray | None = None,
        reg_covar: float = 1e-6,
        max_iter: int = 200,
        tol: float = 1e-3,
        max_fit_samples: int | None = 8000,
        n_init_kmeans_iter: int = 10,
        dtype: str = "float32",
        merge: bool = True,
        max_merge_rounds: int = 3,
        random_state: int | np.random.RandomState | None = None,
    ) -> None:
        self.n_components = n_components
        self.weight_concentration_prior = weight_concentration_prior
        self.mean_precision_prior = mean_precision_prior
        self.degrees_of_freedom_prior = degrees_of_freedom_prior
        self.covariance_prior = covariance_prior
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.tol = tol
        self.max_fit_samples = max_fit_samples
        self.n_init_kmeans_iter = n_init_kmeans_iter
        self.dtype = dtype
        self.merge = merge
        self.max_merge_rounds = max_merge_rounds
        self.random_state = random_state

    # ------------------------------------------------------------------ fitting
    #: What each checked parameter accepts (``tsc.params``), in the order they are checked;
    #: the priors that depend on the data are checked in the fit.
    _parameter_table: ClassVar[dict[str, list[Constraint]]] = {
        "n_components": [Interval("count", 1, None)],
        "weight_concentration_prior": [Interval("real", 0, None, closed="neither"), None],
        "mean_precision_prior": [Interval("real", 0, None, closed="neither")],
        "reg_covar": [Interval("real", 0, None)],
        "max_iter": [Interval("count", 1, None)],
        "dtype": [Options(("float32", "float64"))],
        "max_fit_samples": [Interval("count", 1, None), None],
    }

    def _check_params(self) -> None:
        check_params(self.get_params(deep=False), self._parameter_table)

    def fit(self, X: np.ndarray, y: None = None) -> DPGMM:
        """Fit the variational posterior on (a subsample of) X; returns self."""
        X = _check_X(X)
        return self.fit_sampled(X.shape[0], lambda idx: X if idx is None else X[idx])

    def fit_sampled(self, n_rows: int,
                    take: Callable[[np.ndarray | None], np.ndarray]) -> DPGMM:
        """The same fit as ``fit(X)`` on an ``X`` of ``n_rows`` rows that is never built:
        ``take(idx)`` returns the rows ``X[idx]`` of the subsample (sorted indices), or all of
        ``X`` for ``idx=None`` (when ``n_rows <= max_fit_samples``). The subsample and the
        result are those of ``fit(X)`` under the same ``random_state``."""
        self._check_params()
        rng = check_random_state(self.random_state)
        if self.max_fit_samples is not None and n_rows > self.max_fit_samples:
            idx = np.sort(rng.choice(n_rows, size=int(self.max_fit_samples), replace=False))
            Xf = _check_X(take(idx))
        else:
            Xf = _check_X(take(None))
        return self._fit_rows(Xf, rng)

    def _fit_rows(self, Xf: np.ndarray, rng: np.random.RandomState) -> DPGMM:
        """The fit on the rows ``Xf``: priors, k-means++ seeding, variational EM, then merge
        moves and EM again."""
        # Centre once: float32 products are then accurate, and the mean prior becomes 0.
        self._center = Xf.mean(axis=0)
        Xc = Xf - self._center
        # EM in float64 whatever ``dtype``: its iterations amplify rounding, and float32's
        # differs with the BLAS kernel and thread count, so one data set gave different fits
        # on different machines. Labelling rows (predict) is not iterated: it uses ``dtype``.
        self._work_dtype = np.dtype(np.float64)
        self.n_features_in_ = Xf.shape[1]
        self._set_priors(Xc)
        k = int(min(self.n_components, Xf.shape[0]))
        resp = self._init_resp(Xc, k, rng)
        self._m_step(Xc, resp)
        self.n_iter_ = 0
        self.n_merges_ = 0
        log_resp = self._run_em(Xc)
        for _ in range(int(self.max_merge_rounds) if self.merge else 0):
            groups = self._merge_plan()
            if len(groups) == self._nk.size:
                break
            log_resp = self._merge(Xc, log_resp, groups)
        self._finalise()
        labels = self._log_resp(Xc).argmax(axis=1)
        self.n_active_ = int(np.unique(labels).size)
        self._work_dtype = np.dtype(self.dtype)
        return self

    def _set_priors(self, Xc64: np.ndarray) -> None:
        """The Dirichlet-process and Normal-Wishart priors (scikit-learn's defaults, so the
        benchmarks compare like with like) for the centred rows ``Xc64``."""
        nf, d = Xc64.shape
        self._alpha = (
            1.0 / self.n_components
            if self.weight_concentration_prior is None
            else float(self.weight_concentration_prior)
        )
        self._beta0 = float(self.mean_precision_prior)
        self._nu0 = float(
            d if self.degrees_of_freedom_prior is None else self.degrees_of_freedom_prior
        )
        if self._nu0 <= d - 1:
            raise ValueError(f"degrees_of_freedom_prior must be > n_features - 1 = {d - 1}")
        emp = np.atleast_2d(np.cov(Xc64, rowvar=False, bias=True)) if nf > 1 else np.zeros((d, d))
        if self.covariance_prior is None:
            cov_prior = emp
        elif np.isscalar(self.covariance_prior):
            cov_prior = emp * float(self.covariance_prior)
        else:
            cov_prior = np.asarray(self.covariance_prior, dtype=np.float64)
            if cov_prior.shape != (d, d):
                raise ValueError(f"covariance_prior must have shape {(d, d)}")
        # A constant feature has zero variance: floor the prior so Cholesky never fails.
        floor = max(self.reg_covar, 1e-9 * max(np.trace(cov_prior) / d, 1e-12))
        self._cov_prior = cov_prior + floor * np.eye(d)

    def _merge(self, Xc: np.ndarray, log_resp: np.ndarray, groups: list[list[int]]
               ) -> np.ndarray:
        """One round of merge moves: each of ``groups`` becomes one component (its members'
        responsibilities summed), then EM again; the new log responsibilities."""
        self.n_merges_ += self._nk.size - len(groups)
        r = np.exp(log_resp)
        merged = np.stack([r[:, g].sum(axis=1) for g in groups], axis=1)
        merged /= np.maximum(merged.sum(axis=1, keepdims=True), 1e-300)
        self._m_step(Xc, merged)
        return self._run_em(Xc)

    def _run_em(self, Xc: np.ndarray) -> np.ndarray:
        """Variational EM from the current posterior until the tolerance; last log resp."""
        prev = -np.inf
        self.converged_ = False
        log_resp, mean_norm = self._e_step(Xc)
        for _ in range(int(self.max_iter)):
            self._m_step(Xc, np.exp(log_resp))
            self.n_iter_ += 1
            log_resp, mean_norm = self._e_step(Xc)
            if abs(mean_norm - prev) < self.tol:
                self.converged_ = True
                break
            prev = mean_norm
        self.lower_bound_ = float(mean_norm)
        return log_resp

    def _log_evidence(self, nk: np.ndarray, sx: np.ndarray, sxx: np.ndarray) -> np.ndarray:
        """Normal-Wishart log marginal likelihood of components given their statistics."""
        d = sx.shape[-1]
        xbar = sx / nk[:, None]
        scatter = sxx - nk[:, None, None] * xbar[:, :, None] * xbar[:, None, :]
        beta = self._beta0 + nk
        nu = self._nu0 + nk
        winv = (
            self._cov_prior[None]
            + scatter
            + (self._beta0 * nk / beta)[:, None, None] * xbar[:, :, None] * xbar[:, None, :]
        )
        _, ld = np.linalg.slogdet(winv)
        _, ld0 = np.linalg.slogdet(self._cov_prior)

        def mvgammaln(a: np.ndarray) -> np.ndarray:
            return gammaln(a[:, None] - 0.5 * np.arange(d)[None, :]).sum(axis=1) + 0.25 * d * (
                d - 1
            ) * np.log(np.pi)

        return (
            -0.5 * nk * d * np.log(np.pi)
            + 0.5 * d * (np.log(self._beta0) - np.log(beta))
            + 0.5 * self._nu0 * ld0
            - 0.5 * nu * ld
            + mvgammaln(0.5 * nu)
            - mvgammaln(np.array([0.5 * self._nu0]))
        )

    def _merge_plan(self) -> list[list[int]]:
        """Greedy merge moves: groups of components whose union raises the evidence.

        Two components are merged when the Normal-Wishart evidence of the union plus the DP
        partition term (log G(N_i + N_j) - log G(N_i) - log G(N_j) - log alpha) beats keeping
        them apart. Variational EM started from k-means++ seeds only empties redundant
        components very slowly (each split of a regime is a local optimum); these moves let
        the DP prior act. Near-empty components (< 0.5 expected points) are dropped.
        """
        nk, sx, sxx = (a.copy() for a in self._stats)
        keep = [j for j in range(nk.size) if nk[j] >= 0.5]
        if not keep:
            keep = [int(np.argmax(nk))]
        groups = {j: [j] for j in keep}
        ev = dict(zip(keep, self._log_evidence(nk[keep], sx[keep], sxx[keep]), strict=True))
        log_alpha = np.log(self._alpha)
        while len(groups) > 1:
            ids = sorted(groups)
            ii, jj = np.triu_indices(len(ids), 1)
            a, b = np.asarray(ids)[ii], np.asarray(ids)[jj]
            ev_ab = self._log_evidence(nk[a] + nk[b], sx[a] + sx[b], sxx[a] + sxx[b])
            gain = (
                ev_ab
                - np.array([ev[i] for i in a])
                - np.array([ev[j] for j in b])
                + gammaln(nk[a] + nk[b])
                - gammaln(nk[a])
                - gammaln(nk[b])
                - log_alpha
            )
            best = int(np.argmax(gain))
            if gain[best] <= 0:
                break
            i, j = int(a[best]), int(b[best])
            nk[i] += nk[j]
            sx[i] += sx[j]
            sxx[i] += sxx[j]
            ev[i] = float(ev_ab[best])
            groups[i].extend(groups.pop(j))
            ev.pop(j)
        return [sorted(g) for _, g in sorted(groups.items())]

    def _init_resp(self, Xc: np.ndarray, k: int, rng: np.random.RandomState) -> np.ndarray:
        n = Xc.shape[0]
        if k == 1:
            return np.ones((n, 1), dtype=np.float64)
        uniq = np.unique(Xc, axis=0) if n <= 50000 else Xc
        k_eff = min(k, uniq.shape[0])
        seed = rng.randint(SEED_MAX)
        if k_eff < 2:
            labels = np.zeros(n, dtype=np.int64)
        else:
            centers, _ = kmeans_plusplus(Xc, k_eff, random_state=seed)
            # A few vectorised Lloyd steps (sklearn's KMeans costs more in thread-pool set-up
            # than the work itself at these sizes).
            x2 = np.einsum("nd,nd->n", Xc, Xc)
            labels = np.zeros(n, dtype=np.int64)
            for _ in range(max(1, int(self.n_init_kmeans_iter))):
                d2 = x2[:, None] - 2.0 * (Xc @ centers.T) + (centers**2).sum(axis=1)[None, :]
                labels = d2.argmin(axis=1)
                counts = np.bincount(labels, minlength=k_eff)
                sums = np.zeros_like(centers)
                np.add.at(sums, labels, Xc)
                used = counts > 0
                new = centers.copy()
                new[used] = sums[used] / counts[used, None]
                if np.allclose(new, centers):
                    break
                centers = new
        resp = np.zeros((n, k), dtype=np.float64)
        resp[np.arange(n), labels] = 1.0
        return resp

    def _m_step(self, Xc: np.ndarray, resp: np.ndarray) -> None:
        n, d = Xc.shape
        k = resp.shape[1]
        nk = resp.sum(axis=0) + 10 * np.finfo(np.float64).eps
        r = resp.astype(Xc.dtype, copy=False)
        sx = (r.T @ Xc).astype(np.float64)  # (k, d)
        xbar = sx / nk[:, None]
        # Weighted scatter about each component's mean. Responsibilities are nearly one-hot,
        # so each component only needs the rows it holds noticeably: ~2 N d^2 work instead of
        # K N d^2. Centring before the product keeps it positive semi-definite even when
        # n(t) is nearly collinear ([x(t+1); x(t)] with x(t+1) ~ x(t)) in float32.
        scatter = np.zeros((k, d, d), dtype=np.float64)
        for j in range(k):
            rows = np.flatnonzero(r[:, j] > 1e-6)
            if rows.size == 0:
                continue
            xj = Xc[rows] - xbar[j].astype(Xc.dtype)
            scatter[j] = ((xj * r[rows, j, None]).T @ xj).astype(np.float64)
        scatter = 0.5 * (scatter + np.transpose(scatter, (0, 2, 1)))
        sk = scatter / nk[:, None, None] + self.reg_covar * np.eye(d)
        sxx = scatter + nk[:, None, None] * xbar[:, :, None] * xbar[:, None, :]
        beta = self._beta0 + nk
        means = (nk[:, None] * xbar) / beta[:, None]  # mean prior is 0 after centring
        diff = xbar  # xbar - m0 with m0 = 0
        winv = (
            self._cov_prior[None]
            + nk[:, None, None] * sk
            + (self._beta0 * nk / beta)[:, None, None] * diff[:, :, None] * diff[:, None, :]
        )
        nu = self._nu0 + nk
        cov = winv / nu[:, None, None]
        cov = 0.5 * (cov + np.transpose(cov, (0, 2, 1)))
        prec_chol = self._precision_cholesky(cov)
        self._nk, self._beta, self._nu = nk, beta, nu
        self._stats = (nk, sx, sxx)
        self._means_c, self._cov, self._prec_chol = means, cov, prec_chol
        # Stick-breaking Beta posteriors: v_k ~ Beta(1 + N_k, alpha + sum_{j>k} N_j).
        tail = np.concatenate((np.cumsum(nk[::-1])[::-1][1:], [0.0]))
        self.weight_concentration_ = (1.0 + nk, self._alpha + tail)

    def _precision_cholesky(self, cov: np.ndarray) -> np.ndarray:
        """Batched ``inv(chol(cov)).T`` so that ``x^T cov^-1 x = ||x @ P||^2``."""
        try:
            lo = np.linalg.cholesky(cov)
        except np.linalg.LinAlgError:
            # Rounding made a nearly singular component indefinite: floor its eigenvalues.
            for j in range(cov.shape[0]):
                w, v = np.linalg.eigh(cov[j])
                floor = max(self.reg_covar, 1e-10 * max(float(w.max()), 1e-12))
                cov[j] = (v * np.maximum(w, floor)) @ v.T
                cov[j] = 0.5 * (cov[j] + cov[j].T)
            lo = np.linalg.cholesky(cov)
        return np.transpose(np.linalg.inv(lo), (0, 2, 1))

    def _log_resp(self, Xc: np.ndarray) -> np.ndarray:
        return self._e_step(Xc)[0]

    def _e_step_terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-component constants, stacked precision factors and projected means of the
        E-step's log-probabilities (shared by every chunk of rows)."""
        d = self._means_c.shape[1]
        k = self._means_c.shape[0]
        a, b = self.weight_concentration_
        dab = digamma(a + b)
        e_log_v = digamma(a) - dab
        e_log_1mv = digamma(b) - dab
        e_log_pi = e_log_v + np.concatenate(([0.0], np.cumsum(e_log_1mv[:-1])))
        log_det = np.log(np.diagonal(self._prec_chol, axis1=1, axis2=2)).sum(axis=1)
        log_lambda = d * np.log(2.0) + digamma(
            0.5 * (self._nu[:, None] - np.arange(d)[None, :])
        ).sum(axis=1)
        const = (
            e_log_pi
            + log_det
            - 0.5 * d * np.log(2 * np.pi)
            - 0.5 * d * np.log(self._nu)
            + 0.5 * (log_lambda - d / self._beta)
        )
        dt = self._work_dtype
        p_all = np.transpose(self._prec_chol, (1, 0, 2)).reshape(d, k * d).astype(dt)
        mp = np.einsum("kd,kde->ke", self._means_c, self._prec_chol).reshape(1, k * d).astype(dt)
        return const, p_all, mp

    @staticmethod
    def _weighted_log_prob(xc: np.ndarray, terms: tuple[np.ndarray, ...]) -> np.ndarray:
        """Unnormalised log responsibilities of the rows ``xc`` (one chunk)."""
        const, p_all, mp = terms
        k = const.size
        y = xc.astype(p_all.dtype, copy=False) @ p_all
        y -= mp
        y3 = y.reshape(-1, k, p_all.shape[0])
        quad = np.einsum("nkd,nkd->nk", y3, y3).astype(np.float64)
        return const[None, :] - 0.5 * quad

    def _e_step(self, Xc: np.ndarray) -> tuple[np.ndarray, float]:
        n = Xc.shape[0]
        terms = self._e_step_terms()
        log_resp = np.empty((n, terms[0].size), dtype=np.float64)
        total = 0.0
        for s in range(0, n, _CHUNK_ROWS):
            lr = self._weighted_log_prob(Xc[s : s + _CHUNK_ROWS], terms)
            top = lr.max(axis=1)
            norm = top + np.log(np.exp(lr - top[:, None]).sum(axis=1))
            log_resp[s : s + _CHUNK_ROWS] = lr - norm[:, None]
            total += float(norm.sum())
        return log_resp, total / n

    def _finalise(self) -> None:
        a, b = self.weight_concentration_
        ev = a / (a + b)
        w = ev * np.concatenate(([1.0], np.cumprod(1.0 - ev[:-1])))
        self.weights_ = w / w.sum()
        self.means_ = self._means_c + self._center
        self.covariances_ = self._cov.copy()
        self.precisions_cholesky_ = self._prec_chol.copy()
        self.mean_precision_ = self._beta.copy()
        self.degrees_of_freedom_ = self._nu.copy()

    # -------------------------------------------------------------- prediction
    def _check_fitted(self) -> None:
        check_is_fitted(self, "means_", msg="this DPGMM is not fitted yet: call fit(X) first")

    def _centred(self, X: np.ndarray) -> np.ndarray:
        return (X - self._center).astype(self._work_dtype)

    def predict_log_proba(self, X: np.ndarray) -> np.ndarray:
        """Log posterior responsibilities ``(n_samples, n_components)``."""
        self._check_fitted()
        return self._log_resp(self._centred(_check_X(X, self.n_features_in_)))

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """Posterior responsibilities ``(n_samples, n_components)``; rows sum to 1."""
        return np.exp(self.predict_log_proba(X))

    def predict(self, X: np.ndarray, components: np.ndarray | None = None) -> np.ndarray:
        """Most likely component of every row (in chunks: memory independent of n).

        ``components``: a boolean mask over the components; only those marked compete (the
        mixture without the others, renormalised), e.g. once some were pruned. ``None``: all.
        """
        self._check_fitted()
        X = _check_X(X, self.n_features_in_)
        labels = np.empty(X.shape[0], dtype=np.int64)
        terms = self._e_step_terms()
        if components is not None:
            allowed = np.asarray(components, dtype=bool)
            if allowed.shape != terms[0].shape or not allowed.any():
                raise ValueError(f"components must be a boolean mask of the "
                                 f"{terms[0].size} components with at least one True, got "
                                 f"shape {allowed.shape} with {int(allowed.sum())} True")
            terms = (np.where(allowed, terms[0], -np.inf), *terms[1:])
        # The argmax needs no normalisation (a per-row constant): no exp / log per row.
        for s in range(0, X.shape[0], _CHUNK_ROWS):
            chunk = self._centred(X[s : s + _CHUNK_ROWS])
            labels[s : s + _CHUNK_ROWS] = self._weighted_log_prob(chunk, terms).argmax(axis=1)
        return labels

    def fit_predict(self, X: np.ndarray, y: None = None) -> np.ndarray:
        """Fit, then label every row of X (not only the subsample)."""
        return self.fit(X).predict(X)
