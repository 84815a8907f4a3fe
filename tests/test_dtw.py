"""DTW-aligned L2 distance used by loop compaction."""

from __future__ import annotations

import numpy as np
import pytest
from dtaidistance import dtw

import tsc.dtw as tsc_dtw
from tsc.dtw import (
    aligned_l2,
    aligned_l2_lower_bound,
    box_lower_bounds,
    dtw_distance,
    dtw_path,
    resample_index,
)


def test_every_alignment_asks_dtaidistance_for_its_c_implementation(monkeypatch) -> None:
    # The issue demands the C implementation, not dtaidistance's pure-Python fallback.
    assert dtw.try_import_c(verbose=False)
    calls = []
    original = tsc_dtw._dtw.warping_path

    def recording_warping_path(s1, s2, *args, **kwargs):
        calls.append((np.ndim(s1), kwargs))
        return original(s1, s2, *args, **kwargs)

    monkeypatch.setattr(tsc_dtw._dtw, "warping_path", recording_warping_path)
    rng = np.random.default_rng(3)
    one_d, n_d = rng.normal(size=(2, 12)), rng.normal(size=(2, 12, 3))
    for a, b in (one_d, n_d):
        dtw_path(a, b)
        aligned_l2(a, b)
    assert [ndim for ndim, _ in calls] == [1, 1, 2, 2]
    assert all(kwargs.get("use_c") is True for _, kwargs in calls), calls
    assert all(kwargs.get("use_ndim") is True for ndim, kwargs in calls if ndim == 2), calls


def test_a_missing_c_extension_is_an_error_not_a_python_fallback(monkeypatch) -> None:
    monkeypatch.setattr(tsc_dtw, "_C_CHECKED", False)
    monkeypatch.setattr(tsc_dtw._dtw, "try_import_c", lambda verbose=False: False)
    with pytest.raises(RuntimeError, match="dtaidistance's C extension is not available"):
        dtw_path(np.zeros(3), np.zeros(4))
    with pytest.raises(RuntimeError, match="dtaidistance's C extension is not available"):
        aligned_l2(np.zeros((3, 2)), np.zeros((4, 2)))


def test_identical_and_time_warped_copies_are_at_distance_zero() -> None:
    rng = np.random.default_rng(0)
    a = np.cumsum(rng.normal(size=(60, 3)), axis=0)
    assert aligned_l2(a, a) == 0.0
    slowed = np.repeat(a, 2, axis=0)  # same motion at half speed
    assert aligned_l2(a, slowed) == pytest.approx(0.0, abs=1e-12)
    assert aligned_l2(slowed, a) == pytest.approx(0.0, abs=1e-12)


def test_aligned_l2_matches_hand_computed_values() -> None:
    # a = 0,1,2 ; b = 0,0,1,3 -> path (0,0),(0,1),(1,2),(2,3): per-frame of a: 0, 0, 1 -> 1/3
    assert aligned_l2(np.array([0.0, 1, 2]), np.array([0.0, 0, 1, 3])) == pytest.approx(1 / 3)
    # constant offset of 1 in each of 2 dims: every aligned pair is at squared distance 2
    assert aligned_l2(np.zeros((5, 2)), np.ones((7, 2))) == pytest.approx(2.0)


def test_path_is_monotone_and_spans_both_series() -> None:
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(30, 4)), rng.normal(size=(45, 4))
    p = dtw_path(a, b)
    assert tuple(p[0]) == (0, 0) and tuple(p[-1]) == (29, 44)
    steps = np.diff(p, axis=0)
    assert np.all(steps >= 0) and np.all(steps.sum(axis=1) >= 1)


def test_farther_segment_has_larger_distance() -> None:
    t = np.linspace(0, 1, 50)[:, None]
    base = np.hstack([np.sin(6 * t), t])
    assert aligned_l2(base, base + 0.1) < aligned_l2(base, base + 1.0)


def test_long_segments_are_resampled_not_rejected() -> None:
    rng = np.random.default_rng(2)
    a = rng.normal(size=(3000, 14))
    d = aligned_l2(a, a[::-1].copy(), max_len=200)
    assert np.isfinite(d) and d > 0


def test_aligned_l2_refuses_series_of_different_dimensions_or_empty_ones() -> None:
    with pytest.raises(ValueError, match="different dimensions"):
        aligned_l2(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="empty"):
        aligned_l2(np.zeros((0, 2)), np.zeros((4, 2)))


def _nearest_frame_bound(a: np.ndarray, b: np.ndarray) -> float:
    """Reference: per frame of a, the squared distance to its nearest frame of b, averaged."""
    a, b = np.atleast_2d(a.T).T, np.atleast_2d(b.T).T
    return float(np.mean([min(float(((f - g) ** 2).sum()) for g in b) for f in a]))


def test_the_lower_bound_is_each_frames_nearest_distance_averaged() -> None:
    rng = np.random.default_rng(3)
    for n, m, d in [(5, 7, 1), (30, 12, 4), (17, 17, 14)]:
        a, b = rng.normal(size=(n, d)), rng.normal(size=(m, d))
        assert aligned_l2_lower_bound(a, b) == pytest.approx(_nearest_frame_bound(a, b), rel=1e-12)
    assert aligned_l2_lower_bound(np.array([0.0, 1, 2]), np.array([0.0, 0, 1, 3])) \
        == pytest.approx(1 / 3)


def test_the_lower_bound_never_exceeds_the_aligned_distance() -> None:
    rng = np.random.default_rng(4)
    for _ in range(200):
        n, m = rng.integers(1, 60, size=2)
        d = int(rng.integers(1, 6))
        a = np.cumsum(rng.normal(size=(n, d)), axis=0)
        b = np.cumsum(rng.normal(size=(m, d)), axis=0) * rng.uniform(0.1, 2)
        max_len = int(rng.integers(10, 80))
        assert aligned_l2_lower_bound(a, b, max_len) <= aligned_l2(a, b, max_len) * (1 + 1e-12)


def test_the_lower_bound_resamples_long_segments_as_the_distance_does() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(3000, 3)), rng.normal(size=(900, 3))
    idx_a = np.linspace(0, 2999, 100).round().astype(int)
    idx_b = np.linspace(0, 899, 100).round().astype(int)
    assert aligned_l2_lower_bound(a, b, max_len=100) == pytest.approx(
        _nearest_frame_bound(a[idx_a], b[idx_b]), rel=1e-12)


def test_the_lower_bound_rejects_what_the_distance_rejects() -> None:
    with pytest.raises(ValueError, match="different dimensions"):
        aligned_l2_lower_bound(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="empty"):
        aligned_l2_lower_bound(np.zeros((0, 2)), np.zeros((4, 2)))


def _box_reference(a: np.ndarray, b: np.ndarray) -> float:
    """Reference: per frame of a, the squared distance to b's bounding box, averaged."""
    lo, hi = b.min(axis=0), b.max(axis=0)
    return float(np.mean([sum(max(lo[k] - f[k], 0.0, f[k] - hi[k]) ** 2 for k in range(f.size))
                          for f in a]))


def _concatenated(parts, max_len=400):
    ds = [np.atleast_2d(p.T).T[resample_index(len(p), max_len)] for p in parts]
    return np.concatenate(ds), np.array([len(p) for p in ds])


def test_box_bounds_are_each_frames_distance_to_the_other_segment_s_box_averaged() -> None:
    rng = np.random.default_rng(6)
    parts = [rng.normal(size=(int(rng.integers(1, 30)), 4)) * rng.uniform(0.1, 2)
             + rng.uniform(0, 2) for _ in range(12)]
    a_idx, b_idx = rng.integers(0, 12, size=40), rng.integers(0, 12, size=40)
    got = box_lower_bounds(*_concatenated(parts), a_idx, b_idx)
    for k, (i, j) in enumerate(zip(a_idx, b_idx, strict=True)):
        assert got[k] == pytest.approx(_box_reference(parts[i], parts[j]), rel=1e-12, abs=1e-15)
        assert got[k] <= aligned_l2_lower_bound(parts[i], parts[j]) * (1 + 1e-12)
        assert got[k] <= aligned_l2(parts[i], parts[j]) * (1 + 1e-12)
    assert box_lower_bounds(*_concatenated(parts), [], []).shape == (0,)
    with pytest.raises(ValueError, match="empty"):
        box_lower_bounds(np.zeros((3, 2)), np.array([0, 3]), [0], [1])


def test_resampling_keeps_short_segments_and_spreads_long_ones_as_the_distance_does() -> None:
    assert resample_index(5, 10).tolist() == [0, 1, 2, 3, 4]
    idx = resample_index(3000, 50)
    assert idx.size == 50 and idx[0] == 0 and idx[-1] == 2999 and np.all(np.diff(idx) > 0)
    rng = np.random.default_rng(8)
    a, b = rng.normal(size=(3000, 2)), rng.normal(size=(900, 2)) * 0.1
    got = box_lower_bounds(*_concatenated([a, b], 50), [0], [1])[0]
    assert got == pytest.approx(_box_reference(a[idx], b[resample_index(900, 50)]), rel=1e-12)
    assert got <= aligned_l2(a, b, max_len=50)


def _dtw_distance_reference(a: np.ndarray, b: np.ndarray) -> float:
    """The textbook dynamic programme: cumulative squared Euclidean cost, then its root."""
    cost = np.full((a.shape[0] + 1, b.shape[0] + 1), np.inf)
    cost[0, 0] = 0.0
    for i in range(1, a.shape[0] + 1):
        for j in range(1, b.shape[0] + 1):
            step = float(np.sum((a[i - 1] - b[j - 1]) ** 2))
            cost[i, j] = step + min(cost[i - 1, j], cost[i, j - 1], cost[i - 1, j - 1])
    return float(np.sqrt(cost[-1, -1]))


def test_the_dtw_distance_is_the_root_of_the_optimal_paths_summed_squared_cost() -> None:
    rng = np.random.default_rng(4)
    for n, m, d in ((12, 17, 3), (20, 9, 1), (1, 5, 2)):
        a, b = rng.normal(size=(n, d)), rng.normal(size=(m, d))
        assert dtw_distance(a, b) == pytest.approx(_dtw_distance_reference(a, b), rel=1e-10)
    x = rng.normal(size=(30, 2))
    assert dtw_distance(x, np.repeat(x, 2, axis=0)) == 0.0  # a slowed copy
    with pytest.raises(ValueError, match="different dimensions"):
        dtw_distance(np.zeros((4, 2)), np.zeros((4, 3)))
