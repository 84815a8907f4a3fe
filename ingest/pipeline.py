"""Ingest one recording file: hash, read, align, write the lake file, describe the result.

:func:`ingest_file` is the per-file unit the Prefect flow maps over. It does no SQL: it returns
an :class:`IngestOutcome` whose rows (``procedure_row``, ``details_row``, ``rejection_row``)
have exactly the columns of the warehouse tables, for the flow to hand to ``warehouse``.

Error policy:

* The file's own problems (not MCAP, empty, no task, no pose, ...) and unexpected exceptions
  while decoding it (a bug or damage nobody anticipated) become ``rejected`` outcomes, so one
  bad file never stops the caller's loop.
* ``OSError`` while hashing or reading (transient I/O: NFS hiccup, permission) propagates so
  the flow can retry the task. So does an error writing the lake (e.g. disk full).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ingest import lake
from ingest.align import AlignedProcedure, align_recording
from ingest.plausibility import DEFAULT_LIMITS, Limits
from ingest.reader import file_sha256
from ingest.types import RecordingData, RecordingRejected
from schemas.lake import DEFAULT_RATE_HZ, GESTURE_COLUMN
from schemas.topics import SKILL_LEVELS
from schemas.warehouse import PROCEDURE_DETAILS, PROCEDURES, REJECTED_RECORDINGS

STATUSES = ("ok", "salvaged", "skipped", "rejected")


@dataclass
class IngestOutcome:
    """What happened to one file. Rows are None when they do not apply to the status."""

    status: str  # ok | salvaged | skipped | rejected
    source_uri: str
    sha256: str
    task: str | None = None
    procedure_id: str | None = None
    procedure_row: dict[str, Any] | None = None  # schemas.warehouse.PROCEDURES columns
    details_row: dict[str, Any] | None = None  # schemas.warehouse.PROCEDURE_DETAILS columns
    rejection_row: dict[str, Any] | None = None  # schemas.warehouse.REJECTED_RECORDINGS
    lake_path: Path | None = None
    reason: str | None = None  # rejection reason (schemas.warehouse.REJECTION_REASONS)
    message: str | None = None  # human-readable explanation (rejections, skips)
    notes: list[str] = field(default_factory=list)

    @property
    def ingested(self) -> bool:
        """True when a lake file was written (ok or salvaged)."""
        return self.status in ("ok", "salvaged")


@dataclass(frozen=True)
class OrphanRule:
    """Which lake files the warehouse does not know an interrupted run left: those last
    written before ``before`` (epoch seconds: since then the caller holds the run lock, so no
    other run writes; 2 s of margin for file systems with coarse times, where a file this
    run wrote could look older than it is), from bytes not among ``in_run`` (this run's
    recordings: such a file is that recording's own, which a cached outcome may claim)."""

    before: float
    in_run: frozenset[str] = frozenset()

    def left(self, lake_file: Path, sha_on_disk: str) -> bool:
        if sha_on_disk in self.in_run:
            return False
        try:
            return lake_file.stat().st_mtime < self.before - 2.0
        except FileNotFoundError:
            return False


def _rejected(uri: str, sha: str, reason: str, message: str, **kw: Any) -> IngestOutcome:
    # rejected_at None: the warehouse stamps the time it records the row.
    row = dict(zip(REJECTED_RECORDINGS.column_names, (uri, sha, reason, message, None),
                   strict=True))
    return IngestOutcome("rejected", uri, sha, rejection_row=row, reason=reason,
                         message=message, **kw)


def as_conflict(outcome: IngestOutcome, other_sha256: str) -> IngestOutcome:
    """``outcome``, a file read and written to the lake, rejected as ``conflict`` after all:
    another new file of the same run claims its procedure_id with other bytes (the files are
    read concurrently, so :func:`ingest_file` could not see it; the first recorded wins)."""
    message = (f"{Path(outcome.source_uri).name}: procedure_id {outcome.procedure_id!r} is "
               f"also in another file of this run with different bytes (sha256 "
               f"{other_sha256}); not ingested")
    return _rejected(outcome.source_uri, outcome.sha256, "conflict", message,
                     task=outcome.task, procedure_id=outcome.procedure_id)


def _read(path: Path, require_task: bool) -> RecordingData:
    from ingest.reader import read_recording  # imported late: the reader is a sibling module

    return read_recording(path, require_task=require_task)


def _clean_str(value: Any) -> str | None:
    if value is None:
        return None
    s = str(value).strip()
    return s or None


#: ``_check_unclaimed``'s "sha256 on disk" for a lake file that cannot be read: not None, so
#: the write replaces it instead of publishing exclusively.
_DAMAGED_ON_DISK = "damaged"


class _Decided(Exception):
    """The file's outcome is decided before the lake is written (rejected, or skipped)."""

    def __init__(self, outcome: IngestOutcome) -> None:
        super().__init__(outcome.message)
        self.outcome = outcome


def ingest_file(
    path: str | os.PathLike,
    data_root: str | os.PathLike,
    *,
    known_sha256s: set[str],
    known_procedures: dict[str, str],
    default_task: str | None = None,
    rate_hz: float = DEFAULT_RATE_HZ,
    limits: Limits = DEFAULT_LIMITS,
    orphans: OrphanRule | None = None,
) -> IngestOutcome:
    """Ingest one MCAP file into the lake under ``data_root``.

    ``known_sha256s``: digests already handled (ingested or rejected): such files are
    ``skipped`` without being read. ``known_procedures``: procedure_id -> sha256 of procedures
    already in the warehouse; the same id with other bytes is rejected as ``conflict``.
    ``default_task``: the task of a recording whose metadata names none (one that names its
    own keeps it, noted when the two differ).
    ``limits``: the physical plausibility checks (:mod:`ingest.plausibility`; default a 2 m
    workspace, unit quaternions, jaw within +-pi, no message an hour from the median time).
    ``orphans``: which lake files the warehouse does not know were left by an interrupted
    run (:class:`OrphanRule`); these bytes replace such a file (noted). Without it, or for
    any other unknown lake file, the procedure is a ``conflict``.
    """
    path = Path(path)
    uri = str(path.resolve())
    sha = file_sha256(path)  # OSError propagates: transient I/O is the flow's to retry
    if sha in known_sha256s:
        return IngestOutcome("skipped", uri, sha, message="same sha256 already ingested")
    try:
        recording, aligned = _read_aligned(path, uri, sha, default_task, rate_hz, limits)
        md = {k: v for k, v in (recording.metadata or {}).items()}
        notes: list[str] = []
        procedure_id, task = _identity(path, uri, sha, md, default_task, notes)
        kin_path, on_disk = _check_unclaimed(path, uri, sha, data_root, task, procedure_id,
                                             known_procedures, notes, orphans)
        skill = _skill(md, notes)
        notes.extend(aligned.notes)
        lake_path = _write_lake(path, uri, sha, data_root, task, procedure_id, aligned.table,
                                kin_path, on_disk)
    except _Decided as decided:
        return decided.outcome
    status = recording.status if recording.status in ("ok", "salvaged") else "ok"
    proc = _procedure_row(procedure_id, task, _clean_str(md.get("operator")), skill, uri, sha,
                          aligned, status)
    details = _details_row(procedure_id, md, recording, aligned, notes)
    return IngestOutcome(status, uri, sha, task=task, procedure_id=procedure_id,
                         procedure_row=proc, details_row=details, lake_path=lake_path,
                         notes=notes)


def _read_aligned(
    path: Path, uri: str, sha: str, default_task: str | None, rate_hz: float, limits: Limits
) -> tuple[RecordingData, AlignedProcedure]:
    """The recording, read and aligned; a file that cannot be is rejected (_Decided)."""
    try:
        recording = _read(path, require_task=default_task is None)
        return recording, align_recording(recording, rate_hz=rate_hz, limits=limits)
    except RecordingRejected as exc:
        if isinstance(exc.__cause__, OSError):
            # The reader wraps I/O failures; an I/O error is transient: the flow retries.
            raise exc.__cause__ from exc
        raise _Decided(_rejected(uri, sha, exc.reason, exc.message)) from None
    except OSError:
        raise
    except Exception as exc:  # unknown damage or a bug: reject this file, keep the loop going
        raise _Decided(_rejected(uri, sha, "unreadable",
                                 f"{path.name}: {type(exc).__name__}: {exc}")) from None


def _identity(path: Path, uri: str, sha: str, md: dict[str, Any], default_task: str | None,
              notes: list[str]) -> tuple[str, str]:
    """(procedure_id, task) of a recording: its metadata's, else the file stem and the
    default task."""
    procedure_id = _clean_str(md.get("procedure_id"))
    if procedure_id is None:
        procedure_id = path.stem
        notes.append(f"no procedure_id in metadata: using the file stem {procedure_id!r}")
    named = _clean_str(md.get("task"))
    task = named or _clean_str(default_task)
    if task is None:
        raise _Decided(_rejected(uri, sha, "missing_task",
                                 f"{path.name}: the 'procedure' metadata has no task and no "
                                 "task was given on the command line"))
    if named is not None and _clean_str(default_task) not in (None, named):
        notes.append(f"task {named!r} from the recording: the task given on the command line, "
                     f"{default_task!r}, is for recordings that name none")
    return procedure_id, task


def _check_unclaimed(
    path: Path, uri: str, sha: str, data_root: str | os.PathLike, task: str,
    procedure_id: str, known_procedures: dict[str, str], notes: list[str],
    orphans: OrphanRule | None = None,
) -> tuple[Path, str | None]:
    """The lake path of a procedure no other bytes hold, in the warehouse or the lake, and the
    sha256 of the lake file already there (ours), if any (:data:`_DAMAGED_ON_DISK` for one
    that cannot be read, noted in ``notes``; or of one an interrupted run left, by
    ``orphans``, also noted). Else _Decided: rejected ``conflict``, or skipped when
    the warehouse has it from these bytes."""
    known = known_procedures.get(procedure_id)
    if known is not None and known != sha:
        raise _Decided(_rejected(uri, sha, "conflict",
                                 f"{path.name}: procedure_id {procedure_id!r} is already "
                                 f"ingested from different bytes (sha256 {known}); not "
                                 "overwritten", task=task, procedure_id=procedure_id))
    if known == sha:
        raise _Decided(IngestOutcome("skipped", uri, sha, task=task, procedure_id=procedure_id,
                                     message="procedure already ingested from the same bytes"))
    try:
        kin_path = lake.kinematics_path(data_root, task, procedure_id)
    except lake.UnsafePathError as exc:
        raise _Decided(_rejected(uri, sha, "unreadable", f"{path.name}: {exc}")) from None
    # A lake file from other bytes that the warehouse does not know (a run that crashed before
    # recording it, or a concurrent ingest of a same-id file): refuse rather than overwrite.
    try:
        on_disk = lake.stored_sha256(kin_path)
    except ValueError as exc:  # damaged on disk (OSError is transient I/O: the flow retries)
        # Writes are atomic, so no writer is midway through it, and the warehouse does not
        # know it: nothing refers to it, and these bytes' kinematics replace it.
        notes.append(f"replaced a damaged lake file that no procedure referred to ({exc})")
        return kin_path, _DAMAGED_ON_DISK
    if on_disk is not None and on_disk != sha and orphans and orphans.left(kin_path, on_disk):
        notes.append(f"replaced a lake file from other bytes (sha256 {on_disk}) that an "
                     "interrupted run left and no procedure referred to")
        return kin_path, on_disk
    if on_disk is not None and on_disk != sha:
        raise _Decided(_rejected(uri, sha, "conflict",
                                 f"{path.name}: the lake already holds procedure_id "
                                 f"{procedure_id!r} from different bytes (sha256 {on_disk}); "
                                 "not overwritten", task=task, procedure_id=procedure_id))
    return kin_path, on_disk


def _skill(md: dict[str, Any], notes: list[str]) -> str | None:
    """The recording's skill level, lower case; an unknown one is noted and stored as NULL."""
    skill = _clean_str(md.get("skill"))
    if skill is not None and skill.lower() in SKILL_LEVELS:
        return skill.lower()
    if skill is not None:
        notes.append(f"unknown skill {skill!r} (expected one of {', '.join(SKILL_LEVELS)}): "
                     "stored as NULL")
    return None


def _write_lake(
    path: Path, uri: str, sha: str, data_root: str | os.PathLike, task: str,
    procedure_id: str, table: Any, kin_path: Path, on_disk: str | None,
) -> Path:
    """Write the procedure's kinematics to the lake; _Decided (``conflict``) when another
    file with the same id was written there meanwhile."""
    try:
        # A new procedure is published only if nobody else created it meanwhile (a concurrent
        # ingest of another file with the same id); re-ingesting our own bytes may replace.
        return lake.write_kinematics(data_root, task, procedure_id, table,
                                     source_sha256=sha, exclusive=on_disk is None)
    except FileExistsError:
        winner = lake.stored_sha256(kin_path)
        if winner != sha:
            raise _Decided(_rejected(uri, sha, "conflict",
                                     f"{path.name}: procedure_id {procedure_id!r} was just "
                                     "written to the lake from different bytes (sha256 "
                                     f"{winner}); not overwritten", task=task,
                                     procedure_id=procedure_id)) from None
        return kin_path


def _procedure_row(
    procedure_id: str, task: str, operator: str | None, skill: str | None, uri: str, sha: str,
    aligned: AlignedProcedure, status: str,
) -> dict[str, Any]:
    values = {
        "procedure_id": procedure_id, "task": task, "operator": operator, "skill": skill,
        "source_uri": uri, "source_sha256": sha, "start_ns": aligned.start_ns,
        "end_ns": aligned.end_ns, "n_frames": aligned.n_frames, "status": status,
        "ingested_at": None,  # the warehouse stamps the time it records the row
    }
    return {c: values[c] for c in PROCEDURES.column_names}


def _details_row(
    procedure_id: str, md: dict[str, str], recording: RecordingData, aligned: AlignedProcedure,
    notes: list[str],
) -> dict[str, Any]:
    gestures = aligned.table.column(GESTURE_COLUMN)
    # The details table has one free-text column: salvage reason first, then other remarks.
    text = "; ".join([s for s in [recording.salvage_note or ""] if s] + notes) or None
    values = {
        "procedure_id": procedure_id,
        "site": _clean_str(md.get("site")),
        "robot": _clean_str(md.get("robot")),
        "started_at": _clean_str(md.get("started_at")),
        "duration_s": aligned.duration_s,
        "n_messages": int(recording.n_messages),
        "n_dropped_nonfinite": aligned.n_dropped_nonfinite,
        "n_duplicate_timestamps": aligned.n_duplicate_timestamps,
        "n_out_of_order": aligned.n_out_of_order,
        "n_dropped_implausible": aligned.n_dropped_implausible,
        "n_dropped_time_outliers": aligned.n_dropped_time_outliers,
        "salvage_note": text,
        "topics": sorted(recording.topics),
        "has_annotations": gestures.null_count < len(gestures),
    }
    return {c: values.get(c) for c in PROCEDURE_DETAILS.column_names}
