"""Checks of the demonstrations every estimator of ``tsc`` is fitted on: a list of ``(T_i, d)``
arrays of finite numbers with one ``d``, and optional per-frame times. One home, so the
estimator and the baselines accept the same input and say what is wrong the same way."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def check_demo(x: object, name: str = "demo", *, n_features: int | None = None,
               reference: str = "demo 0", min_frames: int = 1,
               min_frames_rule: str = "the minimum") -> np.ndarray:
    """``x`` as a float64 ``(T, d)`` array (a 1-D array is one feature). ``n_features``: the
    ``d`` it must have, that of ``reference``; ``min_frames``: the fewest frames, a number
    ``min_frames_rule`` explains in the message (e.g. ``window + 1``)."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} is not a numeric array: {exc}") from exc
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"{name} must be a (T, d) array, got shape {a.shape}")
    if n_features is not None and a.shape[1] != n_features:
        raise ValueError(
            f"{name} has dimension {a.shape[1]}, {reference} has dimension {n_features}"
        )
    if not np.isfinite(a).all():
        bad = int((~np.isfinite(a)).any(axis=1).sum())
        raise ValueError(f"{name} contains NaN or infinite values ({bad} frames)")
    if a.shape[0] < min_frames:
        raise ValueError(
            f"{name} has {a.shape[0]} frames, shorter than {min_frames_rule} = {min_frames}"
        )
    return a


def check_times(t: object, i: int, n_frames: int) -> np.ndarray:
    """The times of demo ``i`` (``n_frames`` frames) as float64: finite, non-decreasing."""
    a = np.asarray(t, dtype=np.float64)
    if a.shape != (n_frames,):
        raise ValueError(
            f"times[{i}] must have shape ({n_frames},) like demo {i}, got {a.shape}"
        )
    if not np.isfinite(a).all():
        raise ValueError(f"times[{i}] contains NaN or infinite values")
    if a.size > 1 and np.any(np.diff(a) < 0):
        raise ValueError(f"times[{i}] is not non-decreasing")
    return a


def check_demos(
    demos: Sequence[np.ndarray], times: Sequence[np.ndarray] | None = None, *,
    min_frames: int = 2, min_frames_rule: str = "the minimum",
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The demos (:func:`check_demo`, all of demo 0's dimension) and their times
    (:func:`check_times`; without ``times``, the frame indices)."""
    if isinstance(demos, np.ndarray) and demos.ndim == 2:
        raise ValueError("demos must be a list of (T_i, d) arrays, got a single 2-D array: "
                         "wrap it in a list")
    demos = list(demos)
    if not demos:
        raise ValueError("no demos: fit needs at least one (T, d) array")
    xs: list[np.ndarray] = []
    for i, x in enumerate(demos):
        xs.append(check_demo(x, f"demo {i}", n_features=xs[0].shape[1] if xs else None,
                             min_frames=min_frames, min_frames_rule=min_frames_rule))
    if times is None:
        return xs, [np.arange(a.shape[0], dtype=np.float64) for a in xs]
    times = list(times)
    if len(times) != len(xs):
        raise ValueError(f"times has {len(times)} arrays for {len(xs)} demos")
    return xs, [check_times(t, i, a.shape[0])
                for i, (t, a) in enumerate(zip(times, xs, strict=True))]
