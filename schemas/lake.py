"""Layouts of the Parquet lake under ``<data>/lake/``.

``kinematics/task=<task>/procedure_id=<id>/kinematics.parquet``: one row per frame of the
procedure's common clock. Partition columns (task, procedure_id) live in the path only, as
hive partitioning expects. Every arm's columns exist in every file; an arm or topic the
recording lacks is all-null.
"""

from __future__ import annotations

import pyarrow as pa

from schemas import rates
from schemas.topics import ARM_TOPICS, ARMS, GESTURE, arm_column

LAKE_DIR = "lake"
KINEMATICS_DIR = "kinematics"
FEATURES_DIR = "features"
KINEMATICS_FILE = "kinematics.parquet"
FEATURES_FILE = "features.parquet"
PARTITION_COLUMNS: tuple[str, ...] = ("task", "procedure_id")

FRAME = "frame"
T_NS = "t_ns"  # log time of the frame, ns since the epoch
T_S = "t_s"  # seconds from the procedure's first frame
GESTURE_COLUMN = GESTURE.fields[0].suffix

DEFAULT_RATE_HZ = rates.DEFAULT_RATE_HZ  # the lake's clock (``schemas.rates``)

_BOOL_SUFFIXES = {"grasp"}


def _arm_fields() -> list[pa.Field]:
    out = []
    for arm in ARMS:
        for spec in ARM_TOPICS:
            for f in spec.fields:
                typ = pa.bool_() if f.suffix in _BOOL_SUFFIXES else pa.float64()
                out.append(pa.field(arm_column(arm, f.suffix), typ, nullable=True))
    return out


KINEMATICS_SCHEMA = pa.schema(
    [
        pa.field(FRAME, pa.int32(), nullable=False),
        pa.field(T_NS, pa.int64(), nullable=False),
        pa.field(T_S, pa.float64(), nullable=False),
        *_arm_fields(),
        pa.field(GESTURE_COLUMN, pa.string(), nullable=True),
    ]
)
