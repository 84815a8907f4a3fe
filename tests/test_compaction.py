"""Loop compaction's lower-bound screen: the same decisions as aligning every repetition."""

from __future__ import annotations

import numpy as np
import pytest

from tsc.compaction import compact_loops
from tsc.dtw import aligned_l2


def _reference(x, frames, pairs, tau, delta, max_len=400, valid=None):
    """compact_loops before the screen: every repetition aligned with DTW."""
    n, end = frames.size, x.shape[0]
    compacted = np.zeros(n, dtype=bool)
    shift = np.zeros(tau.shape[0])
    bounds = np.r_[frames, end]

    def part(a, b):
        seg = x[a:b]
        if valid is None or not valid[a:b].any():
            return seg
        return seg[valid[a:b]]

    i, dists = 0, []
    while i < n:
        b = next((k for k in range(i + 1, n) if pairs[k] == pairs[i]), None)
        if b is None:
            i += 1
            continue
        d = aligned_l2(part(bounds[i], bounds[i + 1]), part(bounds[b], bounds[b + 1]), max_len)
        dists.append((int(frames[i]), int(frames[b]), d))
        if d <= delta:
            compacted[i:b] = True
            shift[frames[b]:] += float(tau[frames[b]] - tau[frames[i]])
            i = b
        else:
            i += 1
    return compacted, shift, dists


def _demo(rng, n_moves):
    """A demo of repeated moves (each a noisy copy of one of three shapes) and its
    transitions: frames, (from, to) pairs, times and a validity mask."""
    shapes = [np.cumsum(rng.normal(size=(int(rng.integers(8, 40)), 3)), axis=0) * 0.1
              for _ in range(3)]
    parts, frames, pairs, row, prev = [], [], [], 0, 0
    for _ in range(n_moves):
        k = int(rng.integers(0, 3))
        seg = shapes[k] + rng.normal(0, rng.choice([0.001, 0.03, 0.1]), shapes[k].shape)
        frames.append(row)
        pairs.append((prev, k))
        parts.append(seg)
        row += seg.shape[0]
        prev = k
    x = np.vstack(parts)
    valid = rng.random(x.shape[0]) > 0.1
    return x, np.asarray(frames[1:]), pairs[1:], np.cumsum(rng.uniform(0.5, 1.5, x.shape[0])), valid


@pytest.mark.parametrize("seed", range(12))
def test_compaction_decides_as_if_every_repetition_were_aligned(seed) -> None:
    rng = np.random.default_rng(seed)
    x, frames, pairs, tau, valid = _demo(rng, 30)
    measured = [d for *_, d in _reference(x, frames, pairs, tau, -1.0, valid=valid)[2]]
    # deltas at, between and around the distances themselves (the screen's edge cases)
    for delta in [0.0, *np.quantile(measured, [0.1, 0.3, 0.5, 0.9]), measured[0], np.inf]:
        for mask in (None, valid):
            res = compact_loops(x, frames, pairs, tau, float(delta), max_len=25, valid=mask)
            ref_c, ref_s, ref_d = _reference(x, frames, pairs, tau, float(delta), 25, mask)
            assert res.compacted.tolist() == ref_c.tolist()
            assert np.array_equal(res.shift, ref_s)
            # the same repetitions compared; d is measured, or NaN where its bound decided
            assert [f[:2] for f in res.distances] == [f[:2] for f in ref_d]
            for (_, _, d), (_, _, d_ref) in zip(res.distances, ref_d, strict=True):
                assert np.isnan(d) or d == d_ref
                assert not np.isnan(d) or np.isinf(delta) or d_ref > delta


def test_a_repetition_far_beyond_delta_is_not_aligned(monkeypatch) -> None:
    import tsc.compaction as compaction

    def fail(*args, **kwargs):
        raise AssertionError("aligned a pair its lower bound already decides")

    monkeypatch.setattr(compaction, "aligned_l2", fail)
    a = np.linspace(0, 1, 20)[:, None] * np.ones((1, 2))
    x = np.vstack([np.zeros((10, 2)), a, a[::-1], a + 5.0])
    res = compact_loops(x, np.array([10, 30, 50]), [(0, 1), (1, 0), (0, 1)],
                        np.arange(70.0), delta=0.01)
    assert res.compacted.tolist() == [False, False, False]
    assert np.isnan(res.distances[0][2])


def test_a_repetition_is_the_next_transition_with_the_same_pair() -> None:
    from tsc.compaction import _next_repetition

    pairs = [(0, 1), (1, 0), (0, 1), (1, 2), (0, 1), (1, 0)]
    ref = [next((k for k in range(i + 1, len(pairs)) if pairs[k] == pairs[i]), -1)
           for i in range(len(pairs))]
    assert _next_repetition(pairs).tolist() == ref == [2, 5, 4, -1, -1, -1]
    assert _next_repetition([]).tolist() == []


@pytest.mark.parametrize("seed", range(6))
def test_the_compared_rows_are_every_segment_s_valid_part_resampled_concatenated(seed) -> None:
    from tsc.compaction import _compared_rows
    from tsc.dtw import resample_index

    rng = np.random.default_rng(seed)
    x = rng.normal(size=(300, 3))
    bounds = np.r_[np.sort(rng.choice(np.arange(5, 299), 8, replace=False)), 300]
    valid = rng.random(300) > 0.3
    valid[bounds[2]:bounds[3]] = False  # a segment with no valid frame: all of its frames
    for mask in (None, valid):
        for max_len in (4, 30, 400):
            rows, lens = _compared_rows(x, bounds, mask, max_len)
            ref = [_valid_part(x, bounds[k], bounds[k + 1], mask) for k in range(8)]
            ref = [p[resample_index(len(p), max_len)] for p in ref]
            assert lens.tolist() == [len(p) for p in ref]
            np.testing.assert_array_equal(rows, np.concatenate(ref))


def _valid_part(x: np.ndarray, a: int, b: int, valid: np.ndarray | None) -> np.ndarray:
    """Reference: segment ``[a, b)``'s valid frames, or all of them when none is."""
    seg = x[a:b]
    if valid is None:
        return seg
    keep = valid[a:b]
    return seg[keep] if keep.any() else seg
