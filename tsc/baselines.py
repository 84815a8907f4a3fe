"""Baselines of the paper's section 5.1, behind the estimator's interface.

Each is an sklearn-style class: ``fit(demos, times=None)`` with ``demos`` a list of ``(T_i, d)``
arrays sets ``labels_`` (one per-frame int label array per demo, labels shared across demos)
and ``transitions_`` (per demo, the sorted frames where the label changes: frame ``t`` is the
first row of the new segment, as in ``TransitionStateClustering.transitions_``).

* :class:`KMeansSegmenter`: K-Means on the state only.
* :class:`GMMTimeSegmenter` (GMM+T): a full-covariance GMM on the state plus normalised time.
* :class:`GMMHMMSegmenter` (GMM+HMM): an HMM with Gaussian (or Gaussian-mixture) emissions,
  fitted by EM over all demos (hmmlearn), decoded with Viterbi.
* :class:`ChangePointSegmenter`: a change-point peer (``ruptures``' kernel change-point
  detection, penalised), then K-Means on the segments' mean states for shared labels.

States are standardised (zero mean, unit variance per feature over all demos) before fitting,
so the baselines see the same scale whatever the units.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.cluster import KMeans
from sklearn.mixture import GaussianMixture

from tsc.changepoints import changepoints
from tsc.demos import check_demos
from tsc.labels import label_changes


def _standardise(demos: list[np.ndarray]) -> list[np.ndarray]:
    allx = np.concatenate(demos)
    mu, sd = allx.mean(axis=0), allx.std(axis=0)
    sd = np.where(sd > 0, sd, 1.0)  # constant features stay constant (0)
    return [(x - mu) / sd for x in demos]


def _split(labels: np.ndarray, lengths: list[int]) -> list[np.ndarray]:
    return [a.astype(np.int64) for a in np.split(labels, np.cumsum(lengths)[:-1])]


def _transitions(labels: list[np.ndarray]) -> list[np.ndarray]:
    return [label_changes(y) for y in labels]


class _Segmenter(BaseEstimator):
    """Shared parameter checks and fitted attributes."""

    n_segments: int
    random_state: int | None

    def _check_k(self, n_frames: int) -> None:
        if not isinstance(self.n_segments, int | np.integer) or self.n_segments < 1:
            raise ValueError(f"n_segments must be a positive int, got {self.n_segments!r}")
        if self.n_segments > n_frames:
            raise ValueError(f"n_segments={self.n_segments} exceeds the {n_frames} frames")

    def _set_fitted(self, labels: np.ndarray, lengths: list[int]) -> None:
        self.labels_ = _split(labels, lengths)
        self.transitions_ = _transitions(self.labels_)
        self.n_segments_ = int(self.n_segments)


class KMeansSegmenter(_Segmenter):
    """K-Means on the (standardised) state only: no time, no dynamics."""

    def __init__(self, n_segments: int = 2, random_state: int | None = None, n_init: int = 10
                 ) -> None:
        self.n_segments = n_segments
        self.random_state = random_state
        self.n_init = n_init

    def fit(self, demos: Sequence[np.ndarray], times: Sequence[np.ndarray] | None = None
            ) -> KMeansSegmenter:
        """Cluster all frames of all demos; ``times`` is accepted for interface parity."""
        xs, _ = check_demos(demos, times)
        lengths = [len(x) for x in xs]
        self._check_k(sum(lengths))
        km = KMeans(self.n_segments, n_init=self.n_init, random_state=self.random_state)
        self.model_ = km.fit(np.concatenate(_standardise(xs)))
        self._set_fitted(km.labels_, lengths)
        return self


class GMMTimeSegmenter(_Segmenter):
    """GMM+T: a full-covariance GMM on the standardised state plus normalised time.

    Time is each demo's ``times`` (or frame index) rescaled to ``[0, 1]`` over that demo, then
    multiplied by ``time_weight`` after standardising like the state features.
    """

    def __init__(self, n_segments: int = 2, random_state: int | None = None,
                 time_weight: float = 1.0, n_init: int = 3,
                 covariance_type: str = "full") -> None:
        self.n_segments = n_segments
        self.random_state = random_state
        self.time_weight = time_weight
        self.n_init = n_init
        self.covariance_type = covariance_type

    def fit(self, demos: Sequence[np.ndarray], times: Sequence[np.ndarray] | None = None
            ) -> GMMTimeSegmenter:
        """Fit the GMM on ``[state, time]`` of every frame and label each frame."""
        xs, ts = check_demos(demos, times)
        lengths = [len(x) for x in xs]
        self._check_k(sum(lengths))
        tnorm = []
        for t in ts:
            span = t[-1] - t[0]
            tnorm.append((t - t[0]) / span if span > 0 else np.zeros_like(t))
        z = _standardise([np.column_stack([x, tn]) for x, tn in zip(xs, tnorm, strict=True)])
        feats = np.concatenate(z)
        feats[:, -1] *= self.time_weight
        gmm = GaussianMixture(self.n_segments, covariance_type=self.covariance_type,
                              n_init=self.n_init, reg_covar=1e-4,
                              random_state=self.random_state)
        self.model_ = gmm.fit(feats)
        self._set_fitted(gmm.predict(feats), lengths)
        return self


class GMMHMMSegmenter(_Segmenter):
    """GMM+HMM: ``n_segments`` hidden states, each emitting a Gaussian (``n_mix=1``, hmmlearn
    ``GaussianHMM``) or a mixture of ``n_mix`` Gaussians (hmmlearn ``GMMHMM``); Baum-Welch on
    all demos (each its own sequence), Viterbi decoding."""

    def __init__(self, n_segments: int = 2, random_state: int | None = None, n_mix: int = 1,
                 covariance_type: str = "full", n_iter: int = 100) -> None:
        self.n_segments = n_segments
        self.random_state = random_state
        self.n_mix = n_mix
        self.covariance_type = covariance_type
        self.n_iter = n_iter

    def fit(self, demos: Sequence[np.ndarray], times: Sequence[np.ndarray] | None = None
            ) -> GMMHMMSegmenter:
        """Fit the HMM on the standardised states; ``times`` is accepted for interface parity."""
        from hmmlearn.hmm import GMMHMM, GaussianHMM

        xs, _ = check_demos(demos, times)
        lengths = [len(x) for x in xs]
        self._check_k(sum(lengths))
        if self.n_mix < 1:
            raise ValueError(f"n_mix must be >= 1, got {self.n_mix}")
        feats = np.concatenate(_standardise(xs))
        common = dict(n_components=self.n_segments, covariance_type=self.covariance_type,
                      n_iter=self.n_iter, random_state=self.random_state, min_covar=1e-4)
        if self.n_mix == 1:
            model = GaussianHMM(**common)
        else:
            model = GMMHMM(n_mix=self.n_mix, **common)
        with warnings.catch_warnings():
            # hmmlearn warns about degenerate start/transition rows on tiny data sets; the fit
            # still completes, and k = 1 is a legitimate (trivial) model.
            warnings.simplefilter("ignore")
            model.fit(feats, lengths)
            labels = model.predict(feats, lengths)
        self.model_ = model
        self._set_fitted(labels, lengths)
        return self


#: Kernels of :class:`ChangePointSegmenter` (ruptures ``KernelCPD``): ``linear`` is the least
#: squares (piecewise-constant mean, ruptures' ``l2``) cost, ``rbf`` a Gaussian kernel whose
#: bandwidth is set per demo by the median heuristic.
CHANGE_POINT_KERNELS: tuple[str, ...] = ("linear", "rbf")


class ChangePointSegmenter(_Segmenter):
    """Change points by penalised kernel change-point detection (ruptures ``KernelCPD``,
    the exact PELT search), one demo at a time; labels shared across demos by K-Means on the
    segments' mean (standardised) states.

    Penalty rule, the same for every data set (no per-demo annotation): with ``T`` frames and
    ``d`` features, ``pen = penalty * d * log(T)`` for the ``linear`` kernel (BIC for a new
    mean of ``d`` coordinates with unit noise variance: ``penalty = 1`` on standardised
    features) and ``pen = penalty * log(T)`` for ``rbf`` (its cost is bounded per frame
    whatever ``d``). ``min_size``: the fewest frames of a segment. ``n_segments`` is the number
    of labels K-Means gives the segments (at most the number of segments found); the change
    points (``transitions_``) do not depend on it, so two consecutive segments may share a
    label. The search and the penalty rule are :func:`tsc.changepoints.changepoints`.
    """

    def __init__(self, n_segments: int = 2, random_state: int | None = None,
                 kernel: str = "linear", penalty: float = 1.0, min_size: int = 5) -> None:
        self.n_segments = n_segments
        self.random_state = random_state
        self.kernel = kernel
        self.penalty = penalty
        self.min_size = min_size

    def _check_params(self) -> None:
        if self.kernel not in CHANGE_POINT_KERNELS:
            raise ValueError(f"kernel must be one of {CHANGE_POINT_KERNELS}, got {self.kernel!r}")
        if not self.penalty > 0:
            raise ValueError(f"penalty must be > 0, got {self.penalty!r}")
        if not isinstance(self.min_size, int | np.integer) or self.min_size < 1:
            raise ValueError(f"min_size must be a positive int, got {self.min_size!r}")

    def fit(self, demos: Sequence[np.ndarray], times: Sequence[np.ndarray] | None = None
            ) -> ChangePointSegmenter:
        """Detect change points per demo, then label the segments; ``times`` is accepted for
        interface parity."""
        xs, _ = check_demos(demos, times)
        lengths = [len(x) for x in xs]
        self._check_k(sum(lengths))
        self._check_params()
        zs = _standardise(xs)
        bounds = [changepoints(z, int(self.min_size), float(self.penalty), self.kernel)[:-1]
                  for z in zs]  # the last end is len(z)
        edges = [np.concatenate([[0], b, [len(z)]]) for b, z in zip(bounds, zs, strict=True)]
        means = np.array([z[s:e].mean(axis=0) for z, ed in zip(zs, edges, strict=True)
                          for s, e in zip(ed[:-1], ed[1:], strict=True)])
        k = min(int(self.n_segments), len(means))
        seg_labels = KMeans(k, n_init=10, random_state=self.random_state).fit_predict(means)
        labels, i = [], 0
        for ed in edges:
            n_seg = len(ed) - 1
            labels.append(np.repeat(seg_labels[i:i + n_seg], np.diff(ed)))
            i += n_seg
        self.labels_ = [a.astype(np.int64) for a in labels]
        self.transitions_ = bounds
        self.n_segments_ = k
        return self
