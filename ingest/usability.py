"""Can one procedure's kinematics go into its task's fit? The check next to the features code.

A procedure already in the lake can hold values no robot produces (an older ingest let
positions of 5.8e272 m and 2.4e13 m through), non-finite samples, or almost no rows (a file
cut in its first second). One such procedure must not break its task's standardiser, mean
orientation and DP-GMMs (before this check the features step failed with ``LinAlgError:
Eigenvalues did not converge`` and the task was never retrained again). The features flow
calls :func:`unusable_reason` on each procedure's model-rate rows; a procedure with a reason
is left out of that night's fit, the reason is noted in ``procedure_details`` and shown in the
run summary, and the task is fitted on the others.

The limits (``ingest.plausibility.ABSURD_ABOVE``, beside the ingest's own) are far outside
any real workspace (the ingest keeps positions within a few metres), so genuine data never
trips them: they catch what is impossible, not what is unusual.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from ingest.features import FEATURE_ARMS
from ingest.plausibility import ABSURD_ABOVE, QUAT_NORM_RANGE
from schemas.topics import QUATERNION_SUFFIXES, arm_column

#: Fewest model-rate rows (1 s at the default 10 Hz) a procedure needs to be segmented.
MIN_MODEL_ROWS = 10
_QUAT = QUATERNION_SUFFIXES


def _values(table: pa.Table, name: str) -> np.ndarray | None:
    """The non-null values of a column as float64, or None when the column is absent."""
    if name not in table.column_names:
        return None
    return pc.drop_null(table.column(name)).to_numpy(zero_copy_only=False).astype(np.float64)


def _column_problem(name: str, v: np.ndarray, limit: float, unit: str) -> str | None:
    bad = ~np.isfinite(v)
    if bad.any():
        return f"{name}: {int(bad.sum())} non-finite values"
    top = float(np.max(np.abs(v))) if v.size else 0.0
    if top > limit:
        return f"{name} reaches {top:.3g} {unit} (impossible above {limit:g} {unit})"
    return None


def _quaternion_problem(table: pa.Table, arm: str) -> str | None:
    cols = [arm_column(arm, s) for s in _QUAT]
    if not all(c in table.column_names for c in cols):
        return None
    q = np.stack([table.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
                  for c in cols], axis=1)
    q = q[~np.isnan(q).all(axis=1)]  # rows where the arm's pose is absent (null)
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.linalg.norm(q, axis=1)
    lo, hi = QUAT_NORM_RANGE
    bad = ~(np.isfinite(norm) & (norm >= lo) & (norm <= hi))
    if bad.any():
        return (f"{arm} orientation: {int(bad.sum())} quaternions are not rotations "
                f"(norm outside {lo:g}..{hi:g})")
    return None


def unusable_reason(kinematics: pa.Table, *, min_rows: int = MIN_MODEL_ROWS) -> str | None:
    """Why one procedure's kinematics (the model-rate rows the features are built from)
    cannot go into its task's fit, or None when they can. Looks at every lake column a
    feature is made of: too few rows, non-finite or physically impossible values."""
    n = kinematics.num_rows
    if n < min_rows:
        return f"only {n} rows at the model rate (at least {min_rows} needed)"
    problems = []
    for arm in FEATURE_ARMS:
        for suffix, (limit, unit) in ABSURD_ABOVE.items():
            name = arm_column(arm, suffix)
            v = _values(kinematics, name)
            if v is not None and (p := _column_problem(name, v, limit, unit)):
                problems.append(p)
        if p := _quaternion_problem(kinematics, arm):
            problems.append(p)
    return "; ".join(problems) or None
