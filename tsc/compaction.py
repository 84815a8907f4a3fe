"""Loop compaction (Algorithm 1, line 6; paper section 4.4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tsc.dtw import aligned_l2, aligned_l2_lower_bound, box_lower_bounds, resample_index

# A bound above delta by this relative margin proves d > delta whatever the rounding of
# either computation (both are sums of a few hundred terms: relative errors ~1e-13).
_BOUND_MARGIN = 1e-9


@dataclass
class CompactionResult:
    """``compacted``: bool per input transition; ``shift``: per frame, time to subtract;
    ``distances``: ``(frame a, frame b, d)`` per repetition compared, ``d`` NaN where it was
    not measured (``delta = inf``, or its lower bound already exceeded ``delta``)."""

    compacted: np.ndarray
    shift: np.ndarray
    distances: list[tuple[int, int, float]]


def compact_loops(
    x: np.ndarray,
    frames: np.ndarray,
    pairs: list[tuple[int, int]],
    tau: np.ndarray,
    delta: float,
    max_len: int = 400,
    valid: np.ndarray | None = None,
) -> CompactionResult:
    """Compact repeated regime transitions of one demo.

    ``frames`` (sorted) are the demo's surviving transitions with their effective
    ``(regime_from, regime_to)`` ``pairs``; ``tau`` the time of every frame. For a transition
    ``a = i->j``, the next transition ``b`` with the same pair is its repetition. The segment
    starting at ``a`` (up to the next transition) and the one starting at ``b`` are aligned with
    DTW; if their distance ``d <= delta`` (the paper's rule, section 4.4) the attempt is a loop:
    transitions ``a .. b-1`` are marked compacted, ``b`` stands for the whole repetition, and
    every frame from ``b`` on is shifted back in time by ``tau[b] - tau[a]`` (the removed
    length). Scanning resumes at ``b``, so three tries of the same move compact into the last.
    ``delta = inf`` compacts every repetition. ``valid`` (bool per frame) marks the frames
    of non-pruned regimes: only those are compared, so a pruned return motion absorbed into a
    failed attempt does not hide the repetition (pruning comes first "to take advantage of
    the removal of outlier regimes during the looping process", section 4.4).

    A pair for which a lower bound of ``d`` exceeds ``delta`` is not a loop and is not
    aligned (the same decision as the DTW's, for a fraction of its cost): the bounding-box
    bound of every candidate pair at once (:func:`tsc.dtw.box_lower_bounds`), then the
    nearest-frame bound (:func:`tsc.dtw.aligned_l2_lower_bound`) of a pair it leaves open.
    """
    frames = np.asarray(frames, dtype=np.int64)
    n = frames.size
    compacted = np.zeros(n, dtype=bool)
    shift = np.zeros(tau.shape[0], dtype=np.float64)
    distances: list[tuple[int, int, float]] = []
    bounds = np.r_[frames, x.shape[0]]
    # Transition i is only ever compared with its next repetition: every candidate pair is
    # known before the scan, and their bounds are computed together.
    nxt = _next_repetition(pairs)
    if not np.isinf(delta) and np.any(nxt >= 0):
        rows, starts, lens, box = _compared_segments(x, bounds, nxt, valid, max_len)
    i = 0
    while i < n:
        b = int(nxt[i])
        if b < 0:
            i += 1
            continue
        if np.isinf(delta):  # compact every repetition: no need to measure
            d, loop = float("nan"), True
        else:
            seg_a = rows[starts[i] : starts[i] + lens[i]]
            seg_b = rows[starts[b] : starts[b] + lens[b]]
            d, loop = _distance(seg_a, seg_b, max_len, delta, box[i])
        distances.append((int(frames[i]), int(frames[b]), d))
        if loop:
            compacted[i:b] = True
            shift[frames[b] :] += float(tau[frames[b]] - tau[frames[i]])
            i = b
        else:
            i += 1
    return CompactionResult(compacted=compacted, shift=shift, distances=distances)


def _compared_segments(x: np.ndarray, bounds: np.ndarray, nxt: np.ndarray,
                       valid: np.ndarray | None, max_len: int) -> tuple[np.ndarray, ...]:
    """The segments as the distance compares them (:func:`_compared_rows`: rows, starts,
    lengths) and, per transition, the bounding-box lower bound of its distance to its next
    repetition (-inf where it has none)."""
    rows, lens = _compared_rows(x, bounds, valid, max_len)
    cand = np.flatnonzero(nxt >= 0)
    box = np.full(nxt.size, -np.inf)
    box[cand] = box_lower_bounds(rows, lens, cand, nxt[cand])
    return rows, np.cumsum(lens) - lens, lens, box


def _distance(seg_a: np.ndarray, seg_b: np.ndarray, max_len: int, delta: float,
              box: float) -> tuple[float, bool]:
    """``(d, d <= delta)`` for two segments as the distance compares them; ``d`` NaN (not a
    loop) when a lower bound of it (``box``, then the nearest frames') already exceeds
    ``delta``."""
    limit = delta * (1 + _BOUND_MARGIN)
    if box > limit or aligned_l2_lower_bound(seg_a, seg_b, max_len) > limit:
        return float("nan"), False  # d >= its bound > delta: no need to align
    d = aligned_l2(seg_a, seg_b, max_len=max_len)
    return d, d <= delta


def _compared_rows(x: np.ndarray, bounds: np.ndarray, valid: np.ndarray | None,
                   max_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Every segment ``[bounds[k], bounds[k + 1])`` as the distance compares it (its valid
    frames, or all of them when none is; resampled to ``max_len``), concatenated, and their
    lengths, without a Python step per segment."""
    first, sizes = int(bounds[0]), np.diff(bounds)
    seg = np.repeat(np.arange(sizes.size), sizes)
    keep = np.ones(seg.size, dtype=bool) if valid is None else valid[first:].astype(bool)
    if valid is not None:
        keep |= (np.bincount(seg, keep, sizes.size) == 0)[seg]  # no valid frame: all of them
    frames = first + np.flatnonzero(keep)
    lens = np.bincount(seg[keep], minlength=sizes.size)
    long = np.flatnonzero(lens > max_len)
    if long.size:  # resampled as tsc.dtw does it
        starts = np.cumsum(lens) - lens
        take = [np.arange(s, s + n) for s, n in zip(starts.tolist(), lens.tolist(), strict=True)]
        for k in long.tolist():
            take[k] = starts[k] + resample_index(int(lens[k]), max_len)
        frames = frames[np.concatenate(take)]
        lens = np.minimum(lens, max_len)
    return x[frames], lens


def _next_repetition(pairs: list[tuple[int, int]]) -> np.ndarray:
    """Per transition, the index of the next one with the same (from, to) pair, else -1."""
    out = np.full(len(pairs), -1, dtype=np.int64)
    last: dict[tuple[int, int], int] = {}
    for k in range(len(pairs) - 1, -1, -1):
        key = (int(pairs[k][0]), int(pairs[k][1]))
        out[k] = last.get(key, -1)
        last[key] = k
    return out
