"""After a retrain, refit each newly published model with other random states and store each
kept cluster's stability, as ``tsc-pipeline stability`` does (``run --stability-refits N``;
off by default: it costs N fits of every retrained task). The run holds the data root's run
lock already, so the assessment reads the features without taking it again."""

from __future__ import annotations

from prefect import task

import warehouse
from flows.summary import TaskStability, other_model, progress, step_failure
from reports.stability import StabilityError, assess_stability

#: What a failed assessment may raise (stated as data, as ``flows.evaluation``'s): stale or
#: unreadable features, a busy or missing warehouse, a DuckDB error. Each is reported in the
#: summary; the model stays published.
_STABILITY_FAILURES: tuple[type[BaseException], ...] = (
    StabilityError, warehouse.WarehouseBusy, warehouse.DatabaseError, OSError, ValueError,
)


@task(name="assess-stability", task_run_name="stability {task_name}")
def assess_model_stability(data_root: str, task_name: str, model_id: str,
                           refits: int) -> TaskStability:
    """Assess ``task_name``'s current model (``model_id``, just published) with ``refits``
    refits and store the ``cluster_stability`` rows. A failure is returned, not raised."""
    result = TaskStability(task_name, model_id, n_refits=refits)
    try:
        a = assess_stability(data_root, task_name, refits=refits, hold_run_lock=False)
    except _STABILITY_FAILURES as exc:
        result.error = step_failure("stability", task_name, exc)
        return result
    result.error = other_model(a.model_id, model_id)
    if result.error:
        return result
    result.n_clusters = len(a.clusters)
    result.mean_stability = a.mean_stability
    result.mean_cohesion = a.mean_cohesion
    result.least_stable = [(c.cluster_id, c.stability) for c in a.least_stable()]
    progress(f"stability: {task_name}: {len(a.clusters)} kept clusters, {refits} refits in "
             f"{a.seconds:.1f} s")
    return result
