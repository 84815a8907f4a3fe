"""The nightly flow: ingest -> features -> retrain the tasks that received new procedures.

:func:`run_pipeline` is what ``tsc-pipeline run`` calls; :func:`serve_nightly` what
``tsc-pipeline serve`` calls (a Prefect deployment on a cron schedule, which needs a real
Prefect server: ``prefect server start`` + ``PREFECT_API_URL``).

One run per data root at a time (``warehouse.run_lock``). The task runner is threads by
default; with ``runner="dask"`` and no address a temporary ``distributed.LocalCluster`` is
started once for the whole run and every sub-flow's ``DaskTaskRunner`` connects to it.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from prefect import flow

import warehouse
from flows.artifacts import MODELS_DIR, model_file_problem
from flows.config import PipelineConfig
from flows.defaults import DEFAULT_DELTA, DEFAULT_RHO, EVALUATE_MAX_PROCEDURES
from flows.evaluation import evaluate_model
from flows.features_flow import FeaturesReport, features_flow
from flows.ingest_flow import ingest_flow
from flows.runners import DEFAULT_RUNNER, default_runner_workers, make_task_runner
from flows.stability import assess_model_stability
from flows.summary import RunSummary, progress
from flows.training_flow import REFIT_PARAM_KEYS, model_params, training_flow
from ingest.atomic import sweep_stale_temps
from schemas.lake import LAKE_DIR
from warehouse.reads import current_model_ids, model_before, unevaluated_current_models


@contextlib.contextmanager
def task_runners(
    runner: str, dask_address: str | None, workers: int | None
) -> Iterator[Callable[[], Any]]:
    """Yield a factory of fresh task runners (one per sub-flow run) of the chosen kind."""
    if runner == "dask" and not dask_address:
        from distributed import LocalCluster

        n = workers or default_runner_workers()
        # Worker processes (the ingest and feature work holds the GIL), one thread each.
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                          dashboard_address=None, silence_logs=logging.ERROR) as cluster:
            progress(f"dask: local cluster {cluster.scheduler_address} with {n} workers")
            yield lambda: make_task_runner("dask", cluster.scheduler_address)
        return
    make_task_runner(runner, dask_address, workers)  # validate the choice before any work
    yield lambda: make_task_runner(runner, dask_address, workers)


@flow(name="tsc-nightly")
def nightly_flow(
    paths: list[str],
    data_root: str,
    task: str | None = None,
    rho: float = DEFAULT_RHO,
    delta: float = DEFAULT_DELTA,
    ingest_only: bool = False,
    rate_hz: float | None = None,
    runner: str = DEFAULT_RUNNER,
    dask_address: str | None = None,
    workers: int | None = None,
    model_rate_hz: float | None = None,
    retry_rejected: bool = False,
    evaluate: bool = True,
    evaluate_max: int | None = EVALUATE_MAX_PROCEDURES,
    stability_refits: int = 0,
) -> RunSummary:
    """Ingest ``paths`` into ``data_root`` (kinematics at ``rate_hz``, default 30 Hz); unless
    ``ingest_only``, rebuild the features of (at ``model_rate_hz``, default 10 Hz) and retrain
    every task that has procedures its current model was not trained on, and (``evaluate``)
    score each newly published model against its task's annotated procedures (at most
    ``evaluate_max`` of them, a stable sample; None: all), and (``stability_refits``) refit
    each newly published model that many times with other random states to store how stable
    its kept clusters are. Files
    rejected before are skipped unless ``retry_rejected``.

    The parameters are :class:`~flows.config.PipelineConfig`'s fields, flat, as a deployment
    of ``tsc-pipeline serve`` stores them; they are validated once, into that config."""
    config = PipelineConfig(
        data_root=data_root, task=task, rho=rho, delta=delta, ingest_only=ingest_only,
        rate_hz=rate_hz, runner=runner, dask_address=dask_address, workers=workers,
        model_rate_hz=model_rate_hz, retry_rejected=retry_rejected, evaluate=evaluate,
        evaluate_max=evaluate_max, stability_refits=stability_refits,
    )
    return _nightly(paths, config)


def _nightly(paths: list[str], config: PipelineConfig) -> RunSummary:
    summary = RunSummary()
    data_root = config.data_root
    with warehouse.run_lock(data_root), \
            task_runners(config.runner, config.dask_address, config.workers) as new_runner:
        summary.swept = _sweep(data_root)
        rep = ingest_flow.with_options(task_runner=new_runner())(
            paths, data_root, config.task, config.rate_hz, config.retry_rejected,
            orphans_before=time.time())
        summary.record_ingest(rep)
        if config.ingest_only:
            return summary.finish()
        # The lake and model rates shape the features: part of the model's identity and cache
        # key; `segment` takes the same rows of a new procedure with params["model_rate_hz"].
        params = model_params(rho=config.rho, delta=config.delta, rate_hz=config.lake_rate,
                              model_rate_hz=config.model_rate)
        tasks, procedures, summary.model_files_refitted = _tasks_to_retrain(data_root, params)
        if tasks:
            feats = features_flow.with_options(task_runner=new_runner())(
                data_root, {t: [p["procedure_id"] for p in ps] for t, ps in procedures.items()},
                config.model_rate)
            summary.failed_tasks.update(feats.failed)
            _train(summary, feats, procedures, params, data_root, new_runner)
        else:
            progress("train: no task received new procedures; nothing to retrain")
        if config.evaluate:  # also on a night with nothing to train: what was left unscored
            _evaluate(summary, data_root, config.evaluate_max)
        if config.stability_refits:
            summary.assessed += [
                assess_model_stability(data_root, t.task, t.model_id, config.stability_refits)
                for t in summary.published]
    return summary.finish()


def _sweep(data_root: str) -> list[str]:
    """The temporary files a killed run left in the lake and the models (under the run lock:
    no writer of ours is midway through one), deleted."""
    removed = [str(p) for sub in (LAKE_DIR, MODELS_DIR)
               for p in sweep_stale_temps(Path(data_root) / sub)]
    if removed:
        progress(f"removed {len(removed)} temporary file(s) an interrupted run left")
    return removed


def _tasks_to_retrain(
    data_root: str, params: dict[str, Any]
) -> tuple[list[str], dict[str, list[dict]], dict[str, str]]:
    """Tasks with new procedures, fitted with other parameters or whose current model's file
    is unusable; their procedures; and those files' problems (task -> why)."""
    with warehouse.writer(data_root) as con:
        new = warehouse.tasks_with_new_procedures(con)
        # A task whose current model was fitted with other TSC parameters is refitted
        # too (the lake rate is not compared: it is fixed when a recording is ingested).
        changed = warehouse.tasks_with_other_params(con, params, REFIT_PARAM_KEYS)
        current = current_model_ids(con)
    # A current model whose file was lost or damaged is fitted again (the same procedures
    # and parameters: the same model, its file rewritten), not left to fail every `segment`.
    broken = {t: why for t, m in current.items()
              if (why := model_file_problem(data_root, t, m)) is not None}
    tasks = sorted(set(new) | set(changed) | set(broken))
    procedures: dict[str, list[dict]] = {}
    if tasks:  # a night with nothing to train opens no second writer session
        with warehouse.writer(data_root) as con:
            procedures = {t: warehouse.procedures_for_task(con, t) for t in tasks}
        only_changed = sorted(set(changed) - set(new))
        progress(f"train: tasks to retrain: {', '.join(tasks)}"
                 + (f" (parameters changed: {', '.join(only_changed)})" if only_changed else ""))
    for t, why in sorted(broken.items()):
        progress(f"train: {t}: the current model's file is unusable, fitting it again: {why}")
    return tasks, procedures, broken


def _train(summary: RunSummary, feats: FeaturesReport, procedures: dict[str, list[dict]],
           params: dict[str, Any], data_root: str, new_runner: Callable[[], Any]) -> None:
    """Train every task whose features were built, on its usable procedures; note the
    procedures left out (``ingest.usability``) in the warehouse and the summary."""
    excluded = {pid: why for tf in feats.built.values() for pid, why in tf.excluded.items()}
    if excluded:
        summary.excluded.update(excluded)
        with warehouse.writer(data_root) as con:
            warehouse.record_exclusions(con, excluded)
    trainable = sorted(t for t, tf in feats.built.items() if tf.procedure_ids)
    for t in sorted(set(feats.built) - set(trainable)):
        summary.not_retrained[t] = "no usable procedure (every one excluded from training)"
        progress(f"train: {t}: not retrained, no usable procedure")
    for i, t in enumerate(trainable, 1):
        tf = feats.built[t]
        usable = set(tf.procedure_ids)
        progress(f"train: task {i}/{len(trainable)}: {t}")
        try:
            summary.trained.append(
                training_flow.with_options(task_runner=new_runner())(
                    data_root, t, [p for p in procedures[t] if p["procedure_id"] in usable],
                    params, tf.standardizer, tf.excluded))
        except Exception as exc:  # one task's failure does not stop the others
            summary.failed_tasks[t] = f"training: {type(exc).__name__}: {exc}"
            progress(f"train: {t}: FAILED ({exc})")


def _evaluate(summary: RunSummary, data_root: str, max_procedures: int | None) -> None:
    """Score every model this run published (on at most ``max_procedures`` annotated
    procedures each), and every other current model with annotated procedures that was
    never scored (a run killed after publishing it); a task without annotations is left
    out."""
    todo = [(t.task, t.model_id, t.previous_model_id) for t in summary.published]
    scored = {task for task, _, _ in todo}
    with warehouse.reader(data_root) as con:
        todo += [(task, model_id, model_before(con, model_id))
                 for task, model_id in unevaluated_current_models(con).items()
                 if task not in scored]
    for task, model_id, previous in todo:
        result = evaluate_model(data_root, task, model_id, previous, max_procedures)
        if result is not None:
            summary.evaluated.append(result)


def run_configured(paths: list[str], config: PipelineConfig) -> RunSummary:
    """Run :func:`nightly_flow` (``tsc-pipeline run``) and return its summary; raises the flow's
    exception when the run itself failed."""
    return nightly_flow(paths=list(paths), **config.flow_parameters())


def run_pipeline(paths: list[str], data_root: str, **options: Any) -> RunSummary:
    """:func:`run_configured` with the options given as :class:`PipelineConfig`'s fields
    (``rho=``, ``ingest_only=``...); an unknown option is a TypeError, one out of range a
    ``flows.config.ConfigError``, before anything runs."""
    return run_configured(paths, PipelineConfig(data_root=str(data_root), **options))


def serve_nightly(paths: list[str], cron: str, name: str, config: PipelineConfig) -> None:
    """Serve :func:`nightly_flow` as a deployment on ``cron`` (blocks; needs PREFECT_API_URL)."""
    nightly_flow.serve(name=name, cron=cron,
                       parameters={"paths": list(paths), **config.flow_parameters()})
