"""Physical plausibility of recorded samples, and the bound on the aligned clock, as data.

A damaged or hostile recording can carry finite values no robot produces (a position of
5.8e272 m from one flipped exponent byte) and timestamps a year away from the rest. Such
samples are dropped per stream and counted, like NaN samples; a stream that loses most of its
samples this way makes the recording unusable (rejected ``implausible_values`` /
``implausible_timestamps``), because whatever is left of it is not trustworthy either.

:class:`Limits` holds every threshold; ``None`` switches a check off. The defaults, and why:

* ``workspace_m = 2.0``: |x|, |y|, |z| of a tool-tip position (and a penetration depth) in
  metres. A da Vinci / dVRK arm reaches well under 1 m from its base; 2 m leaves room for any
  base frame choice and still catches every damaged exponent.
* ``quat_norm_tol = 1e-3``: an orientation quaternion's norm must be within 1 +- 1e-3. Robots
  publish unit quaternions to float precision (1e-7 for float32); a damaged byte that changes
  the norm by less than this changes the rotation by under 0.1 degree once normalised (the
  aligner normalises every quaternion).
* ``jaw_limit_rad = pi``: a jaw (gripper) angle outside +-pi is no angle.
* ``linear_speed_m_s = 10.0``, ``angular_speed_rad_s = 100.0``: measured velocities; a
  surgical tool moves under 1 m/s and 10 rad/s.
* ``time_outlier_s = 3600.0``: a message more than an hour from the recording's median message
  time is a damaged or mis-stamped one (a procedure is one session of one recorder).
* ``gesture_label_chars = 256``: a gesture annotation is a short label (JIGSAWS: ``G1`` to
  ``G15``). The aligner repeats the label holding at each frame, so one label of megabytes
  would cost megabytes per frame (a 99 KB file with a 5 MB label took gigabytes and then
  broke its task's features); a longer one is dropped and counted.
* ``max_dropped_fraction = 0.5``: a stream that loses more than half of its finite samples to
  these checks rejects the recording (not the annotations, which are no model input: the
  recording is kept with fewer labels).
* ``frames_per_message = 4.0`` with ``min_cap_s = 60.0``: the aligned clock may have at most
  ``max(4 x messages kept, 60 s x rate)`` frames. Alignment allocates per frame (about 1.4 KiB
  over every lake column and the lookups), so this makes its memory proportional to the data
  kept; contract recordings have 0.1 to 0.3 frames per message at the default 30 Hz (poses
  alone at 100 Hz: 0.3), and 4 still accepts a recording whose only topic is a pose at 7.5 Hz.
  Past it the recording is rejected ``implausible_timestamps`` (or the rate asked is too high).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.lake import GESTURE_COLUMN
from schemas.topics import (
    GESTURE,
    JAW,
    MEASURED_CP,
    MEASURED_CV,
    PENETRATION,
    POSITION_SUFFIXES,
    QUATERNION_SUFFIXES,
    TopicSpec,
)


@dataclass(frozen=True)
class Limits:
    """Thresholds of :mod:`ingest.plausibility` (``None``: that check is off)."""

    workspace_m: float | None = 2.0
    quat_norm_tol: float | None = 1e-3
    jaw_limit_rad: float | None = float(np.pi)
    linear_speed_m_s: float | None = 10.0
    angular_speed_rad_s: float | None = 100.0
    time_outlier_s: float | None = 3600.0
    gesture_label_chars: int | None = 256
    max_dropped_fraction: float = 0.5
    frames_per_message: float = 4.0
    min_cap_s: float = 60.0

    def bounds(self, spec: TopicSpec) -> dict[str, float]:
        """Field suffix -> largest plausible absolute value, for the fields of ``spec``."""
        per_field: dict[str, float | None] = {}
        if spec is MEASURED_CP:
            per_field = dict.fromkeys(POSITION_SUFFIXES, self.workspace_m)
        elif spec is PENETRATION:
            per_field = {"penetration": self.workspace_m}
        elif spec is JAW:
            per_field = {"jaw": self.jaw_limit_rad}
        elif spec is MEASURED_CV:
            per_field = dict.fromkeys(("vx", "vy", "vz"), self.linear_speed_m_s)
            per_field.update(dict.fromkeys(("wx", "wy", "wz"), self.angular_speed_rad_s))
        return {k: v for k, v in per_field.items() if v is not None}

    def describe(self, spec: TopicSpec) -> str:
        """The limits that apply to ``spec``, in words (for rejection messages)."""
        parts = [f"|{k}| <= {v:g}" for k, v in self.bounds(spec).items()]
        if spec is MEASURED_CP and self.quat_norm_tol is not None:
            parts.append(f"quaternion norm within 1 +- {self.quat_norm_tol:g}")
        if spec is GESTURE and self.gesture_label_chars is not None:
            parts.append(f"labels of at most {self.gesture_label_chars} characters")
        return ", ".join(parts) or "none"


#: Only the checks alignment needs for its own memory bound (time outliers, frame cap).
CLOCK_ONLY = Limits(workspace_m=None, quat_norm_tol=None, jaw_limit_rad=None,
                    linear_speed_m_s=None, angular_speed_rad_s=None)
#: What the pipeline applies (``ingest.pipeline.ingest_file``).
DEFAULT_LIMITS = Limits()


#: The limits of :mod:`ingest.usability`, which judges procedures already in the lake before
#: a fit: far wider than :class:`Limits` (a procedure ingested before those checks existed may
#: hold anything; these catch only what no robot can produce, so a procedure the ingest kept
#: always passes). Largest magnitude a feature input can physically have, by lake column
#: suffix (unit).
ABSURD_ABOVE: dict[str, tuple[float, str]] = {
    "x": (10.0, "m"), "y": (10.0, "m"), "z": (10.0, "m"),
    "jaw": (2 * np.pi, "rad"), "penetration": (1.0, "m"),
}
#: A quaternion whose norm is outside this range is not a rotation the lake could have stored.
QUAT_NORM_RANGE = (0.5, 2.0)


def implausible(spec: TopicSpec, values: dict[str, np.ndarray], limits: Limits) -> np.ndarray:
    """Boolean mask of samples with a value outside ``limits`` (NaN compares as plausible:
    non-finite samples are counted apart, by the aligner)."""
    n = len(next(iter(values.values()))) if values else 0
    bad = np.zeros(n, dtype=bool)
    for suffix, bound in limits.bounds(spec).items():
        bad |= np.abs(values[suffix]) > bound
    if spec is MEASURED_CP and limits.quat_norm_tol is not None:
        qx, qy, qz, qw = (values[s] for s in QUATERNION_SUFFIXES)
        with np.errstate(over="ignore", invalid="ignore"):
            norm = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
            bad |= np.abs(norm - 1.0) > limits.quat_norm_tol
    if spec is GESTURE and limits.gesture_label_chars is not None:
        labels = values[GESTURE_COLUMN]
        bad |= np.fromiter((len(str(v)) for v in labels), dtype=np.int64,
                           count=len(labels)) > limits.gesture_label_chars
    return bad


def median_time(sorted_times: list[np.ndarray]) -> int:
    """The (lower) median of the union of several sorted int64 arrays, without concatenating
    them: a bisection on the value, counting with ``searchsorted``."""
    arrays = [t for t in sorted_times if t.size]
    total = sum(t.size for t in arrays)
    if not total:
        raise ValueError("no timestamps")
    k = (total - 1) // 2  # the k-th smallest (0-based) is the lower median
    # it lies between the smallest and the largest of the arrays' own lower medians
    meds = [int(t[(t.size - 1) // 2]) for t in arrays]
    lo, hi = min(meds), max(meds)
    while lo < hi:  # smallest v with more than k values <= v
        mid = (lo + hi) // 2
        if sum(int(np.searchsorted(t, mid, side="right")) for t in arrays) > k:
            hi = mid
        else:
            lo = mid + 1
    return lo


def frame_cap(n_messages: int, rate_hz: float, limits: Limits) -> int:
    """The most frames an aligned clock may have for ``n_messages`` kept messages."""
    return int(max(limits.frames_per_message * n_messages, limits.min_cap_s * rate_hz))
