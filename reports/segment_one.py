"""``tsc-pipeline segment FILE.mcap``: segment one new recording with its task's current model.

The recording is ingested if it is not yet in the warehouse (``ingest.pipeline.ingest_file``,
rows recorded as a run would), its kinematics are taken at the model's rate (the rows the
features step keeps in training, :func:`ingest.features.model_rows` with the model's
``params["model_rate_hz"]``), its features are standardised with the *model's* standardiser
and the fitted estimator's ``segment`` is applied without retraining. Its transitions and
segments are stored under the current model (``warehouse.add_procedure_segmentation``, role
``applied``), so the procedure still counts as new and the next nightly run retrains on it and
replaces them with the refitted model's. A recording the current model was fitted on is shown
with the fit's own rows, never re-applied: applying a model to one of its own procedures can
differ from the fit (the fit prunes by support across procedures), and rewriting those rows
would change the published model's figures.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import warehouse
from flows.artifacts import (
    ProcedureClock,
    load_model,
    model_path,
    procedure_segments,
    slot_ranks,
    transition_row,
)
from ingest import lake, pipeline
from ingest.features import TaskStandardizer, model_rows
from schemas.lake import DEFAULT_RATE_HZ, FRAME, T_NS
from schemas.warehouse import TRANSITIONS
from tsc.types import KEPT
from warehouse import reads


class SegmentError(Exception):
    """The recording cannot be segmented (rejected, no model, unusable artifact...)."""


@dataclass
class SegmentResult:
    """What ``segment`` did to one recording."""

    source: str
    procedure_id: str
    task: str
    model_id: str
    ingest_status: str  # ok | salvaged | already ingested
    transitions: list[dict[str, Any]] = field(default_factory=list)
    segments: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    # cluster id -> (region, visit rank) of the model's slots (flows.artifacts.slot_ranks)
    slots: dict[int, tuple[int, int]] = field(default_factory=dict)
    # cluster id -> (annotated procedures where it holds one switch, those it appears in),
    # from the model's latest evaluation (``evaluation_clusters``); empty when never evaluated
    agreement: dict[int, tuple[int, int]] = field(default_factory=dict)
    # cluster id -> its stability from the model's latest ``tsc-pipeline stability``
    # (``cluster_stability``); empty when never assessed
    stability: dict[int, float] = field(default_factory=dict)
    # True: the model was fitted on this procedure, and these are the fit's own rows
    fitted: bool = False


def artifact_parts(artifact: Mapping[str, Any], where: str) -> tuple[Any, TaskStandardizer]:
    """The fitted estimator and the task standardiser of a model artifact dict."""
    model = artifact.get("model")
    if model is None or not hasattr(model, "segment"):
        raise SegmentError(f"{where}: artifact has no fitted estimator with .segment()")
    raw = None
    for key in ("standardizer", "scaler", "standardiser"):
        if artifact.get(key) is not None:
            raw = artifact[key]
            break
    if raw is None:
        raise SegmentError(f"{where}: artifact has no feature standardiser")
    if isinstance(raw, TaskStandardizer):
        return model, raw
    try:
        return model, TaskStandardizer.from_dict(raw)
    except (ValueError, TypeError) as exc:
        raise SegmentError(f"{where}: bad feature standardiser: {exc}") from exc


def artifact_model_rate_hz(artifact: Mapping[str, Any]) -> float | None:
    """The model rate the artifact's features were built at (``params["model_rate_hz"]``);
    None for a model trained on every lake row (before the model rate existed)."""
    rate = dict(artifact.get("params") or {}).get("model_rate_hz")
    return None if rate is None else float(rate)


def segmentation_rows(
    segmentation: Any, *, model_id: str, task: str, clock: ProcedureClock
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``transitions`` and ``segments`` rows of one ``Segmentation`` on ``clock``'s rows."""
    transitions: list[dict[str, Any]] = []
    kept: list[tuple[int, int | None]] = []
    for ts in segmentation.transition_states:
        try:
            row = transition_row(ts, model_id=model_id, clock=clock)
        except ValueError as exc:
            raise SegmentError(str(exc)) from exc
        transitions.append({c: row[c] for c in TRANSITIONS.column_names})
        if ts.status == KEPT:
            kept.append((int(ts.frame), row["cluster_id"]))
    return transitions, procedure_segments(model_id, task, clock, kept)


def _ingest(path: Path, data_root: Path, con: Any, task: str | None,
            rate_hz: float, notes: list[str]) -> tuple[dict[str, Any], str]:
    sha = pipeline.file_sha256(path)
    row = reads.procedure_by_sha256(con, sha)
    if row is not None:
        return row, "already ingested"
    known_shas, known_procs = warehouse.known_sources(con)
    outcome = pipeline.ingest_file(path, data_root, known_sha256s=known_shas,
                                   known_procedures=known_procs, default_task=task,
                                   rate_hz=rate_hz)
    notes.extend(outcome.notes)
    if outcome.status == "rejected":
        warehouse.record_rejection(con, outcome.rejection_row)
        raise SegmentError(f"{path}: rejected ({outcome.reason}): {outcome.message}")
    if outcome.status == "skipped":
        row = reads.procedure_row(con, str(outcome.procedure_id))
        if row is None:
            raise SegmentError(f"{path}: skipped by ingest ({outcome.message}) but not found "
                               "in the procedures table")
        return row, "already ingested"
    warehouse.record_procedure(con, outcome.procedure_row, outcome.details_row)
    return dict(outcome.procedure_row), outcome.status


def segment_recording(
    path: str | os.PathLike[str],
    data_root: str | os.PathLike[str],
    *,
    task: str | None = None,
    rate_hz: float = DEFAULT_RATE_HZ,
    wait_s: float = 30.0,
) -> SegmentResult:
    """Ingest ``path`` if needed, segment it with its task's current model, store the result.

    Holds the data root's run lock (a nightly run and a ``segment`` never interleave).
    Raises :class:`SegmentError` naming the file or the task when it cannot be done.
    """
    path, data_root = Path(path), Path(data_root)
    if not path.is_file():
        raise SegmentError(f"{path}: no such recording")
    try:  # a mistyped --data must not become a new, empty data root
        warehouse.require_warehouse(data_root)
    except warehouse.WarehouseMissing as exc:
        raise SegmentError(str(exc)) from None
    notes: list[str] = []
    with warehouse.run_lock(data_root, wait_s=wait_s), warehouse.writer(data_root) as con:
        proc, status = _ingest(path, data_root, con, task, rate_hz, notes)
        pid, ptask = str(proc["procedure_id"]), str(proc["task"])
        model = warehouse.current_model(con, ptask)
        if model is None:
            raise SegmentError(f"{path}: task {ptask!r} has no current model yet (the "
                               "recording is ingested: the next `tsc-pipeline run` trains one "
                               "on it and the task's other recordings)")
        model_id = str(model["model_id"])
        estimator, scaler, rate = _current_artifact(data_root, ptask, model_id)
        fitted = pid in warehouse.model_procedure_ids(con, model_id)
        if fitted:  # its rows are the fit's: shown as published, never rewritten
            transitions = reads.model_transitions(con, model_id, pid)
            segments = reads.model_segments(con, model_id, pid)
        else:
            transitions, segments = _apply(estimator, scaler, rate, data_root, path, proc,
                                           model_id)
            warehouse.add_procedure_segmentation(con, model_id, pid, transitions, segments)
        agreement = {int(r["cluster_id"]): (int(r["n_one_switch"]), int(r["n_procedures"]))
                     for r in reads.latest_evaluation_clusters(con, model_id)}
        stability = {int(r["cluster_id"]): float(r["stability"])
                     for r in reads.latest_cluster_stability(con, model_id)}
    return SegmentResult(str(path), pid, ptask, model_id, status, transitions, segments, notes,
                         slot_ranks(estimator.clusters_), agreement, stability, fitted)


def _current_artifact(data_root: Path, task: str,
                      model_id: str) -> tuple[Any, TaskStandardizer, float | None]:
    """The current model's estimator, standardiser and model rate, from its file."""
    apath = model_path(data_root, task, model_id)
    try:
        artifact = load_model(apath, model_id=model_id)
    except (FileNotFoundError, ValueError) as exc:
        raise SegmentError(f"model {model_id}: {exc}") from exc
    estimator, scaler = artifact_parts(artifact, str(apath))
    return estimator, scaler, artifact_model_rate_hz(artifact)


def _apply(estimator: Any, scaler: TaskStandardizer, model_rate_hz: float | None,
           data_root: Path, path: Path, proc: Mapping[str, Any],
           model_id: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The model's segmentation of one procedure it was not fitted on, as warehouse rows."""
    pid, task = str(proc["procedure_id"]), str(proc["task"])
    kin = model_rows(lake.read_kinematics(data_root, task, pid), model_rate_hz)
    try:
        x = scaler.features(kin)
    except ValueError as exc:
        raise SegmentError(f"{path}: features do not match model {model_id} "
                           f"(columns {scaler.columns}): {exc}") from exc
    clock = ProcedureClock(
        pid, int(proc["start_ns"]), int(proc["end_ns"]),
        t_ns=kin.column(T_NS).to_numpy(), frames=kin.column(FRAME).to_numpy(),
        n_frames=proc["n_frames"],
    )
    seg = estimator.segment(x, times=clock.times_s())
    return segmentation_rows(seg, model_id=model_id, task=task, clock=clock)


def format_segmentation(result: SegmentResult) -> str:
    """The result as text: the procedure, its transitions, its segments."""
    lines = [
        f"{result.source}: procedure {result.procedure_id} (task {result.task}, "
        f"{result.ingest_status})",
        (f"fitted by current model {result.model_id}: its segmentation as the fit published "
         "it (nothing rewritten)") if result.fitted else
        (f"segmented with current model {result.model_id} (no retraining; the next run "
         "retrains on it)"),
    ]
    lines += [f"note: {n}" for n in result.notes]
    n_kept = sum(t["status"] == KEPT for t in result.transitions)
    lines.append(f"\ntransitions: {len(result.transitions)} found, {n_kept} kept")
    if result.agreement:
        lines.append("  (in [ ]: of the annotated procedures the model was evaluated on with a "
                     "transition of that cluster, those where it holds one gesture switch)")
    if result.stability:
        lines.append("  (stability: of that cluster's transitions, the share refits of the model "
                     "with other random states keep again; `tsc-pipeline stability`)")
    lines.append(f"  {'t_s':>8}  {'frame':>6}  {'status':<9}  cluster")
    for t in result.transitions:
        c = "" if t["cluster_id"] is None else str(t["cluster_id"])
        if t["cluster_id"] in result.slots:
            region, rank = result.slots[t["cluster_id"]]
            c += f" (visit {rank} of region {region})"
        if t["cluster_id"] in result.agreement:
            one, n = result.agreement[t["cluster_id"]]
            c += f" [{one} of {n}]"
        if t["cluster_id"] in result.stability:
            c += f" stability {result.stability[t['cluster_id']]:.2f}"
        lines.append(f"  {t['t_s']:8.2f}  {t['frame']:6d}  {t['status']:<9}  {c}")
    lines.append(f"\nsegments: {len(result.segments)}")
    lines.append(f"  {'#':>3}  {'start_s':>8}  {'end_s':>8}  {'dur_s':>7}  from -> to cluster")
    t0 = result.segments[0]["start_ns"] if result.segments else 0
    for s in result.segments:
        a = "start" if s["start_cluster_id"] is None else str(s["start_cluster_id"])
        b = "end" if s["end_cluster_id"] is None else str(s["end_cluster_id"])
        lines.append(f"  {s['segment_index']:3d}  {(s['start_ns'] - t0) / 1e9:8.2f}  "
                     f"{(s['end_ns'] - t0) / 1e9:8.2f}  {s['duration_s']:7.2f}  {a} -> {b}")
    return "\n".join(lines)
