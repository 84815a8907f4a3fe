"""After a retrain, score each newly published model against its task's annotated procedures
and store the evaluation, as ``tsc-pipeline evaluate`` does: a nightly run then says at once
whether the new model finds the annotated gesture switches better or worse than the one it
replaced, and ``model_history`` / ``switches_found`` fill without anyone running
``evaluate``. Recordings ingested without annotation are never read for it."""

from __future__ import annotations

from prefect import task

import warehouse
from flows.summary import TaskEvaluation, other_model, progress, step_failure
from reports.evaluate import EvaluationError, NoAnnotationsError, evaluate_task
from warehouse import reads

#: What a failed evaluation may raise (stated as data, as ``ingest.reader``'s damage errors):
#: inconsistent labels, a busy or missing warehouse, an unreadable lake file, a DuckDB error.
#: Each is reported in the summary; the model stays published.
_EVALUATION_FAILURES: tuple[type[BaseException], ...] = (
    EvaluationError, warehouse.WarehouseBusy, warehouse.DatabaseError, OSError, ValueError,
)


def _defined(v: float) -> float | None:
    return None if v != v else float(v)  # NaN (undefined) -> None


@task(name="evaluate-model", task_run_name="evaluate {task_name}")
def evaluate_model(data_root: str, task_name: str, model_id: str,
                   previous_model_id: str | None,
                   max_procedures: int | None = None) -> TaskEvaluation | None:
    """Evaluate ``task_name``'s current model (``model_id``, just published) on at most
    ``max_procedures`` of its annotated procedures (a stable sample,
    ``reports.evaluate.scored_sample``; None: all) and store the ``evaluations`` /
    ``evaluation_switches`` rows; None when no procedure is annotated. A failure is
    returned, not raised: the model is published and good without its score."""
    result = TaskEvaluation(task_name, model_id, previous_model_id=previous_model_id)
    try:
        if previous_model_id:
            with warehouse.reader(data_root) as con:
                prev = reads.latest_evaluation(con, previous_model_id)
            result.previous_boundary_f1 = None if prev is None else prev["boundary_f1"]
        ev = evaluate_task(data_root, task_name, max_procedures=max_procedures)
    except NoAnnotationsError:
        progress(f"evaluate: {task_name}: no annotated procedure, not evaluated")
        return None
    except _EVALUATION_FAILURES as exc:
        result.error = step_failure("evaluate", task_name, exc)
        return result
    result.error = other_model(ev.model_id, model_id)
    if result.error:
        return result
    result.n_procedures = ev.n_procedures
    result.n_annotated = ev.n_annotated_procedures
    result.boundary_f1 = _defined(ev.boundary_f1)
    result.tolerance_s = ev.boundary_tolerance_s
    result.tsc_surgeme, result.surgeme_tsc = ev.tsc_surgeme, ev.surgeme_tsc
    result.unreadable = dict(ev.unreadable)
    progress(f"evaluate: {task_name}: boundary F1 {ev.boundary_f1:.2f} on {ev.n_procedures} "
             f"of {ev.n_annotated_procedures} annotated procedures")
    return result
