"""Kinematics table -> feature matrix for TSC, and the per-task standardiser.

Per patient arm (PSM1, PSM2), in this order (the default groups,
:data:`DEFAULT_GROUP_SUFFIXES`, leave orientation out; it stays available for models that
use it):

* ``<arm>_x, _y, _z``: tool-tip position (m);
* ``<arm>_rx, _ry, _rz``: orientation as a rotation vector (axis * angle, rad) of the rotation
  *relative to a per-task reference orientation* ``q_ref`` (the arm's mean orientation over
  the task's procedures, :func:`orientation_reference`): ``rotvec(q_ref^-1 * q_t)``. Relative
  to the mean, the angles stay small, far from the rotation-vector wrap-around at pi, so the
  vector is continuous and Euclidean distances between orientations are meaningful (close
  to the geodesic angle). The quaternions in the lake are already sign-continuous; the
  relative quaternion is put in the ``w >= 0`` hemisphere frame by frame, which is continuous
  as long as the arm stays within 180 degrees of the reference.
  Without a reference the identity is used.
* ``<arm>_dx, _dy, _dz``: tool-tip velocity (m/s), the derivative of the position rows TSC
  sees, smoothed over :data:`VELOCITY_SMOOTHING_S` (:func:`smoothed_velocity`): the dynamics
  that the regimes over n(t) are meant to separate;
* ``<arm>_jaw`` (rad), ``<arm>_grasp`` (0/1), ``<arm>_penetration`` (m).

Position, velocity and jaw are standardised **within each procedure** first
(:data:`PER_PROCEDURE_SUFFIXES`, :func:`standardize_within`): a robot set-up moves the base
(a position offset), the workspace's scale and the jaw's opening per procedure, and the
regime model must see how these change within a procedure, not which set-up recorded it.

A feature group whose lake columns are null in any procedure of a task (arm or topic absent)
is dropped for the whole task (:func:`select_feature_columns`), so every procedure of a task
has the same columns.

**Static arms** (:func:`static_arm_exclusions`, applied by :func:`build_task_features`): an
arm that only holds something still within each procedure (e.g. the left arm keeping the
gauze in tension in circle cutting; the paper excludes it, section 5.2) has a pose that is
nearly constant within a procedure but differs between procedures, so in the state space it
separates transitions by procedure rather than by type and every cluster is pruned. Per arm,
its *spread* is the mean over the task's procedures of the median distance of the tool tip
from its median position in that procedure (robust to the brief approach/retract moves of a
holding arm). An arm whose spread is below ``STATIC_REL_FRACTION`` (15 %) of the most active
arm's, or below ``STATIC_ABS_FLOOR_M`` (5 mm), loses its pose groups (position and
orientation); its jaw/grasp/penetration are kept unless constant over the whole task. The most
active arm is never dropped. What was excluded and why is kept in
:attr:`TaskStandardizer.excluded` (so a model artifact records it and new procedures are
segmented with the same columns).

:class:`TaskStandardizer` then centres and scales each column with statistics over all of a
task's frames (scale floored so constant columns do not blow up).
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ingest import lake
from ingest.quaternions import quat_conj, quat_mul, quat_to_rotvec
from schemas import rates
from schemas.lake import FRAME, T_NS, T_S
from schemas.topics import PATIENT_ARMS, POSITION_SUFFIXES, QUATERNION_SUFFIXES, arm_column

#: The patient arms a task's features describe: the two instrument arms (PSM3, where a
#: recording has it, is not part of the feature space).
FEATURE_ARMS: tuple[str, ...] = PATIENT_ARMS[:2]
_QUAT = QUATERNION_SUFFIXES
ROTVEC_SUFFIXES: tuple[str, ...] = ("rx", "ry", "rz")
VELOCITY_SUFFIXES: tuple[str, ...] = ("dx", "dy", "dz")
# (feature suffixes, lake column suffixes that must be non-null for the group to exist)
_GROUPS: tuple[tuple[tuple[str, ...], tuple[str, ...]], ...] = (
    (POSITION_SUFFIXES, POSITION_SUFFIXES),
    (ROTVEC_SUFFIXES, _QUAT),
    (VELOCITY_SUFFIXES, POSITION_SUFFIXES),
    (("jaw",), ("jaw",)),
    (("grasp",), ("grasp",)),
    (("penetration",), ("penetration",)),
)
#: The groups a task's features are built from (:func:`select_feature_columns`). Orientation
#: is left out: on real recordings (JIGSAWS suturing and knot tying) the tool orientation
#: differs by operator and set-up far more than by sub-task, and with it the regime DP-GMM
#: separated procedures instead of motions (see the README, "Choices worth knowing").
DEFAULT_GROUP_SUFFIXES: tuple[tuple[str, ...], ...] = (
    POSITION_SUFFIXES, VELOCITY_SUFFIXES, ("jaw",), ("grasp",), ("penetration",),
)
#: Columns standardised within each procedure (its own mean and sd) before the task's
#: standardiser: position, velocity and jaw. A robot set-up (base offset, scale of the
#: workspace, how wide an operator opens the jaw) shifts these per procedure; what TSC needs
#: is how they change within one. Grasp (0/1) and penetration depth (physical) are kept as
#: they are.
PER_PROCEDURE_SUFFIXES: tuple[str, ...] = ("x", "y", "z", *VELOCITY_SUFFIXES, "jaw")
#: Gripper columns (the jaw angle; grasp where a recording has it). A grasp or a release is
#: where most gestures begin and end (on JIGSAWS suturing and knot tying the change points of
#: the two jaw columns alone match the annotated switches at F1 0.60 / 0.61, +-1 s), yet they
#: are 2 of the 14 columns: :func:`changepoint_weights` lets them count in TSC's change-point
#: cost as much as all the others together.
GRIPPER_SUFFIXES: tuple[str, ...] = ("jaw", "grasp")
#: The tool-tip velocity is the derivative of the position rows TSC sees, smoothed by a
#: centred moving average over this many seconds (surgical motions are under 2 Hz).
VELOCITY_SMOOTHING_S = 0.5
DEFAULT_MIN_SCALE = 1e-6
#: Rate (Hz) of the rows TSC works on, separate from the lake's kinematics rate: see
#: ``schemas.rates`` (why 10 Hz) and :func:`model_rows`.
DEFAULT_MODEL_RATE_HZ = rates.DEFAULT_MODEL_RATE_HZ
# Static-arm rule (see the module docstring): fraction of the most active arm's spread, and
# absolute floor (m), below which an arm's pose is excluded from a task's features.
STATIC_REL_FRACTION = 0.15
STATIC_ABS_FLOOR_M = 0.005
_META_COLUMNS = b"tsc.feature_columns"


def all_feature_columns() -> list[str]:
    """Every feature column the product knows, in canonical order."""
    return [arm_column(a, s) for a in FEATURE_ARMS for feats, _ in _GROUPS for s in feats]


def changepoint_weights(columns: Sequence[str]) -> tuple[float, ...]:
    """Per column, its weight in TSC's change-point cost
    (``TransitionStateClustering(regime_changepoint_weights=...)``): the gripper columns
    (:data:`GRIPPER_SUFFIXES`) ``sqrt(n_other / n_gripper)``, so their squared deviations
    weigh as much as those of the other columns together; every other column 1. All 1 when a
    task has no gripper column or nothing else."""
    columns = list(columns)
    gripper = [c.rsplit("_", 1)[-1] in GRIPPER_SUFFIXES for c in columns]
    n_gripper = sum(gripper)
    n_other = len(columns) - n_gripper
    if n_gripper == 0 or n_other == 0:
        return tuple(1.0 for _ in columns)
    w = float(np.sqrt(n_other / n_gripper))
    return tuple(w if g else 1.0 for g in gripper)


def _group_available(table: pa.Table, arm: str, needed: tuple[str, ...]) -> bool:
    for s in needed:
        name = arm_column(arm, s)
        if name not in table.column_names or table.column(name).null_count > 0:
            return False
    return table.num_rows > 0


def select_feature_columns(tables: Iterable[pa.Table]) -> list[str]:
    """Feature columns of the default groups (:data:`DEFAULT_GROUP_SUFFIXES`) available in
    *every* table (one per procedure of a task), in order."""
    tables = list(tables)
    if not tables:
        raise ValueError("select_feature_columns needs at least one kinematics table")
    cols: list[str] = []
    for arm in FEATURE_ARMS:
        for feats, needed in _GROUPS:
            if feats not in DEFAULT_GROUP_SUFFIXES:
                continue
            if all(_group_available(t, arm, needed) for t in tables):
                cols.extend(arm_column(arm, s) for s in feats)
    if not cols:
        raise ValueError(
            "no feature column is present in every procedure (no PSM1/PSM2 pose in common)"
        )
    return cols


def kinematics_rate_hz(table: pa.Table) -> float | None:
    """The rate of a kinematics table's clock (from the median ``t_ns`` step); None with
    fewer than two rows."""
    t = table.column(T_NS).to_numpy()
    if t.size < 2:
        return None
    step = float(np.median(np.diff(t)))
    return 1e9 / step if step > 0 else None


def model_stride(table: pa.Table, model_rate_hz: float | None) -> int:
    """Rows of ``table`` per model row: ``round(table's rate / model_rate_hz)``, at least 1.
    ``None`` (a model from before the model rate existed): 1, every row."""
    if model_rate_hz is None:
        return 1
    if not model_rate_hz > 0:
        raise ValueError(f"model rate must be > 0 Hz, got {model_rate_hz}")
    rate = kinematics_rate_hz(table)
    return 1 if rate is None else max(1, round(rate / model_rate_hz))


def model_rows(table: pa.Table, model_rate_hz: float | None) -> pa.Table:
    """The kinematics rows TSC works on: every :func:`model_stride`-th row from the first,
    each keeping its lake ``frame`` and ``t_ns`` (so results map back to the lake's rows)."""
    stride = model_stride(table, model_rate_hz)
    if stride == 1:
        return table
    return table.take(pa.array(np.arange(0, table.num_rows, stride, dtype=np.int64)))


def _positions(table: pa.Table, arm: str) -> np.ndarray:
    return np.stack(
        [table.column(arm_column(arm, s)).to_numpy(zero_copy_only=False) for s in "xyz"], axis=1
    ).astype(np.float64)


def arm_spread(table: pa.Table, arm: str) -> float:
    """Median distance (m) of ``arm``'s tool tip from its median position in one procedure."""
    p = _positions(table, arm)
    return float(np.median(np.linalg.norm(p - np.median(p, axis=0), axis=1)))


def static_arm_exclusions(
    tables: Iterable[pa.Table],
    columns: Sequence[str],
    *,
    rel_fraction: float = STATIC_REL_FRACTION,
    abs_floor_m: float = STATIC_ABS_FLOOR_M,
) -> dict[str, str]:
    """Columns of ``columns`` to exclude because their arm is static within procedures.

    Returns column -> reason (human-readable, with the measured spreads); empty when every
    arm moves. The rule is in the module docstring: spread (mean over procedures of
    :func:`arm_spread`) below ``rel_fraction`` x the most active arm's or below
    ``abs_floor_m`` drops the arm's position and orientation; its other columns are dropped
    only if constant over all frames. Only arms whose position is in ``columns`` are judged;
    the most active one is always kept.
    """
    tables = list(tables)
    columns = list(columns)
    spreads = {
        arm: float(np.mean([arm_spread(t, arm) for t in tables]))
        for arm in FEATURE_ARMS if arm_column(arm, "x") in columns
    }

    def constant(c: str) -> bool:
        v = np.concatenate([t.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
                            for t in tables])
        return v.size == 0 or np.ptp(v) == 0

    return _static_columns(spreads, columns, constant, rel_fraction, abs_floor_m)


def _static_columns(spreads: Mapping[str, float], columns: Sequence[str],
                    constant: Any, rel_fraction: float, abs_floor_m: float) -> dict[str, str]:
    """The rule of :func:`static_arm_exclusions` on the arms' mean spreads; ``constant(c)``:
    whether column ``c`` is constant over the task."""
    if len(spreads) < 2:
        return {}
    top_arm = max(spreads, key=lambda a: spreads[a])
    top = spreads[top_arm]
    out: dict[str, str] = {}
    for arm, spread in spreads.items():
        if arm == top_arm or not (spread < rel_fraction * top or spread < abs_floor_m):
            continue
        why = (f"{arm} static within procedures: tool-tip spread {spread * 1000:.2f} mm vs "
               f"{top_arm} {top * 1000:.2f} mm (threshold: < {rel_fraction:.0%} of the most "
               f"active arm or < {abs_floor_m * 1000:g} mm)")
        pose = {arm_column(arm, s)
                for s in ("x", "y", "z", *ROTVEC_SUFFIXES, *VELOCITY_SUFFIXES)}
        for c in columns:
            if c in pose:
                out[c] = why + "; pose excluded"
            elif c.startswith(arm.lower() + "_") and constant(c):
                out[c] = why + "; constant over the task"
    return out


def _quats(table: pa.Table, arm: str) -> np.ndarray:
    return np.stack(
        [table.column(arm_column(arm, s)).to_numpy(zero_copy_only=False) for s in _QUAT], axis=1
    ).astype(np.float64)


def orientation_reference(tables: Iterable[pa.Table]) -> dict[str, list[float]]:
    """Per arm, the mean orientation (xyzw unit quaternion) over all frames of ``tables``.

    The mean is the principal eigenvector of sum(q q^T) (Markley et al. 2007): sign-free, so
    ``q`` and ``-q`` count as the same rotation. Arms without poses are left out.
    """
    ref: dict[str, list[float]] = {}
    tables = list(tables)
    for arm in FEATURE_ARMS:
        m = np.zeros((4, 4))
        for t in tables:
            if not _group_available(t, arm, _QUAT):
                continue
            q = _quats(t, arm)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            m += q.T @ q
        if not m.any():
            continue
        _, vecs = np.linalg.eigh(m)
        mean = vecs[:, -1]
        if mean[3] < 0:
            mean = -mean
        ref[arm] = [float(v) for v in mean]
    return ref


def _rotvec(kinematics: pa.Table, arm: str,
            reference: Mapping[str, Sequence[float]] | None) -> np.ndarray:
    """(T, 3) rotation vector of ``arm``'s orientation relative to ``reference[arm]``."""
    if not _group_available(kinematics, arm, _QUAT):
        raise ValueError(f"feature {arm.lower()}_rx: {arm} orientation is missing (null)")
    q = _quats(kinematics, arm)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if reference is not None and arm in reference:
        r = np.asarray(reference[arm], dtype=np.float64)
        q = quat_mul(quat_conj(r / np.linalg.norm(r))[None, :], q)
    q *= np.where(q[:, 3:4] < 0, -1.0, 1.0)
    return quat_to_rotvec(q)


def smoothed_velocity(position: np.ndarray, t_s: np.ndarray,
                      smoothing_s: float = VELOCITY_SMOOTHING_S) -> np.ndarray:
    """(T, 3) tool-tip velocity (m/s): a centred moving average of ``position`` over
    ``smoothing_s`` seconds (edges padded with the end values), then central differences
    against ``t_s``. Zeros with fewer than two rows."""
    n = position.shape[0]
    if n < 2:
        return np.zeros_like(position)
    period = float(np.median(np.diff(t_s))) or 1.0
    k = max(1, int(round(smoothing_s / period)) | 1)  # odd: centred
    padded = np.pad(position, ((k // 2, k // 2), (0, 0)), mode="edge")
    c = np.cumsum(np.vstack([np.zeros((1, 3)), padded]), axis=0)
    smooth = (c[k:] - c[:-k]) / k
    t = np.asarray(t_s, dtype=np.float64)
    if np.any(np.diff(t) <= 0):  # a clock that does not advance: unit steps
        t = np.arange(n, dtype=np.float64) * period
    return np.gradient(smooth, t, axis=0)


def _arm_and_suffix(name: str) -> tuple[str, str]:
    arm = next(a for a in FEATURE_ARMS if name.startswith(a.lower() + "_"))
    return arm, name[len(arm) + 1:]


def standardize_within(x: np.ndarray, columns: Sequence[str], per_procedure: Sequence[str],
                       min_scale: float = DEFAULT_MIN_SCALE) -> np.ndarray:
    """``x`` with the columns named in ``per_procedure`` centred and scaled by their own mean
    and sd (sd floored at ``min_scale``): one procedure on its own scale."""
    within = set(per_procedure)
    cols = [j for j, c in enumerate(columns) if c in within]
    if cols and x.shape[0]:
        sub = x[:, cols]
        x[:, cols] = (sub - sub.mean(axis=0)) / np.maximum(sub.std(axis=0), min_scale)
    return x


def procedure_features(
    kinematics: pa.Table,
    columns: Sequence[str] | None = None,
    reference: Mapping[str, Sequence[float]] | None = None,
    per_procedure: Sequence[str] = (),
) -> tuple[np.ndarray, list[str]]:
    """Feature matrix ``X (T, d)`` float64 of one procedure and its column names.

    ``columns``: the task's columns (:func:`select_feature_columns`); default, those of the
    default groups available in this table. ``reference``: arm -> xyzw quaternion the
    orientation is taken relative to (:func:`orientation_reference`); default identity.
    ``per_procedure``: columns then standardised within this procedure
    (:func:`standardize_within`). A requested column that is null in this table raises
    ``ValueError`` naming it.
    """
    if columns is None:
        columns = select_feature_columns([kinematics])
    columns = list(columns)
    known = set(all_feature_columns())
    unknown = [c for c in columns if c not in known]
    if unknown:
        raise ValueError(f"unknown feature columns {unknown}; known: {sorted(known)}")
    n = kinematics.num_rows
    out = np.empty((n, len(columns)), dtype=np.float64)
    derived: dict[tuple[str, str], np.ndarray] = {}
    for j, name in enumerate(columns):
        arm, suffix = _arm_and_suffix(name)
        if suffix in ROTVEC_SUFFIXES or suffix in VELOCITY_SUFFIXES:
            group = ROTVEC_SUFFIXES if suffix in ROTVEC_SUFFIXES else VELOCITY_SUFFIXES
            if (arm, group[0]) not in derived:
                if group is ROTVEC_SUFFIXES:
                    derived[arm, group[0]] = _rotvec(kinematics, arm, reference)
                else:
                    _require(kinematics, arm, POSITION_SUFFIXES, name)
                    derived[arm, group[0]] = smoothed_velocity(
                        _positions(kinematics, arm), kinematics.column(T_S).to_numpy())
            out[:, j] = derived[arm, group[0]][:, group.index(suffix)]
            continue
        _require(kinematics, arm, (suffix,), name)
        out[:, j] = kinematics.column(name).to_numpy(zero_copy_only=False).astype(np.float64)
    return standardize_within(out, columns, per_procedure), columns


def _require(kinematics: pa.Table, arm: str, suffixes: Sequence[str], feature: str) -> None:
    for s in suffixes:
        col = kinematics.column(arm_column(arm, s))
        if col.null_count:
            raise ValueError(f"feature {feature}: {col.null_count} of {kinematics.num_rows} "
                             f"frames of {arm_column(arm, s)} are null")


def per_procedure_columns(columns: Sequence[str]) -> list[str]:
    """The columns of ``columns`` standardised within each procedure
    (:data:`PER_PROCEDURE_SUFFIXES`)."""
    return [c for c in columns if _arm_and_suffix(c)[1] in PER_PROCEDURE_SUFFIXES]


@dataclass
class TaskStandardizer:
    """Per-column centring and scaling fitted on all procedures of one task (JSON-able)."""

    columns: list[str]
    mean: np.ndarray
    scale: np.ndarray
    min_scale: float = DEFAULT_MIN_SCALE
    reference: dict[str, list[float]] = field(default_factory=dict)
    # column -> why it was left out of the task's features (e.g. a static arm's pose)
    excluded: dict[str, str] = field(default_factory=dict)
    # columns standardised within each procedure first (empty in models from before that)
    per_procedure: list[str] = field(default_factory=list)

    @classmethod
    def fit(
        cls,
        matrices: Sequence[np.ndarray],
        columns: Sequence[str],
        *,
        min_scale: float = DEFAULT_MIN_SCALE,
        reference: Mapping[str, Sequence[float]] | None = None,
        excluded: Mapping[str, str] | None = None,
        per_procedure: Sequence[str] = (),
    ) -> TaskStandardizer:
        """Mean and standard deviation over every frame of ``matrices``, scale >= min_scale."""
        columns = list(columns)
        mats = [np.asarray(m, dtype=np.float64) for m in matrices]
        if not mats or sum(m.shape[0] for m in mats) == 0:
            raise ValueError("TaskStandardizer.fit needs at least one non-empty matrix")
        for i, m in enumerate(mats):
            if m.ndim != 2 or m.shape[1] != len(columns):
                raise ValueError(f"matrix {i} has shape {m.shape}, expected (T, {len(columns)})")
            if not np.isfinite(m).all():
                raise ValueError(f"matrix {i} has non-finite values")
        allx = np.concatenate(mats, axis=0)
        mean = allx.mean(axis=0)
        scale = np.maximum(allx.std(axis=0), min_scale)
        ref = {k: [float(v) for v in q] for k, q in (reference or {}).items()}
        return cls(columns, mean, scale, float(min_scale), ref,
                   {str(k): str(v) for k, v in (excluded or {}).items()},
                   [str(c) for c in per_procedure])

    def transform(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != len(self.columns):
            raise ValueError(f"expected (T, {len(self.columns)}) features, got {x.shape}")
        return (x - self.mean) / self.scale

    def inverse_transform(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z, dtype=np.float64) * self.scale + self.mean

    def features(self, kinematics: pa.Table) -> np.ndarray:
        """Standardised features of one procedure (e.g. a new one, with the task's model)."""
        x, _ = procedure_features(kinematics, self.columns, self.reference or None,
                                  self.per_procedure)
        return self.transform(x)

    def to_dict(self) -> dict[str, Any]:
        return {
            "columns": list(self.columns),
            "mean": [float(v) for v in self.mean],
            "scale": [float(v) for v in self.scale],
            "min_scale": self.min_scale,
            "reference": {k: list(v) for k, v in self.reference.items()},
            "excluded": dict(self.excluded),
            "per_procedure": list(self.per_procedure),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TaskStandardizer:
        try:
            columns = [str(c) for c in d["columns"]]
            mean = np.asarray(d["mean"], dtype=np.float64)
            scale = np.asarray(d["scale"], dtype=np.float64)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"not a TaskStandardizer dict: {exc!r}") from exc
        if mean.shape != (len(columns),) or scale.shape != (len(columns),):
            raise ValueError("TaskStandardizer dict: mean/scale length differs from columns")
        if not (np.isfinite(scale).all() and (scale > 0).all()):
            raise ValueError("TaskStandardizer dict: scale must be finite and > 0")
        ref = {str(k): [float(x) for x in v] for k, v in dict(d.get("reference", {})).items()}
        excluded = {str(k): str(v) for k, v in dict(d.get("excluded", {})).items()}
        per_procedure = [str(c) for c in d.get("per_procedure", [])]
        if not set(per_procedure) <= set(columns):
            raise ValueError("TaskStandardizer dict: per_procedure names unknown columns")
        return cls(columns, mean, scale, float(d.get("min_scale", DEFAULT_MIN_SCALE)), ref,
                   excluded, per_procedure)


def build_task_features(
    tables: Mapping[str, pa.Table], *, min_scale: float = DEFAULT_MIN_SCALE
) -> tuple[dict[str, np.ndarray], TaskStandardizer]:
    """All of one task's procedures -> standardised feature matrices and the fitted scaler.

    ``tables``: procedure_id -> kinematics. Columns are those of the default groups common to
    every procedure, minus those of a static arm (:func:`static_arm_exclusions`, recorded in
    the scaler's ``excluded``); position, velocity and jaw are standardised within each
    procedure first (:data:`PER_PROCEDURE_SUFFIXES`), then every column over the task.
    """
    if not tables:
        raise ValueError("build_task_features needs at least one procedure")
    available = select_feature_columns(tables.values())
    excluded = static_arm_exclusions(tables.values(), available)
    columns = [c for c in available if c not in excluded]
    with_orientation = list(tables.values()) if any(
        _arm_and_suffix(c)[1] in ROTVEC_SUFFIXES for c in columns) else []
    reference = {a: q for a, q in orientation_reference(with_orientation).items()
                 if arm_column(a, "rx") in columns}
    within = per_procedure_columns(columns)
    raw = {pid: procedure_features(t, columns, reference, within)[0]
           for pid, t in tables.items()}
    scaler = TaskStandardizer.fit(list(raw.values()), columns, min_scale=min_scale,
                                  reference=reference, excluded=excluded, per_procedure=within)
    return {pid: scaler.transform(x) for pid, x in raw.items()}, scaler


@dataclass
class FeatureFrame:
    """One procedure's stored features."""

    X: np.ndarray  # (T, d) float64
    columns: list[str]
    t_ns: np.ndarray  # (T,) int64
    t_s: np.ndarray  # (T,) float64
    frame: np.ndarray  # (T,) int32


def write_features(
    data_root: str | os.PathLike,
    task: str,
    procedure_id: str,
    X: np.ndarray,
    columns: Sequence[str],
    t_ns: np.ndarray,
    t_s: np.ndarray,
    frame: np.ndarray | None = None,
) -> Path:
    """Store one procedure's feature matrix atomically under ``lake/features/``.

    ``frame``: each row's lake kinematics frame (default ``0..T-1``, every lake row)."""
    x = np.asarray(X, dtype=np.float64)
    columns = list(columns)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    t_s = np.asarray(t_s, dtype=np.float64)
    frames = (np.arange(x.shape[0], dtype=np.int32) if frame is None
              else np.asarray(frame, dtype=np.int32))
    if frames.shape != (x.shape[0],):
        raise ValueError(f"{task}/{procedure_id}: frame {frames.shape} does not match X's "
                         f"{x.shape[0]} rows")
    if x.ndim != 2 or x.shape[1] != len(columns):
        raise ValueError(f"{task}/{procedure_id}: X has shape {x.shape}, "
                         f"expected (T, {len(columns)}) for columns {columns}")
    if t_ns.shape != (x.shape[0],) or t_s.shape != (x.shape[0],):
        raise ValueError(f"{task}/{procedure_id}: t_ns {t_ns.shape} / t_s {t_s.shape} do not "
                         f"match X's {x.shape[0]} rows")
    clash = {FRAME, T_NS, T_S} & set(columns)
    if clash or len(set(columns)) != len(columns):
        raise ValueError(f"{task}/{procedure_id}: bad feature column names {columns}")
    arrays = [pa.array(frames), pa.array(t_ns), pa.array(t_s)]
    arrays += [pa.array(x[:, j]) for j in range(x.shape[1])]
    table = pa.Table.from_arrays(arrays, names=[FRAME, T_NS, T_S, *columns])
    table = table.replace_schema_metadata({_META_COLUMNS: json.dumps(columns).encode()})
    path = lake.features_path(data_root, task, procedure_id)
    return lake.write_partition_table(path, table, task, procedure_id,
                                      within=lake.lake_root(data_root))


def read_features(data_root: str | os.PathLike, task: str, procedure_id: str) -> FeatureFrame:
    """One procedure's stored features; ``FileNotFoundError`` naming the path if absent."""
    path = lake.features_path(data_root, task, procedure_id)
    if not path.is_file():
        raise FileNotFoundError(
            f"no features for task={task!r} procedure_id={procedure_id!r} (expected {path})")
    table = lake.read_file(path)
    meta = table.schema.metadata or {}
    if _META_COLUMNS in meta:
        columns = json.loads(meta[_META_COLUMNS])
    else:
        columns = [c for c in table.column_names if c not in (FRAME, T_NS, T_S)]
    x = np.stack([table.column(c).to_numpy() for c in columns], axis=1) if columns else (
        np.empty((table.num_rows, 0)))
    return FeatureFrame(
        X=x.astype(np.float64),
        columns=list(columns),
        t_ns=table.column(T_NS).to_numpy(),
        t_s=table.column(T_S).to_numpy(),
        frame=table.column(FRAME).to_numpy(),
    )


# ------------------------------------------------------------ one procedure at a time
#: A task's features can be built from per-procedure parts (:func:`procedure_part`) when no
#: default column depends on the whole task beyond the static-arm rule (orientation does: it
#: is relative to the task's mean orientation).
STREAMABLE = ROTVEC_SUFFIXES not in DEFAULT_GROUP_SUFFIXES


@dataclass
class ProcedurePart:
    """What one procedure contributes to its task's features, from its kinematics alone (so
    a task is built one procedure at a time and a part can be cached): the features of every
    default column this procedure has (position, velocity, jaw standardised within it), its
    clock, and what the task's choices need (arm spreads, value ranges)."""

    columns: list[str]
    X: np.ndarray
    t_ns: np.ndarray
    t_s: np.ndarray
    frame: np.ndarray
    spreads: dict[str, float]  # arm -> arm_spread, arms with a position
    ranges: dict[str, list[float]]  # arm column (not pose) -> [min, max] of its values


def procedure_part(kinematics: pa.Table) -> ProcedurePart:
    """The :class:`ProcedurePart` of one procedure's (model-rate) kinematics."""
    try:
        cols = select_feature_columns([kinematics])
    except ValueError:  # no pose at all: the task-level choice raises as before
        cols = []
    x = procedure_features(kinematics, cols, None, per_procedure_columns(cols))[0] if cols \
        else np.empty((kinematics.num_rows, 0))
    pose_like = {"x", "y", "z", *ROTVEC_SUFFIXES, *VELOCITY_SUFFIXES}
    ranges = {}
    for c in cols:
        if _arm_and_suffix(c)[1] not in pose_like:
            v = kinematics.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
            ranges[c] = [float(v.min()), float(v.max())] if v.size else [0.0, 0.0]
    spreads = {a: arm_spread(kinematics, a) for a in FEATURE_ARMS
               if arm_column(a, "x") in cols}
    frame = kinematics.column(FRAME).to_numpy() if FRAME in kinematics.column_names else (
        np.arange(kinematics.num_rows, dtype=np.int32))
    return ProcedurePart(cols, x, kinematics.column(T_NS).to_numpy(),
                         kinematics.column(T_S).to_numpy(), frame, spreads, ranges)


def lacking_shared_columns(parts: Mapping[str, ProcedurePart]) -> dict[str, str]:
    """Why each procedure lacking a feature column at least half of its task's procedures
    have is left out (procedure_id -> reason); the others then share every such column, and
    :func:`task_from_parts` takes the columns they all have. A recording of other arms only
    (a master's pose, PSM3), or one whose arm starts late, then costs its own procedure, not
    its task's fit or every other procedure's columns."""
    n = len(parts)
    have = {c: sum(c in p.columns for p in parts.values()) for c in all_feature_columns()}
    keep = [c for c, k in have.items() if k and 2 * k >= n]
    lacking: dict[str, str] = {}
    for pid, p in parts.items():
        if not p.columns:
            lacking[pid] = (f"no complete {' or '.join(FEATURE_ARMS)} tool-tip pose (the "
                            "features are built from these patient-side arms)")
        elif missing := [c for c in keep if c not in p.columns]:
            arms = sorted({_arm_and_suffix(c)[0] for c in missing})
            shown = ", ".join(missing[:4]) + (", ..." if len(missing) > 4 else "")
            lacking[pid] = (f"lacks {len(missing)} feature columns of {', '.join(arms)} "
                            f"({shown}) that {min(have[c] for c in missing)} of the task's "
                            f"{n} procedures have")
    return lacking


def task_from_parts(parts: Mapping[str, ProcedurePart], *,
                    min_scale: float = DEFAULT_MIN_SCALE) -> TaskStandardizer:
    """The task's standardiser from its procedures' parts: the same columns, exclusions and
    statistics as :func:`build_task_features` on their kinematics (which holds every table
    at once); ``part_matrix`` then gives each procedure's standardised features."""
    if not parts:
        raise ValueError("task_from_parts needs at least one procedure")
    if not STREAMABLE:
        raise ValueError("the default features depend on the whole task: build_task_features")
    plist = list(parts.values())
    available = [c for c in all_feature_columns() if all(c in p.columns for p in plist)]
    if not available:
        raise ValueError(
            "no feature column is present in every procedure (no PSM1/PSM2 pose in common)")
    spreads = {a: float(np.mean([p.spreads[a] for p in plist]))
               for a in FEATURE_ARMS if arm_column(a, "x") in available}

    def constant(c: str) -> bool:
        return max(p.ranges[c][1] for p in plist) == min(p.ranges[c][0] for p in plist)

    excluded = _static_columns(spreads, available, constant, STATIC_REL_FRACTION,
                               STATIC_ABS_FLOOR_M)
    columns = [c for c in available if c not in excluded]
    within = per_procedure_columns(columns)
    return TaskStandardizer.fit([_select(p, columns) for p in plist], columns,
                                min_scale=min_scale, reference={}, excluded=excluded,
                                per_procedure=within)


def _select(part: ProcedurePart, columns: Sequence[str]) -> np.ndarray:
    # C order, as procedure_features returns it: the task's statistics then sum in the same
    # order and the standardiser is bit-identical to build_task_features'.
    return np.ascontiguousarray(part.X[:, [part.columns.index(c) for c in columns]])


def part_matrix(part: ProcedurePart, scaler: TaskStandardizer) -> np.ndarray:
    """One procedure's standardised features (the task's columns) from its part."""
    return scaler.transform(_select(part, scaler.columns))


def part_to_bytes(part: ProcedurePart | None, key: str, unusable: str | None) -> bytes:
    """An .npz of ``part`` (None: an unusable procedure), with ``key`` (what it was made from)."""
    import io

    meta = {"key": key, "unusable": unusable}
    arrays: dict[str, np.ndarray] = {}
    if part is not None:
        meta |= {"columns": part.columns, "spreads": part.spreads, "ranges": part.ranges}
        arrays = {"X": part.X, "t_ns": part.t_ns, "t_s": part.t_s, "frame": part.frame}
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(meta)), **arrays)
    return buf.getvalue()


def part_from_bytes(data: bytes, key: str) -> tuple[ProcedurePart | None, str | None] | None:
    """``(part, unusable reason)`` stored by :func:`part_to_bytes` under ``key``; None when
    the bytes are unreadable or were made from something else."""
    import io

    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as f:
            meta = json.loads(str(f["meta"]))
            if meta.get("key") != key:
                return None
            if "columns" not in meta:
                return None, meta["unusable"]
            part = ProcedurePart(list(meta["columns"]), f["X"], f["t_ns"], f["t_s"],
                                 f["frame"], dict(meta["spreads"]), dict(meta["ranges"]))
            return part, meta["unusable"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
