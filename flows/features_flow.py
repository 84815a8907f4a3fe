"""Features flow: lake kinematics -> per-procedure feature matrices, standardised per task.

One Prefect task per surgical task (the standardiser is fitted on all of that task's
procedures, so a task is the unit of work). TSC works at the model rate
(``model_rate_hz``, default :data:`flows.defaults.MODEL_RATE_HZ`), not the lake's:
every ``round(lake rate / model rate)``-th kinematics row is kept (:func:`ingest.features
.model_rows`), each with its lake ``frame`` and ``t_ns``. Output:
``lake/features/task=<t>/procedure_id=<id>/features.parquet`` per procedure; the fitted
:class:`ingest.features.TaskStandardizer` is returned for the model artifact (new procedures
are later put on the same scale with it).

A procedure whose kinematics cannot be used (:func:`ingest.usability.unusable_reason`:
non-finite or impossible values, too few rows; :func:`ingest.features.lacking_shared_columns`: it
lacks feature columns most of its task's procedures have) is left out of its task's features
and fit, with its reason in :attr:`TaskFeatures.excluded`; the task goes on with the others.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from prefect import flow, task
from prefect.futures import as_completed

from flows.artifacts import code_version
from flows.defaults import MODEL_RATE_HZ
from flows.summary import progress
from ingest import features as F
from ingest import lake
from ingest.atomic import atomic_write_bytes
from ingest.hash_cache import file_identity
from ingest.usability import unusable_reason


@dataclass
class TaskFeatures:
    task: str
    procedure_ids: list[str]  # the usable ones, to fit on
    standardizer: F.TaskStandardizer | None  # None when no procedure was usable
    excluded: dict[str, str] = field(default_factory=dict)  # procedure_id -> why left out


PART_FILE = "part.npz"  # beside each procedure's features.parquet


def _part_code() -> str:
    """The code a part depends on (its cache key holds this version)."""
    return code_version("ingest.features", "ingest.usability", "schemas")


class _LakeFileLost(Exception):
    """A procedure's lake file is missing or cannot be read as Parquet (``cause``)."""

    def __init__(self, cause: Exception) -> None:
        super().__init__(str(cause))
        self.cause = cause


def _procedure_part(data_root: str, task_name: str, pid: str, model_rate_hz: float,
                    code: str) -> tuple[F.ProcedurePart | None, str | None]:
    """``(part, None)`` or ``(None, why unusable)`` of one procedure, from its cached part
    when its kinematics file (``ingest.hash_cache.file_identity``), the model rate and the
    code are unchanged (a night with 1 % new procedures computes 1 % of the parts), else
    from the lake; :class:`_LakeFileLost` when its lake file is missing or damaged."""
    try:
        st = lake.kinematics_path(data_root, task_name, pid).stat()
    except FileNotFoundError as exc:
        raise _LakeFileLost(exc) from exc
    key = json.dumps([*file_identity(st), float(model_rate_hz), code])
    path = lake.features_path(data_root, task_name, pid).with_name(PART_FILE)
    if path.is_file():
        hit = F.part_from_bytes(path.read_bytes(), key)
        if hit is not None:
            return hit
    try:
        kinematics = lake.read_kinematics(data_root, task_name, pid)
    except (FileNotFoundError, ValueError) as exc:  # gone, or damaged (other I/O: retried)
        raise _LakeFileLost(exc) from exc
    table = F.model_rows(kinematics, model_rate_hz)
    why = unusable_reason(table)
    part = None if why else F.procedure_part(table)
    atomic_write_bytes(path, F.part_to_bytes(part, key, why), within=lake.lake_root(data_root))
    return part, why


def _lost_lake_file(data_root: str, task: str, pid: str, exc: Exception) -> str:
    """Why a procedure whose lake file is missing or damaged is left out of this fit; a
    damaged file is set aside (``ingest.lake.set_aside``), so the next run given its
    recording finds it missing and writes it again."""
    if isinstance(exc, FileNotFoundError):
        return "its lake file is missing; a run given its recording writes it again"
    moved = lake.set_aside(lake.kinematics_path(data_root, task, pid))
    return (f"its lake file is damaged ({exc}); moved to {moved}, and a run given its "
            "recording writes it again")


@task(name="build-task-features", task_run_name="features {task_name}")
def build_task_features(data_root: str, task_name: str, procedure_ids: list[str],
                        model_rate_hz: float = MODEL_RATE_HZ) -> TaskFeatures:
    """Build and standardise the task's features from the lake's kinematics (the model-rate
    rows), one procedure at a time (:class:`ingest.features.ProcedurePart`: no kinematics
    table is held beyond its own procedure's), and write them to the lake."""
    if not procedure_ids:
        raise ValueError(f"task {task_name!r}: no procedures to build features for")
    parts: dict[str, F.ProcedurePart] = {}
    excluded: dict[str, str] = {}
    code = _part_code()
    for pid in procedure_ids:
        try:
            part, why = _procedure_part(data_root, task_name, pid, model_rate_hz, code)
        except _LakeFileLost as lost:  # this procedure is left out, not the whole task
            part, why = None, _lost_lake_file(data_root, task_name, pid, lost.cause)
        if why:
            excluded[pid] = why
        else:
            parts[pid] = part
    for pid, why in F.lacking_shared_columns(parts).items():
        excluded[pid] = why
        del parts[pid]
    if not parts:
        return TaskFeatures(task_name, [], None, excluded)
    scaler = F.task_from_parts(parts)
    for pid, part in parts.items():
        F.write_features(data_root, task_name, pid, F.part_matrix(part, scaler), scaler.columns,
                         part.t_ns, part.t_s, frame=part.frame)
    return TaskFeatures(task_name, list(parts), scaler, excluded)


@dataclass
class FeaturesReport:
    built: dict[str, TaskFeatures]
    failed: dict[str, str]  # task -> what went wrong (that task is not retrained)


@flow(name="tsc-features")
def features_flow(data_root: str, procedures: dict[str, list[str]],
                  model_rate_hz: float = MODEL_RATE_HZ) -> FeaturesReport:
    """Build the features of every task in ``procedures`` (task -> its procedure ids) at
    ``model_rate_hz``. A task that fails is reported, the others go on."""
    futures = {
        build_task_features.submit(data_root, t, sorted(pids), model_rate_hz): t
        for t, pids in sorted(procedures.items())
    }
    report = FeaturesReport({}, {})
    for fut in as_completed(list(futures)):
        t = futures[fut]
        try:
            tf = fut.result()
        except Exception as exc:
            report.failed[t] = f"features: {type(exc).__name__}: {exc}"
            progress(f"features: {t}: FAILED ({exc})")
            continue
        report.built[t] = tf
        for pid, why in sorted(tf.excluded.items()):
            progress(f"features: {t}: {pid} excluded from training ({why})")
        if tf.standardizer is not None:
            progress(f"features: {t} ({len(tf.procedure_ids)} procedures, "
                     f"{len(tf.standardizer.columns)} columns)")
    return report
