"""Unit quaternions in the contract's xyzw order (``geometry_msgs/Quaternion``): the Hamilton
product, the conjugate and rotation vectors. Shared by alignment (angular velocity from
orientations) and the features (orientation relative to the task's mean)."""

from __future__ import annotations

import numpy as np

_CONJUGATE_SIGNS = np.array([-1.0, -1.0, -1.0, 1.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of xyzw quaternions (``(..., 4)``, broadcast)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """The conjugate (the inverse rotation of a unit quaternion)."""
    return q * _CONJUGATE_SIGNS


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (n,3) of xyzw quaternions (n,4), angle in [0, 2*pi).

    The sign of ``q`` is respected (no canonicalisation to ``w >= 0``), so a sign-continuous
    quaternion sequence maps to a continuous rotation-vector sequence.
    """
    q = np.asarray(q, dtype=np.float64)
    v = q[:, :3]
    s = np.linalg.norm(v, axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 3])
    # angle/s -> 2/w as s -> 0 (small-angle limit), avoiding 0/0.
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / q[:, 3])
    return v * scale[:, None]
