"""The end-of-run summary table and progress lines on stderr."""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

# Progress lines go to stderr only when the CLI switches them on: library and test use of the
# flows stays quiet.
_progress_enabled = False
_progress_lock = threading.Lock()
_progress_t0 = time.monotonic()


def set_progress(enabled: bool) -> None:
    """Switch progress lines on stderr on or off (the CLI switches them on)."""
    global _progress_enabled, _progress_t0
    _progress_enabled = enabled
    _progress_t0 = time.monotonic()


def progress(message: str) -> None:
    """Print one progress line to stderr when progress is on."""
    if _progress_enabled:
        with _progress_lock:
            elapsed = time.monotonic() - _progress_t0
            print(f"[tsc-pipeline {elapsed:6.1f}s] {message}", file=sys.stderr, flush=True)


@dataclass
class Rejection:
    source_uri: str
    reason: str
    message: str


@dataclass
class TaskTraining:
    task: str
    model_id: str
    n_procedures: int
    n_clusters: int
    published: bool  # False when the same model was already current (nothing new)
    empty_reason: str | None = None  # why no cluster was kept (None: some were)
    n_without_transitions: int = 0  # procedures left as one segment (no kept transition)
    previous_model_id: str | None = None  # the task's current model before this one


@dataclass
class TaskEvaluation:
    """One published model's evaluation, beside its predecessor's latest one."""

    task: str
    model_id: str
    n_procedures: int = 0  # annotated procedures scored
    n_annotated: int = 0  # the model's annotated procedures (more than scored: a sample)
    boundary_f1: float | None = None  # None: undefined (nothing predicted) or not evaluated
    tolerance_s: float | None = None
    tsc_surgeme: float | None = None
    surgeme_tsc: float | None = None
    previous_model_id: str | None = None
    previous_boundary_f1: float | None = None  # None: no predecessor, or never evaluated
    error: str | None = None  # why scoring failed (the model stays published)
    unreadable: dict[str, str] = field(default_factory=dict)  # left out: lake file unreadable


@dataclass
class TaskStability:
    """One published model's stability assessment (``tsc-pipeline stability``)."""

    task: str
    model_id: str
    n_refits: int = 0
    n_clusters: int = 0
    mean_stability: float | None = None
    mean_cohesion: float | None = None
    least_stable: list[tuple[int, float]] = field(default_factory=list)  # (cluster, stability)
    error: str | None = None  # why it failed (the model stays published)


@dataclass
class RunSummary:
    """What one ``run`` did. ``failed`` lists files the run could not process (I/O errors
    after retries, unexpected errors): they make the exit status non-zero; rejections do not."""

    n_files: int = 0
    ingested: list[str] = field(default_factory=list)  # procedure ids, status ok
    salvaged: list[str] = field(default_factory=list)  # procedure ids, status salvaged
    skipped: list[str] = field(default_factory=list)  # source uris already in the warehouse
    skipped_rejected: list[str] = field(default_factory=list)  # source uris rejected before
    # procedure ids whose lost or damaged lake file was written again from their recording
    repaired: list[str] = field(default_factory=list)
    # temporary files an interrupted run had left in the lake or the models, deleted
    swept: list[str] = field(default_factory=list)
    # task -> why its current model's file was unusable (the task was fitted again)
    model_files_refitted: dict[str, str] = field(default_factory=dict)
    rejected: list[Rejection] = field(default_factory=list)
    failed: list[Rejection] = field(default_factory=list)
    trained: list[TaskTraining] = field(default_factory=list)
    evaluated: list[TaskEvaluation] = field(default_factory=list)  # new models, annotated tasks
    assessed: list[TaskStability] = field(default_factory=list)  # --stability-refits
    failed_tasks: dict[str, str] = field(default_factory=dict)  # task -> why it was not trained
    # procedure_id -> why its features could not be used: left out of its task's fit (the task
    # is trained on the others); tasks with no usable procedure left: task -> why (not failed)
    excluded: dict[str, str] = field(default_factory=dict)
    not_retrained: dict[str, str] = field(default_factory=dict)
    started: float = field(default_factory=time.monotonic)
    elapsed_s: float = 0.0  # in the flows
    # the whole command (``tsc-pipeline run``), Prefect's start-up and shutdown included;
    # None where no command timed it (the Python API)
    command_s: float | None = None

    def record_ingest(self, report: Any) -> None:
        """The counts of the ingest flow's report (``flows.ingest_flow.IngestReport``)."""
        self.n_files = report.n_files
        self.ingested, self.salvaged, self.skipped = (report.ingested, report.salvaged,
                                                      report.skipped)
        self.skipped_rejected = report.skipped_rejected
        self.repaired = report.repaired
        self.rejected, self.failed = report.rejected, report.failed

    def finish(self) -> RunSummary:
        self.elapsed_s = time.monotonic() - self.started
        return self

    @property
    def ok(self) -> bool:
        """True when every file was ingested, skipped or rejected with a reason and every task
        that needed it was retrained."""
        return not self.failed and not self.failed_tasks

    @property
    def published(self) -> list[TaskTraining]:
        """The trainings of this run that published a new current model."""
        return [t for t in self.trained if t.published]

    @property
    def tasks_retrained(self) -> list[str]:
        return [t.task for t in self.published]


def step_failure(step: str, task: str, exc: BaseException) -> str:
    """A nightly step's failure on one task as the summary names it (also a progress line):
    the exception's type and message."""
    progress(f"{step}: {task}: FAILED ({exc})")
    return f"{type(exc).__name__}: {exc}"


def other_model(found: str, expected: str) -> str | None:
    """Why a step's result is not the just-published model's (None when it is): the run lock
    keeps another publisher out, so this is never guessed around."""
    return None if found == expected else f"the current model is {found}, not {expected}"


def _f1_text(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.2f}"


def evaluation_text(e: TaskEvaluation) -> str:
    """One summary line: the new model against the task's annotations, beside its
    predecessor's boundary F1."""
    if e.error:
        return f"EVALUATION FAILED (model published): {e.error}"
    sample = (f" (a sample of {e.n_annotated}: --evaluate-max; `tsc-pipeline evaluate` scores "
              "every one)" if e.n_annotated > e.n_procedures + len(e.unreadable) else "")
    text = (f"evaluated on {e.n_procedures} annotated procedures{sample}: boundary F1 "
            f"{_f1_text(e.boundary_f1)} (±{e.tolerance_s:g} s), TSC-Surgeme "
            f"{100 * (e.tsc_surgeme or 0):.0f} %, Surgeme-TSC {100 * (e.surgeme_tsc or 0):.0f} %")
    if e.previous_model_id:
        prev = ("not evaluated" if e.previous_boundary_f1 is None
                else f"F1 {_f1_text(e.previous_boundary_f1)}")
        text += f"; previous model {e.previous_model_id}: {prev}"
    if e.unreadable:
        first = min(e.unreadable)
        text += (f"; {len(e.unreadable)} not scored, lake file unreadable "
                 f"({first}: {e.unreadable[first]})")
    return text


def stability_text(a: TaskStability) -> str:
    """One summary line: how many of the new model's kept transitions refits keep again."""
    if a.error:
        return f"STABILITY NOT ASSESSED (model published): {a.error}"
    if a.mean_stability is None:
        return f"stability: no kept cluster to assess ({a.n_refits} refits)"
    least = ", ".join(f"cluster {c} ({v:.2f})" for c, v in a.least_stable)
    return (f"stability over {a.n_refits} refits: mean {a.mean_stability:.2f} (cohesion "
            f"{a.mean_cohesion:.2f}) over {a.n_clusters} kept clusters; least stable: {least}")


def _file_rows(s: RunSummary) -> list[tuple[str, str]]:
    """The summary's rows about the recordings and the lake."""
    rows: list[tuple[str, str]] = [
        ("recordings found", str(s.n_files)),
        ("ingested", str(len(s.ingested))),
        ("salvaged", str(len(s.salvaged))),
        ("skipped (already ingested)", str(len(s.skipped))),
        ("skipped (already rejected)", str(len(s.skipped_rejected))),
        ("rejected", str(len(s.rejected))),
    ]
    if s.swept:
        rows.append(("temporary files removed", f"{len(s.swept)} (left by an interrupted run)"))
    if s.repaired:
        ids = sorted(s.repaired)
        rows.append(("re-ingested (lake file lost)", f"{len(ids)} ({', '.join(ids[:3])}"
                                                     f"{', ...' if len(ids) > 3 else ''})"))
    if s.excluded:
        rows.append(("excluded from training", str(len(s.excluded))))
    if s.failed:
        rows.append(("FAILED", str(len(s.failed))))
    return rows


def _task_rows(s: RunSummary) -> list[tuple[str, str]]:
    """The summary's rows about the tasks: trained, scored, assessed, or not retrained."""
    rows = [("tasks retrained", ", ".join(s.tasks_retrained) or "none")]
    for t in s.trained:
        note = "" if t.published else " (already current, nothing published)"
        rows.append(
            (f"  {t.task}", f"{t.n_clusters} clusters from {t.n_procedures} procedures, "
             f"model {t.model_id}{note}")
        )
        if t.empty_reason:
            rows.append((f"  {t.task}", f"FLAGGED EMPTY MODEL: {t.empty_reason}"))
        if t.n_without_transitions:
            rows.append((f"  {t.task}", f"{t.n_without_transitions} of {t.n_procedures} "
                         "procedures got no kept transition (left as one segment)"))
    rows += [(f"  {t}", f"model file written again (it was unusable: {why})")
             for t, why in sorted(s.model_files_refitted.items())]
    rows += [(f"  {e.task}", evaluation_text(e)) for e in s.evaluated]
    rows += [(f"  {a.task}", stability_text(a)) for a in s.assessed]
    rows += [(f"  {t}", f"NOT RETRAINED: {why}") for t, why in sorted(s.failed_tasks.items())]
    rows += [(f"  {t}", f"not retrained: {why}") for t, why in sorted(s.not_retrained.items())]
    return rows


def format_summary(s: RunSummary) -> str:
    """A plain-text table of the run's outcome, for the terminal."""
    rows = _file_rows(s) + _task_rows(s)
    whole = "" if s.command_s is None else f" ({s.command_s:.1f} s with Prefect's start-up)"
    rows.append(("time taken", f"{s.elapsed_s:.1f} s in the flows{whole}"))
    width = max(len(k) for k, _ in rows)
    lines = ["Run summary", "-" * (width + 30)]
    lines += [f"{k.ljust(width)}  {v}" for k, v in rows]
    for title, items in (("Rejected recordings", s.rejected), ("Failed recordings", s.failed)):
        if items:
            lines.append("")
            lines.append(f"{title}:")
            lines += [f"  {r.source_uri}: {r.reason}: {r.message}" for r in items]
    if s.excluded:
        lines += ["", "Excluded from training (noted in procedure_details):"]
        lines += [f"  {pid}: {why}" for pid, why in sorted(s.excluded.items())]
    return "\n".join(lines)
