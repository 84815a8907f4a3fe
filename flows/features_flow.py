"""Features flow: lake kinematics -> per-procedure feature matrices, standardised per task.

One Prefect task per surgical task (the standardiser is fitted on all of that task's
procedures, so a task is the unit of work). TSC works at the model rate
(``model_rate_hz``, default :data:`ingest.features.DEFAULT_MODEL_RATE_HZ`), not the lake's:
every ``round(lake rate / model rate)``-th kinematics row is kept (:func:`ingest.features
.model_rows`), each with its lake ``frame`` and ``t_ns``. Output:
``lake/features/task=<t>/procedure_id=<id>/features.parquet`` per procedure; the fitted
:class:`ingest.features.TaskStandardizer` is returned for the model artifact (new procedures
are later put on the same scale with it).

A procedure whose kinematics cannot be used (:func:`ingest.usability.unusable_reason`:
non-finite or impossible values, too few rows) is left out of its task's features and fit, with
its reason in :attr:`TaskFeatures.excluded`; the task goes on with the others.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from prefect import flow, task
from prefect.futures import as_completed

from flows.summary import progress
from ingest import features as F
from ingest import lake
from ingest.usability import unusable_reason
from schemas.lake import FRAME, T_NS, T_S


@dataclass
class TaskFeatures:
    task: str
    procedure_ids: list[str]  # the usable ones, to fit on
    standardizer: F.TaskStandardizer | None  # None when no procedure was usable
    excluded: dict[str, str] = field(default_factory=dict)  # procedure_id -> why left out


@task(name="build-task-features", task_run_name="features {task_name}")
def build_task_features(data_root: str, task_name: str, procedure_ids: list[str],
                        model_rate_hz: float = F.DEFAULT_MODEL_RATE_HZ) -> TaskFeatures:
    """Read the task's kinematics, keep the model-rate rows, build and standardise the
    features, write them to the lake."""
    if not procedure_ids:
        raise ValueError(f"task {task_name!r}: no procedures to build features for")
    tables = {pid: F.model_rows(lake.read_kinematics(data_root, task_name, pid), model_rate_hz)
              for pid in procedure_ids}
    excluded = {pid: why for pid, t in tables.items() if (why := unusable_reason(t))}
    tables = {pid: t for pid, t in tables.items() if pid not in excluded}
    if not tables:
        return TaskFeatures(task_name, [], None, excluded)
    matrices, scaler = F.build_task_features(tables)
    for pid in tables:
        kin = tables[pid]
        F.write_features(data_root, task_name, pid, matrices[pid], scaler.columns,
                         kin.column(T_NS).to_numpy(), kin.column(T_S).to_numpy(),
                         frame=kin.column(FRAME).to_numpy())
    return TaskFeatures(task_name, list(tables), scaler, excluded)


@dataclass
class FeaturesReport:
    built: dict[str, TaskFeatures]
    failed: dict[str, str]  # task -> what went wrong (that task is not retrained)


@flow(name="tsc-features")
def features_flow(data_root: str, procedures: dict[str, list[str]],
                  model_rate_hz: float = F.DEFAULT_MODEL_RATE_HZ) -> FeaturesReport:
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
