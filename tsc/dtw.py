"""DTW-aligned L2 distance between two segments (the paper's loop-compaction metric).

The alignment is dtaidistance's C implementation (``dtw_ndim`` via ``warping_path`` with
``use_c=True``); the C extension is checked once at import of this function's first call and a
missing extension is an error rather than a silent fall back to a Python loop.
"""

from __future__ import annotations

import numpy as np
from dtaidistance import dtw as _dtw
from dtaidistance import dtw_ndim as _dtw_ndim
from scipy.spatial.distance import cdist

from tsc.labels import concatenated_ranges

_C_CHECKED = False


def _require_c() -> None:
    global _C_CHECKED
    if not _C_CHECKED:
        if not _dtw.try_import_c(verbose=False):
            raise RuntimeError(
                "dtaidistance's C extension is not available; TSC needs it for loop compaction "
                "(reinstall dtaidistance from a wheel that ships dtw_cc)"
            )
        _C_CHECKED = True


def _downsample(s: np.ndarray, max_len: int) -> np.ndarray:
    if s.shape[0] <= max_len:
        return s
    return s[resample_index(s.shape[0], max_len)]


def _as_series(x: np.ndarray) -> np.ndarray:
    """A contiguous float64 ``(n, d)`` array (a 1-D series becomes one column)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    return x[:, None] if x.ndim == 1 else x


def _check_pair(a: np.ndarray, b: np.ndarray) -> None:
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"segments have different dimensions: {a.shape[1]} vs {b.shape[1]}")
    if a.shape[0] == 0 or b.shape[0] == 0:
        raise ValueError("cannot align an empty segment")


def dtw_path(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Optimal DTW warping path between ``a (n, d)`` and ``b (m, d)`` as an ``(L, 2)`` array."""
    _require_c()
    a, b = _as_series(a), _as_series(b)
    _check_pair(a, b)
    if a.shape[1] == 1:  # dtaidistance wants 1-D buffers for univariate series
        path = _dtw.warping_path(a[:, 0], b[:, 0], use_c=True)
    else:
        path = _dtw.warping_path(a, b, use_c=True, use_ndim=True)
    return np.asarray(path, dtype=np.int64).reshape(-1, 2)


def dtw_distance(a: np.ndarray, b: np.ndarray) -> float:
    """DTW distance between ``a (n, d)`` and ``b (m, d)``: the square root of the squared
    Euclidean distances summed along the optimal warping path (dtaidistance's C
    ``dtw_ndim.distance``; no path is built)."""
    _require_c()
    a, b = _as_series(a), _as_series(b)
    _check_pair(a, b)
    return float(_dtw_ndim.distance(a, b, use_c=True))


def aligned_l2(a: np.ndarray, b: np.ndarray, max_len: int = 400) -> float:
    """The paper's d(j, j+1) = (1/T) sum_t ||s_j[t] - s_{j+1}[t*]||^2 after DTW alignment.

    ``t*`` is the frame of ``b`` aligned to frame ``t`` of ``a``; where DTW maps one frame of
    ``a`` to several of ``b`` their squared distances are averaged, so every frame of ``a``
    counts once and T = len(a). Segments longer than ``max_len`` frames are uniformly
    resampled first (DTW memory and time grow with n * m).
    """
    a = _downsample(_as_series(a), max_len)
    b = _downsample(_as_series(b), max_len)
    path = dtw_path(a, b)
    sq = np.square(a[path[:, 0]] - b[path[:, 1]]).sum(axis=1)
    n = a.shape[0]
    per_t = np.bincount(path[:, 0], weights=sq, minlength=n)
    counts = np.bincount(path[:, 0], minlength=n)
    return float((per_t / counts).mean())


def _checked_pair(a: np.ndarray, b: np.ndarray, max_len: int) -> tuple[np.ndarray, np.ndarray]:
    """``a`` and ``b`` as :func:`aligned_l2` compares them (resampled to ``max_len``)."""
    a = _downsample(_as_series(a), max_len)
    b = _downsample(_as_series(b), max_len)
    _check_pair(a, b)
    return a, b


def aligned_l2_lower_bound(a: np.ndarray, b: np.ndarray, max_len: int = 400) -> float:
    """A lower bound of ``aligned_l2(a, b, max_len)`` without the alignment: every frame of
    ``a`` (resampled as there) at the squared distance of its *nearest* frame of ``b``,
    averaged over ``a``'s frames. Whatever path DTW finds, the frames of ``b`` aligned to a
    frame of ``a`` are no nearer than the nearest one, so their average is at least that
    distance. One ``n x m`` distance matrix in C, a fraction of the DTW's cost."""
    a, b = _checked_pair(a, b, max_len)
    return float(cdist(a, b, "sqeuclidean").min(axis=1).mean())


def resample_index(n: int, max_len: int) -> np.ndarray:
    """The frames of an ``n``-frame segment that :func:`aligned_l2` compares (all of them, or
    ``max_len`` uniformly spread when longer)."""
    if n <= max_len:
        return np.arange(n)
    return np.linspace(0, n - 1, max_len).round().astype(np.int64)


def box_lower_bounds(rows: np.ndarray, lens: np.ndarray, a_idx: np.ndarray,
                     b_idx: np.ndarray) -> np.ndarray:
    """Per pair ``k``, a lower bound of ``aligned_l2(seg[a_idx[k]], seg[b_idx[k]])``, all pairs
    in one pass. ``rows`` are the segments as :func:`aligned_l2` compares them (each resampled
    to ``max_len``, :func:`resample_index`), concatenated, ``lens`` their lengths (>= 1).
    The bound: every frame of the first at the squared distance of the second's bounding box,
    averaged. No frame of the second is nearer than its box, so neither is the average of
    those DTW aligns to a frame. Weaker than :func:`aligned_l2_lower_bound`, but a few array
    operations for all the pairs of a demo: at fleet scale it alone shows ~90 % of the
    repetitions loop compaction compares to be far from a loop (``d`` tens of times the
    paper's ``delta``)."""
    a_idx, b_idx = np.asarray(a_idx, dtype=np.int64), np.asarray(b_idx, dtype=np.int64)
    lens = np.asarray(lens, dtype=np.int64)
    if a_idx.size == 0:
        return np.zeros(0)
    if lens.min() < 1:
        raise ValueError("cannot align an empty segment")
    rows = rows.reshape(rows.shape[0], -1)
    starts = np.cumsum(lens) - lens
    lo, hi = np.minimum.reduceat(rows, starts), np.maximum.reduceat(rows, starts)
    # The rows of every first segment, in pair order, and the pair each belongs to.
    n_a = lens[a_idx]
    take, owner = concatenated_ranges(starts[a_idx], starts[a_idx] + n_a)
    first = rows[take]
    box = b_idx[owner]
    gap = np.maximum(np.maximum(lo[box] - first, first - hi[box]), 0.0)
    return np.bincount(owner, np.einsum("ij,ij->i", gap, gap), a_idx.size) / n_a
