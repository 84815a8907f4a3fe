"""Put every contract topic of one recording onto one common clock.

The recording's topics arrive at their own rates on unaligned clocks (poses 100 Hz, jaw 50 Hz,
vision 30 Hz, annotations whenever). :func:`align_recording` cleans each topic (drop non-finite
samples, sort, de-duplicate timestamps), then samples every topic on a fixed-rate clock by
as-of (sample-and-hold) lookup: a frame at time ``t`` takes the latest sample with
``log_time <= t``. The result is one row per frame in ``schemas.lake.KINEMATICS_SCHEMA``.

Choices worth knowing:

* The clock runs from the first pose (``measured_cp``) sample to the last kept message of any
  contract topic, at ``rate_hz`` (default 30 Hz). ``start_ns``/``end_ns`` report the first and
  last log time of all messages kept (CONTRACT.md ``procedures``), which can lie outside the
  clock only by less than one frame at the end, or earlier at the start when a non-pose topic
  began before the first pose.
* Frames before an arm topic's first sample are filled *backward* with that first sample
  (rather than null) so that features never see holes; the amount filled is reported in
  ``AlignedProcedure.notes``. Topics absent from the recording stay all-null.
* Counters, summed over topics: ``n_dropped_nonfinite`` samples with a NaN/inf field (or a
  zero quaternion), ``n_out_of_order`` neighbouring pairs (in file order) whose log time goes
  backwards, ``n_duplicate_timestamps`` samples removed because another sample of the same
  topic has the same log time. Duplicates keep the *last* sample written for that time (a
  re-sent message supersedes the earlier one); the sort is stable, so "last" is file order.
* Plausibility (:mod:`ingest.plausibility`, ``limits``): finite samples outside the physical
  limits are dropped and counted in ``n_dropped_implausible`` (before de-duplication, like
  NaN samples); messages more than an hour from the median message time are dropped and
  counted in ``n_dropped_time_outliers``; a stream losing most of its samples either way
  rejects the recording (``implausible_values`` / ``implausible_timestamps``), and so does a
  clock that would have more frames than ``frame_cap`` allows for the messages kept: the
  memory of alignment follows the data, never the timestamps.
* Quaternions are normalised and made sign-continuous (``q`` and ``-q`` are the same rotation;
  flipping keeps ``dot(q_t, q_{t-1}) >= 0`` so orientation features do not jump).
* Without ``measured_cv`` the velocities are derived on the common clock: central finite
  differences of position, and angular velocity (world frame) from the rotation between
  neighbouring frames' quaternions.
* The gesture label holds from its message until the next one; frames before the first
  annotation are null, ``""`` (unlabelled) is kept as ``""``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from ingest.plausibility import CLOCK_ONLY, Limits, frame_cap, implausible, median_time
from ingest.quaternions import quat_conj, quat_mul, quat_to_rotvec
from ingest.types import RecordingData, RecordingRejected, TopicArrays
from schemas.lake import DEFAULT_RATE_HZ, FRAME, GESTURE_COLUMN, KINEMATICS_SCHEMA, T_NS, T_S
from schemas.topics import (
    ARMS,
    GESTURE,
    MEASURED_CP,
    MEASURED_CV,
    POSITION_SUFFIXES,
    QUATERNION_SUFFIXES,
    TopicSpec,
    arm_column,
    parse_topic,
)

_QUAT_SUFFIXES = QUATERNION_SUFFIXES
_POS_SUFFIXES = POSITION_SUFFIXES
_LIN_VEL_SUFFIXES = ("vx", "vy", "vz")
_ANG_VEL_SUFFIXES = ("wx", "wy", "wz")


@dataclass
class AlignedProcedure:
    """One procedure on its common clock, plus what cleaning did to it."""

    table: pa.Table  # schemas.lake.KINEMATICS_SCHEMA
    n_dropped_nonfinite: int
    n_duplicate_timestamps: int
    n_out_of_order: int
    start_ns: int  # first log_time of the messages kept
    end_ns: int  # last log_time of the messages kept
    n_frames: int
    rate_hz: float
    arms: list[str] = field(default_factory=list)  # arms with a measured_cp topic
    derived_velocity_arms: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # human-readable remarks (backfill, ...)
    n_dropped_implausible: int = 0  # finite samples outside the physical limits
    n_dropped_time_outliers: int = 0  # samples too far from the median message time

    @property
    def duration_s(self) -> float:
        """Seconds between the first and last kept message."""
        return (self.end_ns - self.start_ns) / 1e9


@dataclass
class _Clean:
    """One topic after cleaning: strictly increasing times, finite values."""

    spec: TopicSpec
    arm: str | None
    t: np.ndarray
    values: dict[str, np.ndarray]
    n_finite: int = 0  # finite samples before the plausibility checks
    n_implausible: int = 0  # ... of which outside the physical limits (dropped)


def _clean_topic(
    ta: TopicArrays, spec: TopicSpec, arm: str | None, counters: dict[str, int],
    limits: Limits,
) -> _Clean:
    t = np.asarray(ta.log_time_ns, dtype=np.int64)
    n = t.shape[0]
    values: dict[str, np.ndarray] = {}
    for f in spec.fields:
        if f.suffix not in ta.values:
            raise ValueError(f"topic {ta.topic}: field {f.suffix!r} missing from the samples")
        v = np.asarray(ta.values[f.suffix])
        if v.shape != (n,):
            raise ValueError(
                f"topic {ta.topic}: field {f.suffix!r} has shape {v.shape}, expected ({n},)"
            )
        values[f.suffix] = v

    keep, n_implausible = _usable(spec, values, limits)
    counters["nonfinite"] += int(n - keep.sum()) - n_implausible
    counters["implausible"] += n_implausible
    n_finite = int(keep.sum()) + n_implausible
    t = t[keep]
    values = {k: v[keep] for k, v in values.items()}

    if t.size > 1:
        counters["out_of_order"] += int(np.count_nonzero(np.diff(t) < 0))
        order = np.argsort(t, kind="stable")
        t = t[order]
        values = {k: v[order] for k, v in values.items()}
        # Keep the last sample of each run of equal times.
        last = np.ones(t.size, dtype=bool)
        last[:-1] = t[1:] != t[:-1]
        counters["duplicates"] += int(t.size - last.sum())
        t = t[last]
        values = {k: v[last] for k, v in values.items()}

    if spec is MEASURED_CP and t.size:
        q = np.stack([values[s] for s in _QUAT_SUFFIXES], axis=1).astype(np.float64)
        q = sign_continuous(q / np.linalg.norm(q, axis=1, keepdims=True))
        for i, s in enumerate(_QUAT_SUFFIXES):
            values[s] = q[:, i]
    return _Clean(spec, arm, t, values, n_finite=n_finite, n_implausible=n_implausible)


def _usable(spec: TopicSpec, values: dict[str, np.ndarray], limits: Limits
            ) -> tuple[np.ndarray, int]:
    """Mask of the samples kept, and how many finite samples ``limits`` refused. Non-finite
    samples first, so a duplicate pair with one NaN keeps the good sample."""
    keep = np.ones(len(next(iter(values.values()))), dtype=bool)
    for v in values.values():
        if v.dtype.kind == "f":
            keep &= np.isfinite(v)
    if spec is MEASURED_CP:
        q = np.stack([values[s] for s in _QUAT_SUFFIXES], axis=1).astype(np.float64)
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.linalg.norm(q, axis=1)
        keep &= norm > 1e-9  # a zero quaternion is no rotation at all: damaged sample
    bad = implausible(spec, values, limits) & keep
    n_bad = int(np.count_nonzero(bad))
    if n_bad:
        keep &= ~bad
    return keep, n_bad


def sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternions (rows, any component order) so consecutive rows have dot >= 0.

    The sign of each row relative to the previous one is decided by their dot product; the
    cumulative product of those signs gives each row's flip relative to the first row.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[0] < 2:
        return q.copy()
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    step = np.where(dots < 0, -1.0, 1.0)
    sign = np.concatenate([[1.0], np.cumprod(step)])
    return q * sign[:, None]


def angular_velocity(q: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """World-frame angular velocity (n,3) from xyzw quaternions sampled at ``t_s``.

    Central differences: the rotation from frame i-1 to i+1, as a rotation vector, over the
    time between them (one-sided at the ends). Zero where the time step is zero.
    """
    n = q.shape[0]
    if n < 2:
        return np.zeros((n, 3))
    lo = np.concatenate([[0], np.arange(n - 2), [n - 2]])
    hi = np.concatenate([[1], np.arange(2, n), [n - 1]])
    dq = quat_mul(q[hi], quat_conj(q[lo]))
    dq *= np.where(dq[:, 3:4] < 0, -1.0, 1.0)  # shortest rotation between the two frames
    dt = t_s[hi] - t_s[lo]
    rv = quat_to_rotvec(dq)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(dt[:, None] > 0, rv / np.where(dt > 0, dt, 1.0)[:, None], 0.0)


def _frame_clock(start: int, end: int, rate_hz: float) -> np.ndarray:
    # Frame k is at start + round(k * period) ns; keep every frame at or before ``end``. The
    # rounding to whole ns means a recording sampled at exactly rate_hz ends on a frame.
    period = 1e9 / rate_hz
    n = int(np.floor((end - start) / period)) + 2
    frames = start + np.round(np.arange(n, dtype=np.float64) * period).astype(np.int64)
    return frames[frames <= end]


def _screen_values(recording: RecordingData, cleaned: list[_Clean], limits: Limits,
                   notes: list[str]) -> None:
    """A note per stream that lost samples to the physical limits; ``implausible_values``
    when one lost more than ``max_dropped_fraction`` of its finite samples so."""
    for c in cleaned:
        if not c.n_implausible:
            continue
        topic = c.spec.topic(c.arm)
        if c.spec is not GESTURE and c.n_implausible > limits.max_dropped_fraction * c.n_finite:
            raise RecordingRejected(
                recording.source_uri, "implausible_values",
                f"{topic}: {c.n_implausible} of {c.n_finite} samples outside the physical "
                f"limits ({limits.describe(c.spec)}); more than "
                f"{limits.max_dropped_fraction:.0%} of a stream is not trusted",
            )
        notes.append(f"{topic}: {c.n_implausible} sample(s) outside the physical limits "
                     f"({limits.describe(c.spec)}) dropped")


def _drop_time_outliers(recording: RecordingData, cleaned: list[_Clean], limits: Limits,
                        notes: list[str]) -> int:
    """Drop (in place, by slicing: no copy) the samples more than ``time_outlier_s`` from
    the median message time; ``implausible_timestamps`` when a kinematic stream loses more
    than ``max_dropped_fraction`` of its samples so. Returns how many were dropped."""
    if limits.time_outlier_s is None or not any(c.t.size for c in cleaned):
        return 0
    med = median_time([c.t for c in cleaned])
    w = int(limits.time_outlier_s * 1e9)
    i64 = np.iinfo(np.int64)
    first, last = max(med - w, int(i64.min)), min(med + w, int(i64.max))
    dropped = 0
    for c in cleaned:
        lo = int(np.searchsorted(c.t, first, side="left"))
        hi = int(np.searchsorted(c.t, last, side="right"))
        k = c.t.size - (hi - lo)
        if not k:
            continue
        topic = c.spec.topic(c.arm)
        if c.spec is not GESTURE and k > limits.max_dropped_fraction * c.t.size:
            raise RecordingRejected(
                recording.source_uri, "implausible_timestamps",
                f"{topic}: {k} of {c.t.size} messages more than {limits.time_outlier_s:g} s "
                f"from the recording's median message time (ns {med})",
            )
        notes.append(f"{topic}: {k} message(s) more than {limits.time_outlier_s:g} s from "
                     "the median message time dropped")
        c.t = c.t[lo:hi]
        c.values = {f: v[lo:hi] for f, v in c.values.items()}
        dropped += k
    return dropped


def _check_frames(recording: RecordingData, nonempty: list[_Clean], clock_start: int, end_ns: int,
                  rate_hz: float, limits: Limits) -> None:
    """Refuse a clock that would allocate more frames than the data kept justify."""
    n_kept = sum(c.t.size for c in nonempty)
    n_frames = int((end_ns - clock_start) * rate_hz // 1e9) + 1
    cap = frame_cap(n_kept, rate_hz, limits)
    if n_frames > cap:
        raise RecordingRejected(
            recording.source_uri, "implausible_timestamps",
            f"{n_kept} messages kept span {(end_ns - clock_start) / 1e9:.0f} s: {n_frames} "
            f"frames at {rate_hz:g} Hz, over the cap of {cap} (max({limits.frames_per_message:g}"
            f" per message kept, {limits.min_cap_s:g} s)); the timestamps are implausible or "
            "the rate asked is too high",
        )


def _sample_as_of(cleaned: list[_Clean], frames_ns: np.ndarray, clock_start: int,
                  columns: dict[str, pa.Array], notes: list[str]) -> None:
    """Each topic's last sample at or before each frame, into ``columns`` (frames before a
    topic's first sample take that sample, and a note says so; gestures stay unlabelled)."""
    for c in cleaned:
        idx = np.searchsorted(c.t, frames_ns, side="right") - 1
        n_before = int(np.count_nonzero(idx < 0))
        if c.spec is GESTURE:
            labels = c.values[GESTURE_COLUMN].astype(object)
            out = np.where(idx >= 0, labels[np.maximum(idx, 0)], None)
            columns[GESTURE_COLUMN] = pa.array(out.tolist(), type=pa.string())
            continue
        if n_before:
            notes.append(
                f"{c.spec.topic(c.arm)}: first {n_before} frame(s) "
                f"({(c.t[0] - clock_start) / 1e9:.3f} s) filled backward with its first sample"
            )
        idx = np.maximum(idx, 0)
        for f in c.spec.fields:
            columns[arm_column(c.arm, f.suffix)] = pa.array(c.values[f.suffix][idx])


def _kinematic_span(cleaned: list[_Clean], notes: list[str]) -> tuple[int, int]:
    """The first and last log time of the kinematic messages. Annotations are no model
    input, so one stamped before the first pose (its label holds into the first frames) or
    after the last must not move the procedure's times, which the model's time clusters are
    measured on; such annotations are noted."""
    kinematic = [c for c in cleaned if c.spec is not GESTURE]
    start_ns = int(min(c.t[0] for c in kinematic))
    end_ns = int(max(c.t[-1] for c in kinematic))
    for c in cleaned:
        if c.spec is GESTURE:
            before = int(np.count_nonzero(c.t < start_ns))
            after = int(np.count_nonzero(c.t > end_ns))
            if before or after:
                notes.append(f"{c.spec.topic(c.arm)}: {before} annotation(s) before the first "
                             f"and {after} after the last kinematic message; the span is the "
                             "kinematics' (a label stamped earlier holds from the first frame)")
    return start_ns, end_ns


def _derive_velocity(arm: str, columns: dict[str, pa.Array], t_s: np.ndarray) -> None:
    """An arm's linear and angular velocity from its aligned poses (no measured_cv)."""
    pos = np.stack([columns[arm_column(arm, s)].to_numpy() for s in _POS_SUFFIXES], axis=1)
    q = np.stack([columns[arm_column(arm, s)].to_numpy() for s in _QUAT_SUFFIXES], axis=1)
    if t_s.size > 1:
        lin = np.gradient(pos, t_s, axis=0)
    else:
        lin = np.zeros_like(pos)
    ang = angular_velocity(q, t_s)
    for i, s in enumerate(_LIN_VEL_SUFFIXES):
        columns[arm_column(arm, s)] = pa.array(lin[:, i])
    for i, s in enumerate(_ANG_VEL_SUFFIXES):
        columns[arm_column(arm, s)] = pa.array(ang[:, i])


def _kinematics_table(columns: dict[str, pa.Array], n_frames: int) -> pa.Table:
    """The lake table: every column of ``KINEMATICS_SCHEMA``, all-null where absent."""
    arrays = []
    for fld in KINEMATICS_SCHEMA:
        col = columns.get(fld.name)
        if col is None:
            arrays.append(pa.nulls(n_frames, type=fld.type))
        else:
            arrays.append(col.cast(fld.type))
    return pa.Table.from_arrays(arrays, schema=KINEMATICS_SCHEMA)


def align_recording(recording: RecordingData, rate_hz: float = DEFAULT_RATE_HZ,
                    limits: Limits = CLOCK_ONLY) -> AlignedProcedure:
    """Resample a recording's contract topics onto one ``rate_hz`` clock.

    ``limits`` (:mod:`ingest.plausibility`): the default checks only what the clock needs
    (time outliers, the frame cap); the pipeline passes ``DEFAULT_LIMITS`` (physical limits
    too). Raises ``RecordingRejected`` with reason ``no_pose_topics`` when no ``measured_cp``
    sample survives cleaning, ``implausible_values`` / ``implausible_timestamps`` (see
    :mod:`ingest.plausibility`), and ``ValueError`` for a non-positive rate or malformed arrays.
    """
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    counters = {"nonfinite": 0, "duplicates": 0, "out_of_order": 0, "implausible": 0}
    cleaned = [_clean_topic(ta, *parsed, counters, limits) for name, ta in recording.topics.items()
               if (parsed := parse_topic(name)) is not None]
    notes: list[str] = []
    _screen_values(recording, cleaned, limits, notes)
    n_time_outliers = _drop_time_outliers(recording, cleaned, limits, notes)

    poses = [c for c in cleaned if c.spec is MEASURED_CP and c.t.size]
    if not poses:
        raise RecordingRejected(
            recording.source_uri, "no_pose_topics",
            "no usable measured_cp sample (no pose topic, or every pose sample non-finite)",
        )
    nonempty = [c for c in cleaned if c.t.size]
    start_ns, end_ns = _kinematic_span(nonempty, notes)
    clock_start = int(min(c.t[0] for c in poses))
    _check_frames(recording, nonempty, clock_start, end_ns, rate_hz, limits)
    frames_ns = _frame_clock(clock_start, end_ns, rate_hz)
    t_s = (frames_ns - clock_start) / 1e9
    columns: dict[str, pa.Array] = {
        FRAME: pa.array(np.arange(frames_ns.size, dtype=np.int32)),
        T_NS: pa.array(frames_ns),
        T_S: pa.array(t_s),
    }
    _sample_as_of(nonempty, frames_ns, clock_start, columns, notes)
    arms = sorted({c.arm for c in poses}, key=ARMS.index)
    measured_cv = {c.arm for c in nonempty if c.spec is MEASURED_CV}
    derived = [arm for arm in arms if arm not in measured_cv]
    for arm in derived:
        _derive_velocity(arm, columns, t_s)
    if derived:
        notes.append(f"velocity derived from poses for {', '.join(derived)} (no measured_cv)")
    return AlignedProcedure(
        table=_kinematics_table(columns, int(frames_ns.size)),
        n_dropped_nonfinite=counters["nonfinite"],
        n_duplicate_timestamps=counters["duplicates"],
        n_out_of_order=counters["out_of_order"],
        start_ns=start_ns,
        end_ns=end_ns,
        n_frames=int(frames_ns.size),
        rate_hz=float(rate_hz),
        arms=arms,
        derived_velocity_arms=derived,
        notes=notes,
        n_dropped_implausible=counters["implausible"],
        n_dropped_time_outliers=n_time_outliers,
    )


__all__ = [
    "AlignedProcedure",
    "align_recording",
    "angular_velocity",
    "quat_to_rotvec",
    "sign_continuous",
]
