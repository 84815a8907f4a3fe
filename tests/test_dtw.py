"""DTW-aligned L2 distance used by loop compaction."""

from __future__ import annotations

import numpy as np
import pytest
from dtaidistance import dtw

from tsc.dtw import aligned_l2, dtw_path


def test_c_extension_is_used() -> None:
    # The issue demands the C implementation, not dtaidistance's pure-Python fallback.
    assert dtw.try_import_c(verbose=False)


def test_identical_and_time_warped_copies_are_at_distance_zero() -> None:
    rng = np.random.default_rng(0)
    a = np.cumsum(rng.normal(size=(60, 3)), axis=0)
    assert aligned_l2(a, a) == 0.0
    slowed = np.repeat(a, 2, axis=0)  # same motion at half speed
    assert aligned_l2(a, slowed) == pytest.approx(0.0, abs=1e-12)
    assert aligned_l2(slowed, a) == pytest.approx(0.0, abs=1e-12)


def test_hand_computed_values() -> None:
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


def test_bad_input() -> None:
    with pytest.raises(ValueError, match="different dimensions"):
        aligned_l2(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="empty"):
        aligned_l2(np.zeros((0, 2)), np.zeros((4, 2)))
