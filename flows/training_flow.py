"""Training flow (one flow run per surgical task): fit TSC on every procedure of the task,
write the model artifact atomically, convert it to warehouse rows, publish in one transaction.

Parameters (CLI ``--rho`` / ``--delta``):

- ``rho`` (default 0.5; the paper's 80 % is the estimator's own default): regimes and
  transition clusters must hold transitions of at least this fraction of the task's
  procedures, else their transitions are pruned. Real recordings are less consistent than the
  paper's: on JIGSAWS suturing and knot tying, when rho was chosen, 0.8 kept 7 and 3 clusters
  and boundary F1 0.37 / 0.48 at +-1 s, 0.5 kept 16 and 7 and 0.56 / 0.61 (README, "Choices
  worth knowing").
- ``delta``: loop compaction. Two repetitions of the same regime transition are compacted into
  one when the DTW-aligned mean squared L2 distance between the segments that follow them is
  <= delta. Features are standardised per task (each column has unit variance over the task),
  so delta is in those units: per frame, summed over the feature columns. The default
  (:data:`DEFAULT_DELTA`) compacts a retry at the same point but not the next throw.

The fit task's cache key is the model parameters (which carry the version of the TSC and
feature code, :data:`MODEL_CODE`) plus the sorted sha256s of the task's procedures (content,
not paths): rerunning after a crash between training and publishing reuses the fit. The key
also holds the data root's id (``flows.artifacts.data_root_id``) so a fit never leaks into
another data root. Model ids are derived from the same parameters and content, so publishing
is idempotent, and a model file and its warehouse rows always come from the same code.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from prefect import flow, task

import warehouse
from flows.artifacts import (
    ModelRows,
    ProcedureClock,
    code_version,
    content_key,
    data_root_id,
    model_file_problem,
    model_id_for,
    model_path,
    model_to_rows,
    save_model_atomic,
)
from flows.defaults import DEFAULT_DELTA, DEFAULT_RHO, MIN_SEGMENT_S, MODEL_RATE_HZ
from flows.summary import TaskTraining, progress
from ingest import features as F
from ingest.paths import safe_component
from warehouse.reads import model_row
from warehouse.sql import pause_for_tests

DEFAULT_RANDOM_STATE = 0
# Test hook: seconds to sleep inside the fit task after fitting, before the artifact is written
# (tests SIGKILL the process there).
TEST_SLEEP_ENV = "TSC_TEST_SLEEP_IN_TRAINING"


#: The code a model depends on (digested into ``code_version``).
MODEL_CODE: tuple[str, ...] = ("tsc", "ingest.features", "ingest.usability", "flows.artifacts")


#: The product's regime model on recordings (the estimator's own defaults are the paper's,
#: which ``benchmarks/paper_synthetic.py`` reproduces): regime labels constant between the
#: change points of n(t) (``tsc.changepoints``), the grippers weighted in that search
#: (:func:`_estimator`, ``ingest.features.changepoint_weights``), and no merge of components
#: by their dynamics. On JIGSAWS suturing / knot tying the change points raised the precision
#: of the candidate transitions from 0.33 to 0.47 at +-1 s, and the gripper weight (with this
#: penalty, 1.5) boundary F1 from 0.55 / 0.63 to 0.60 / 0.64; the merge changed nothing there
#: (0.56 / 0.61 with it, 0.55 / 0.63 without) but, on change-point segments, chained every
#: component of the simulated circle cutting into one regime. Pruned regimes are relabelled
#: (``regime_pruning``), not absorbed: a procedure whose operator or set-up has regimes of its
#: own is described by the shared ones instead of losing its transitions (README, "Choices
#: worth knowing"). The shortest regime segment is a duration (``MIN_SEGMENT_S``), turned
#: into ``min_segment_frames`` at the model rate by :func:`model_params`.
PRODUCT_TSC_PARAMS: dict[str, Any] = {
    "regime_changepoint_penalty": 1.5,
    "regime_merge_tol": None,
    "regime_pruning": "relabel",
    "repeat_split": "order",
    "repeat_clock": "aligned",
}


#: Parameters whose change makes a run refit a task even without new procedures: every one the
#: pipeline passes to TSC (the lake rate is fixed at ingest, so it is recorded but not
#: compared). ``code_version``: an upgrade of the TSC or feature code refits, under a new model
#: id (the old model stays in history).
REFIT_PARAM_KEYS: tuple[str, ...] = (
    "rho", "delta", "random_state", "model_rate_hz", "min_segment_frames", "transient_frames",
    *PRODUCT_TSC_PARAMS, "code_version",
)


def model_params(rho: float = DEFAULT_RHO, delta: float = DEFAULT_DELTA,
                 random_state: int = DEFAULT_RANDOM_STATE, **extra: Any) -> dict[str, Any]:
    """The TSC parameters recorded with a model (keying its id and cache), with the version
    of the code that fits it: the same data, parameters and code give the same model id, so
    a model file and its warehouse rows always come from the same code."""
    model_rate = float(extra.get("model_rate_hz") or MODEL_RATE_HZ)
    min_segment = max(1, round(MIN_SEGMENT_S * model_rate))
    # Two kept transitions at the shortest segment apart are one change (tsc.transients).
    return {"rho": float(rho), "delta": float(delta), "random_state": int(random_state),
            "min_segment_frames": min_segment, "transient_frames": min_segment,
            **PRODUCT_TSC_PARAMS, "code_version": code_version(*MODEL_CODE), **extra}


@dataclass
class FittedTask:
    """What the fit task returns (and caches): the rows to publish and the artifact path."""

    task: str
    model_id: str
    path: str
    rows: ModelRows
    procedure_ids: list[str]


def _fit_cache_key(context: Any, params: dict[str, Any]) -> str:
    shas = [p["source_sha256"] for p in params["procedures"]]
    # The data root's id keeps fits (and their artifact files) from leaking between roots; the
    # code version (in the model parameters) keeps a fit from outliving the code that made it.
    # Prefect stores the cached result in a file named by this key: the task name (from a
    # recording) goes through the one sanitiser like every other path component.
    task = safe_component(params["task_name"], "task")
    return f"fit-{params['data_id']}-{task}-{content_key(params['params'], shas)}"


def _estimator(params: dict[str, Any], columns: list[str]) -> Any:
    """TSC with the estimator's own parameters from ``params`` (the others, e.g. the
    kinematics rate, are provenance recorded with the model) and the change-point weights of
    the task's feature ``columns`` (a function of the columns and the feature code, which the
    model id already carries)."""
    from tsc import TransitionStateClustering

    known = TransitionStateClustering().get_params()
    chosen = {k: v for k, v in params.items() if k in known}
    if chosen.get("regime_changepoint_penalty") is not None:
        chosen.setdefault("regime_changepoint_weights", F.changepoint_weights(columns))
    return TransitionStateClustering(**chosen)


@task(name="fit-tsc", cache_key_fn=_fit_cache_key, task_run_name="fit {task_name}")
def fit_task_model(
    data_root: str,
    data_id: str,
    task_name: str,
    procedures: list[dict[str, Any]],
    params: dict[str, Any],
    standardizer: F.TaskStandardizer,
) -> FittedTask:
    """Fit TSC on the task's stored features; write ``models/<task>/<model_id>.npz``."""
    procedures = sorted(procedures, key=lambda p: p["procedure_id"])
    procedure_ids = [p["procedure_id"] for p in procedures]
    demos, clocks = [], []
    for p in procedures:
        ff = F.read_features(data_root, task_name, p["procedure_id"])
        demos.append(ff.X)
        clocks.append(ProcedureClock(p["procedure_id"], int(p["start_ns"]), int(p["end_ns"]),
                                     ff.t_ns, ff.frame, p["n_frames"]))
    shas = [p["source_sha256"] for p in procedures]
    model_id = model_id_for(task_name, params, shas)
    est = _estimator(params, standardizer.columns)
    est.fit(demos, times=[c.times_s() for c in clocks])
    pause_for_tests(TEST_SLEEP_ENV, f"fitted {task_name}")
    rows = model_to_rows(est, model_id=model_id, task=task_name, params=params, clocks=clocks)
    path = save_model_atomic(model_path(data_root, task_name, model_id), {
        "model": est, "standardizer": standardizer.to_dict(), "task": task_name,
        "model_id": model_id, "params": params,
        "procedure_ids": procedure_ids, "source_sha256s": shas,
    }, within=data_root)
    return FittedTask(task_name, model_id, str(path), rows, procedure_ids)


@flow(name="tsc-train")
def training_flow(
    data_root: str,
    task_name: str,
    procedures: list[dict[str, Any]],
    params: dict[str, Any],
    standardizer: F.TaskStandardizer,
    excluded: dict[str, str] | None = None,
) -> TaskTraining:
    """Fit, store and publish the model of one task; ``procedures`` are its ``procedures``
    rows (``procedure_id``, ``source_sha256``, ``start_ns``, ``end_ns``). ``excluded``: the
    task's procedures left out (id -> why), recorded under the model (role ``excluded``)."""
    progress(f"train: {task_name} on {len(procedures)} procedures")
    data_id = data_root_id(data_root)
    fitted = fit_task_model(data_root, data_id, task_name, procedures, params, standardizer)
    if model_file_problem(data_root, task_name, fitted.model_id) is not None:
        # A cached fit whose artifact was deleted or damaged since: refit (rewriting the
        # file) rather than publish, or keep, a model without a usable file.
        fitted = fit_task_model.with_options(refresh_cache=True)(
            data_root, data_id, task_name, procedures, params, standardizer)
    rows = fitted.rows
    with warehouse.writer(data_root) as con:
        current = warehouse.current_model(con, task_name)
        published = not (current and current["model_id"] == fitted.model_id)
        if published:
            if model_row(con, fitted.model_id) is not None:
                # The same procedures and parameters as an older model (content-keyed id):
                # its rows are stored already; make it current again.
                warehouse.make_model_current(con, fitted.model_id)
            else:
                warehouse.publish_model(con, rows.model, rows.clusters, rows.transitions,
                                        rows.segments, fitted.procedure_ids)
        if excluded:
            warehouse.record_exclusions(con, excluded, fitted.model_id)
    n_clusters = int(rows.model["n_transition_clusters"])
    empty_reason = rows.model.get("empty_reason")
    progress(f"train: {task_name}: {n_clusters} clusters, model {fitted.model_id}"
             + ("" if published else " (already current)")
             + (f"; FLAGGED: {empty_reason}" if empty_reason else ""))
    previous = str(current["model_id"]) if current and published else None
    return TaskTraining(task_name, fitted.model_id, len(procedures), n_clusters, published,
                        empty_reason, int(rows.model.get("n_procedures_without_transitions") or 0),
                        previous)
