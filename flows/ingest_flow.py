"""Ingest flow: one Prefect task per recording; the warehouse rows are written by the flow.

- Retries only transient I/O (``OSError``); a bad recording is a *rejected outcome* (a row in
  ``rejected_recordings``), never a task failure, so it cannot stop the run.
- The task's cache key is the recording's content (sha256) plus what changes the result
  (rate, task override, the data root's identity, the ingest code's version), never its
  path: a renamed or moved file hits the cache, an edited one does not. The cache only
  matters when a run died after writing the lake but before recording the row; files already
  in the warehouse are skipped before any task is submitted, and so are files whose bytes were
  rejected before ("skipped (already rejected)"; ``retry_rejected=True``, the CLI's
  ``--retry-rejected``, reads them again, e.g. after an upgrade of the reader).
- Only the flow's own thread touches DuckDB, after the files are read (one short writer
  session), so ``tsc-pipeline query`` is not blocked while recordings are being read.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from prefect import flow, task
from prefect.futures import as_completed

import warehouse
from flows.artifacts import code_version, data_root_id
from flows.defaults import PIPELINE_RATE_HZ
from flows.summary import Rejection, progress
from ingest import lake, pipeline
from ingest.hash_cache import cached_sha256s
from ingest.inbox import find_recordings
from ingest.paths import safe_component
from schemas.warehouse import REJECTIONS_A_TASK_FIXES
from warehouse.reads import current_lake_rates, ingested_lake_keys

INGEST_RETRIES = 2


def _retry_on_oserror(task: Any, task_run: Any, state: Any) -> bool:
    """Retry a failed ingest task only when it failed with an OSError (transient I/O)."""
    try:
        state.result()
    except OSError:
        return True
    except BaseException:
        return False
    return False


def _ingest_cache_key(context: Any, params: dict[str, Any]) -> str:
    # The key names Prefect's result file: the task override passes the one sanitiser.
    override = params["default_task"]
    return "ingest-" + "-".join(
        str(x) for x in (params["sha256"], params["rate_hz"],
                         safe_component(override, "task") if override else "",
                         params["data_id"], code_version("ingest", "schemas"))
    )


@task(
    name="ingest-recording",
    retries=INGEST_RETRIES,
    retry_delay_seconds=[0.5, 2.0],
    retry_condition_fn=_retry_on_oserror,
    cache_key_fn=_ingest_cache_key,
    task_run_name="ingest {path}",
)
def ingest_recording(
    path: str,
    sha256: str,
    data_root: str,
    data_id: str,
    known_procedures: dict[str, str],
    default_task: str | None,
    rate_hz: float,
    orphans: pipeline.OrphanRule | None = None,
) -> pipeline.IngestOutcome:
    """Ingest one file into the lake (``ingest.pipeline.ingest_file``); returns its outcome."""
    outcome = pipeline.ingest_file(
        path, data_root, known_sha256s=set(), known_procedures=known_procedures,
        default_task=default_task, rate_hz=rate_hz, orphans=orphans,
    )
    if outcome.sha256 != sha256:
        # The file changed between hashing and reading: its cache key would lie. Fail (not a
        # rejection: the next run sees the new bytes).
        raise RuntimeError(f"{path} changed while being ingested; run again")
    return outcome


@dataclass
class IngestReport:
    """What the ingest flow did, for the summary and the next flows."""

    n_files: int = 0
    ingested: list[str] = field(default_factory=list)
    salvaged: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    skipped_rejected: list[str] = field(default_factory=list)  # same bytes rejected before
    rejected: list[Rejection] = field(default_factory=list)
    failed: list[Rejection] = field(default_factory=list)
    new_by_task: dict[str, list[str]] = field(default_factory=dict)
    # procedure ids whose lost or damaged lake file was written again from their recording
    repaired: list[str] = field(default_factory=list)


def _hash_all(files: list[Path], report: IngestReport,
              data_root: str) -> list[tuple[Path, str]]:
    # Unchanged files keep their remembered hash (ingest.hash_cache): an empty night reads
    # no recording.
    def failed(f: Path, exc: OSError) -> None:
        report.failed.append(Rejection(str(f), type(exc).__name__, str(exc)))

    return cached_sha256s(data_root, files, pipeline.file_sha256, failed)


def _record(con: Any, outcome: pipeline.IngestOutcome, claimed: dict[str, str],
            report: IngestReport) -> None:
    """Write one outcome's rows and count it."""
    if outcome.status == "skipped":
        report.skipped.append(outcome.source_uri)
        return
    if outcome.status == "rejected":
        warehouse.record_rejection(con, outcome.rejection_row)
        report.rejected.append(Rejection(outcome.source_uri, str(outcome.reason),
                                         str(outcome.message)))
        return
    pid = str(outcome.procedure_id)
    other = claimed.get(pid)
    if other is not None and other != outcome.sha256:
        _record(con, pipeline.as_conflict(outcome, other), claimed, report)
        return
    claimed[pid] = outcome.sha256
    warehouse.record_procedure(con, outcome.procedure_row, outcome.details_row)
    (report.salvaged if outcome.status == "salvaged" else report.ingested).append(pid)
    report.new_by_task.setdefault(str(outcome.task), []).append(pid)


@flow(name="tsc-ingest", log_prints=False)
def ingest_flow(
    paths: list[str],
    data_root: str,
    default_task: str | None = None,
    rate_hz: float | None = None,
    retry_rejected: bool = False,
    orphans_before: float | None = None,
) -> IngestReport:
    """Ingest every recording under ``paths`` into ``data_root``'s lake and warehouse.
    Files already ingested are skipped, and so are files already rejected unless
    ``retry_rejected``. ``orphans_before``: the time since which the caller holds the run
    lock: a lake file an interrupted run left, older, gives way to a recording of its
    procedure id unless its own recording is among tonight's (``pipeline.OrphanRule``)."""
    rate = float(rate_hz or PIPELINE_RATE_HZ)
    report = IngestReport()
    inbox = find_recordings(paths)
    files = inbox.recordings
    # a link to nothing, or a folder that cannot be read, is recordings not read: failures
    report.n_files = len(files) + len(inbox.lost_links) + len(inbox.unreadable)
    report.failed += [Rejection(str(f), "DanglingLink", f"{f}: a link to {os.readlink(f)}, "
                                "which does not exist") for f in inbox.lost_links]
    report.failed += [Rejection(str(d), "UnreadableFolder", f"{d}: cannot be read ({why})")
                      for d, why in sorted(inbox.unreadable.items())]
    data_id = data_root_id(data_root)
    with warehouse.writer(data_root) as con:
        _, known_procs = warehouse.known_sources(con)
        lake_keys = ingested_lake_keys(con)
        lake_rates = current_lake_rates(con)
        # A file rejected for want of a task is read again when tonight gives one (--task).
        rejected_shas = set() if retry_rejected else warehouse.rejected_sources(
            con, retried_reasons=REJECTIONS_A_TASK_FIXES if default_task else ())
    hashed = _hash_all(files, report, str(data_root))
    todo, repair = _partition(hashed, report, data_root, lake_keys, rejected_shas)
    orphans = (None if orphans_before is None else
               pipeline.OrphanRule(orphans_before, frozenset(sha for _, sha in hashed)))
    progress(f"ingest: {len(files)} recordings, {len(todo)} new"
             + (f", {len(repair)} to re-ingest (lake file lost)" if repair else ""))
    # A recording whose lake file was lost is read again, past the known-procedure skip and
    # past a cached outcome from when its file was whole, under the task on record and at the
    # lake rate its task's current model was fitted at (tonight's --task and --rate-hz are for
    # new recordings).
    repaired = {sha for _, sha in repair}
    others = {pid: sha for pid, sha in known_procs.items() if sha not in repaired}
    futures = {
        ingest_recording.submit(str(f), sha, str(data_root), data_id, known_procs,
                                default_task, rate, orphans): f
        for f, sha in todo
    } | {
        ingest_recording.with_options(refresh_cache=True).submit(
            str(f), sha, str(data_root), data_id, others, lake_keys[sha][0],
            lake_rates.get(lake_keys[sha][0], rate)): f
        for f, sha in repair
    }
    outcomes = _collect(futures, report, len(files) - len(futures), len(files))
    if outcomes:  # nothing read (a night with nothing new): no second writer session
        _record_all(data_root, outcomes, known_procs, repaired, report)
    return report


def _record_all(data_root: str, outcomes: list[tuple[Path, pipeline.IngestOutcome]],
                known_procs: dict[str, str], repaired: set[str], report: IngestReport) -> None:
    """Write the outcomes' rows. The write connection is held only for this short step
    (queries can run while files are being read). In path order, so which of two
    conflicting files wins is stable."""
    claimed = dict(known_procs)
    with warehouse.writer(data_root) as con:
        for outcome in _winners_first([o for _, o in sorted(outcomes, key=lambda fo: str(fo[0]))]):
            if outcome.sha256 in repaired and outcome.ingested:
                warehouse.record_procedure(con, outcome.procedure_row, outcome.details_row)
                warehouse.forget_exclusions(con, str(outcome.procedure_id))
                report.repaired.append(str(outcome.procedure_id))
            else:
                _record(con, outcome, claimed, report)


def _partition(hashed: list[tuple[Path, str]], report: IngestReport, data_root: str,
               lake_keys: dict[str, tuple[str, str]], rejected_shas: set[str],
               ) -> tuple[list[tuple[Path, str]], list[tuple[Path, str]]]:
    """The recordings to ingest (new bytes) and those to ingest again (known bytes whose lake
    file is missing); the rest are counted as skipped."""
    todo: list[tuple[Path, str]] = []
    repair: list[tuple[Path, str]] = []
    seen: set[str] = set()
    for f, sha in hashed:
        if sha in lake_keys:
            if sha not in seen and not _lake_file_present(data_root, *lake_keys[sha]):
                repair.append((f, sha))
            else:
                report.skipped.append(str(f))
        elif sha in rejected_shas:
            report.skipped_rejected.append(str(f))
        elif sha in seen:  # a byte-identical copy inside this batch
            report.skipped.append(str(f))
        else:
            todo.append((f, sha))
        seen.add(sha)
    return todo, repair


def _lake_file_present(data_root: str, task: str, procedure_id: str) -> bool:
    """Whether the procedure's lake file is there (a stat: what a night with nothing new
    costs per recording; a damaged file is set aside by the features step, which reads it,
    and so found missing the next night)."""
    try:
        return lake.kinematics_path(data_root, task, procedure_id).is_file()
    except lake.UnsafePathError:
        return False


def _collect(futures: dict[Any, Path], report: IngestReport, done: int,
             n_files: int) -> list[tuple[Path, pipeline.IngestOutcome]]:
    """The outcome of each submitted ingest, in completion order; a failure is counted."""
    outcomes: list[tuple[Path, pipeline.IngestOutcome]] = []
    for fut in as_completed(list(futures)):
        f = futures[fut]
        done += 1
        try:
            outcome = fut.result()
        except Exception as exc:  # retries exhausted (I/O) or a bug: the run reports it
            report.failed.append(Rejection(str(f), type(exc).__name__, str(exc)))
            progress(f"ingest: {done}/{n_files} {f.name}: FAILED ({exc})")
            continue
        outcomes.append((f, _at_path(outcome, f)))
        progress(f"ingest: {done}/{n_files} {f.name}: {outcome.status}"
                 + (f" ({outcome.task})" if outcome.task else ""))
    return outcomes


def _at_path(outcome: pipeline.IngestOutcome, path: Path) -> pipeline.IngestOutcome:
    """The outcome with its rows naming ``path``: a cached outcome (same bytes) may come from
    the file's earlier location."""
    uri = str(path)
    if outcome.source_uri != uri:
        outcome.source_uri = uri
        for row in (outcome.procedure_row, outcome.rejection_row):
            if row is not None:
                row["source_uri"] = uri
    return outcome


def _winners_first(outcomes: list[pipeline.IngestOutcome]) -> list[pipeline.IngestOutcome]:
    """Order outcomes so that, of several new files of this run claiming one procedure_id with
    different bytes, the one whose bytes the lake file holds (the last writer) is recorded
    first and the others become conflicts: the warehouse row then matches the lake."""

    def holds_lake(o: pipeline.IngestOutcome) -> bool:
        return o.lake_path is not None and lake.stored_sha256(o.lake_path) == o.sha256

    return sorted(outcomes, key=lambda o: not (o.ingested and holds_lake(o)))
