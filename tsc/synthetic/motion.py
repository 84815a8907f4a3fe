"""Motion primitives of the simulated arms: minimum-jerk time scaling (with an optional pause
part-way), Bezier paths through control points, xyzw quaternions and their slerp."""

from __future__ import annotations

import numpy as np


def _quat_from_rotvec(rv: np.ndarray) -> np.ndarray:
    """The xyzw unit quaternion of rotation vector ``rv`` (identity for a zero vector)."""
    angle = float(np.linalg.norm(rv))
    if angle < 1e-12:
        return np.array([0.0, 0.0, 0.0, 1.0])
    axis = rv / angle
    return np.concatenate([axis * np.sin(angle / 2), [np.cos(angle / 2)]])


def _slerp(q0: np.ndarray, q1: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Spherical interpolation between xyzw quaternions at fractions ``s`` (shortest arc)."""
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        out = q0[None, :] + s[:, None] * (q1 - q0)[None, :]
    else:
        th = np.arccos(dot)
        out = (np.sin((1 - s) * th)[:, None] * q0 + np.sin(s * th)[:, None] * q1) / np.sin(th)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _min_jerk(n: int) -> np.ndarray:
    """Minimum-jerk time scaling 10 u^3 - 15 u^4 + 6 u^5 over n frames (0 -> 1, at rest)."""
    u = np.linspace(0.0, 1.0, n)
    return u**3 * (10 - 15 * u + 6 * u**2)


def _bezier(points: list[np.ndarray], s: np.ndarray) -> np.ndarray:
    """De Casteljau evaluation of a Bezier curve through its control points at ``s``."""
    pts = [np.broadcast_to(p, (s.shape[0], 3)) for p in points]
    while len(pts) > 1:
        pts = [(1 - s)[:, None] * a + s[:, None] * b for a, b in zip(pts[:-1], pts[1:],
                                                                       strict=True)]
    return np.array(pts[0])


def _time_scaling(n: int, pause: tuple[float, int] | None) -> np.ndarray:
    """Path fraction per frame; with ``pause=(fraction, frames)`` the motion stops part-way."""
    if pause is None or n < 8:
        return _min_jerk(n)
    frac, hold = pause
    n_a = max(int(round((n - hold) * frac)), 2)
    n_b = max(n - hold - n_a, 2)
    return np.concatenate([frac * _min_jerk(n_a), np.full(hold, frac),
                           frac + (1 - frac) * _min_jerk(n_b)])[:n]
