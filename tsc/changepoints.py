"""Regime labels held constant between change points of n(t) (beyond the paper).

The regime DP-GMM labels every frame on its own, so on real recordings its label flickers
wherever the trajectory crosses from one component's region into another's, in the middle of
a motion as much as between motions (on JIGSAWS suturing and knot tying, the frames where it
changes match the annotated gesture switches no better than chance: precision 0.33 at
+-1 s). A change-point segmentation of the same n(t) rows says *when* the signal changes: a
penalised least-squares fit of a piecewise-constant mean (PELT, the l2 cost, ``ruptures``'
``KernelCPD`` with the linear kernel), penalty ``penalty_factor * d * log T`` (the BIC rule's
shape, the same factor for every task). Each segment then takes its most frequent DP-GMM
component, so the regimes stay the DP-GMM's and a transition is a change point where that
label changes (precision 0.47 on the same data).

Optional per-column ``weights`` scale the rows before the search, so that some coordinates
count more in the cost (the pipeline weights the grippers: a grasp or a release is where most
gestures begin and end, but the jaws are 2 of 14 columns).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import ruptures


def changepoints(z: np.ndarray, min_size: int, penalty_factor: float,
                 kernel: str = "linear", weights: np.ndarray | None = None) -> np.ndarray:
    """End rows (exclusive, the last one ``len(z)``) of the segments of ``z`` (T, d), by
    ``ruptures.KernelCPD`` (exact PELT). Penalty: ``penalty_factor * d * log T`` for the
    ``linear`` kernel (least squares: BIC for a new mean of ``d`` unit-variance coordinates),
    ``penalty_factor * log T`` for ``rbf`` (its cost per frame is bounded whatever ``d``).
    ``weights`` (d,): each column of ``z`` is multiplied by its weight first."""
    n, d = z.shape
    if n < 2 * min_size:
        return np.array([n], dtype=np.int64)
    if weights is not None:
        z = z * check_weights(weights, d)
    algo = ruptures.KernelCPD(kernel=kernel, min_size=int(min_size)).fit(z)
    return np.asarray(algo.predict(pen=penalty(n, d, penalty_factor, kernel)), dtype=np.int64)


def check_weights(weights: np.ndarray | Sequence[float], n_columns: int) -> np.ndarray:
    """``weights`` as a float array of ``n_columns`` finite values > 0, else ValueError."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (n_columns,):
        raise ValueError(f"change-point weights: {w.size} given for {n_columns} columns")
    if not (np.all(np.isfinite(w)) and np.all(w > 0)):
        raise ValueError(f"change-point weights must be finite and > 0, got {w.tolist()}")
    return w


def penalty(n_rows: int, n_features: int, penalty_factor: float, kernel: str = "linear") -> float:
    """The penalty of one change point (see :func:`changepoints`)."""
    per = n_features if kernel == "linear" else 1
    return float(penalty_factor) * per * float(np.log(n_rows))


def segment_majority(labels: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """``labels`` with every segment ``[previous end, end)`` set to its most frequent label
    (ties: the smallest)."""
    out = np.asarray(labels).copy()
    start = 0
    for end in ends.tolist():
        vals, counts = np.unique(out[start:end], return_counts=True)
        if vals.size:
            out[start:end] = vals[np.argmax(counts)]
        start = end
    return out


def regime_breaks(z: np.ndarray, min_size: int, penalty_factor: float,
                  weights: np.ndarray | None = None) -> np.ndarray:
    """The segment ends of one demo's standardised n(t) rows ``z`` (columns scaled by
    ``weights``, if given) that its regime labels are held constant between."""
    return changepoints(z, max(2, min_size), penalty_factor, weights=weights)


def changepoint_regimes(z: np.ndarray, labels: np.ndarray, min_size: int,
                        penalty_factor: float, weights: np.ndarray | None = None) -> np.ndarray:
    """Per-frame regime labels of one demo, constant between the change points of its
    standardised n(t) rows ``z`` (:func:`regime_breaks`): the majority DP-GMM component of
    each segment."""
    if z.shape[0] != labels.shape[0]:
        raise ValueError(f"{z.shape[0]} n(t) rows but {labels.shape[0]} labels")
    return segment_majority(labels, regime_breaks(z, min_size, penalty_factor, weights))
