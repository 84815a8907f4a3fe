"""The Parquet lake under ``<data_root>/lake/``: paths, safe names, atomic writes, readers.

Layout (names from ``schemas.lake``)::

    lake/kinematics/task=<task>/procedure_id=<id>/kinematics.parquet
    lake/features/task=<task>/procedure_id=<id>/features.parquet

Task names and procedure ids come from recordings, i.e. from outside: before one becomes a
path component it goes through :func:`ingest.paths.safe_component` (allow-list
``[A-Za-z0-9._-]``, no leading dot; anything else is replaced and a short hash of the original
appended so two different ids never share a directory), and every final path is checked to
resolve inside the lake (:func:`ingest.paths.path_within`, again by the atomic writer). The
original task and id are kept in the Parquet file's key-value metadata, so
:func:`list_procedures` returns them unchanged.

Writes go to a temporary name in the target directory, are fsynced, then ``os.replace``-d into
place (and the directory fsynced): a crash leaves either the old file, the new file, or a
stray ``.tmp`` file that no reader looks at, never half a file under the real name.
"""

from __future__ import annotations

import datetime as dt
import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ingest.atomic import atomic_output

# The one sanitiser and path check (ingest.paths); re-exported here for the lake's callers.
from ingest.paths import UnsafePathError, path_within, safe_component
from schemas.lake import (
    FEATURES_DIR,
    FEATURES_FILE,
    KINEMATICS_DIR,
    KINEMATICS_FILE,
    KINEMATICS_SCHEMA,
    LAKE_DIR,
    PARTITION_COLUMNS,
)

# Parquet key-value metadata keys holding the unsanitised partition values and provenance.
META_TASK = b"tsc.task"
META_PROCEDURE_ID = b"tsc.procedure_id"
META_SHA256 = b"tsc.source_sha256"

_TASK_COL, _PROC_COL = PARTITION_COLUMNS


def lake_root(data_root: str | os.PathLike) -> Path:
    return Path(data_root) / LAKE_DIR


def _partition_path(
    data_root: str | os.PathLike, kind_dir: str, task: str, procedure_id: str, filename: str
) -> Path:
    root = lake_root(data_root)
    path = (
        root / kind_dir
        / f"{_TASK_COL}={safe_component(task, 'task')}"
        / f"{_PROC_COL}={safe_component(procedure_id, 'procedure_id')}"
        / filename
    )
    # Belt and braces: whatever the sanitiser let through must still land inside the lake
    # (also catches a symlinked partition directory pointing elsewhere).
    try:
        return path_within(root, path, "the lake")
    except UnsafePathError as exc:
        raise UnsafePathError(f"task={task!r} procedure_id={procedure_id!r}: {exc}") from None


def kinematics_path(data_root: str | os.PathLike, task: str, procedure_id: str) -> Path:
    """Where one procedure's kinematics live."""
    return _partition_path(data_root, KINEMATICS_DIR, task, procedure_id, KINEMATICS_FILE)


def features_path(data_root: str | os.PathLike, task: str, procedure_id: str) -> Path:
    """Where one procedure's feature matrix lives."""
    return _partition_path(data_root, FEATURES_DIR, task, procedure_id, FEATURES_FILE)


def atomic_write_table(
    table: pa.Table, path: str | os.PathLike, *, compression: str = "zstd",
    exclusive: bool = False, within: str | os.PathLike | None = None,
) -> Path:
    """Write ``table`` as Parquet at ``path`` atomically (temp file, fsync, rename).

    ``exclusive=True`` publishes with ``os.link`` instead of ``os.replace``: it fails with
    ``FileExistsError`` when ``path`` already exists, so of two concurrent writers of the same
    new file exactly one wins (falls back to ``os.replace`` where hard links are unsupported).
    ``within``: the root ``path`` must resolve into (checked before anything is created).
    """
    with atomic_output(path, exclusive=exclusive, within=within) as fh:
        pq.write_table(table, fh, compression=compression)
    return Path(path)


def _with_meta(table: pa.Table, task: str, procedure_id: str, sha256: str | None) -> pa.Table:
    meta = dict(table.schema.metadata or {})
    meta[META_TASK] = task.encode()
    meta[META_PROCEDURE_ID] = procedure_id.encode()
    if sha256:
        meta[META_SHA256] = sha256.encode()
    return table.replace_schema_metadata(meta)


def write_kinematics(
    data_root: str | os.PathLike,
    task: str,
    procedure_id: str,
    table: pa.Table,
    *,
    source_sha256: str | None = None,
    exclusive: bool = False,
) -> Path:
    """Store one procedure's aligned kinematics (KINEMATICS_SCHEMA) in the lake.

    ``exclusive=True``: only if no file is there yet (``FileExistsError`` otherwise)."""
    if not table.schema.equals(KINEMATICS_SCHEMA, check_metadata=False):
        raise ValueError(
            f"kinematics for {task}/{procedure_id} do not match KINEMATICS_SCHEMA: "
            f"{table.schema}"
        )
    path = kinematics_path(data_root, task, procedure_id)
    return atomic_write_table(_with_meta(table, task, procedure_id, source_sha256), path,
                              exclusive=exclusive, within=lake_root(data_root))


def write_partition_table(
    path: Path, table: pa.Table, task: str, procedure_id: str, sha256: str | None = None,
    *, within: str | os.PathLike | None = None,
) -> Path:
    """Atomically write any per-procedure table, tagging it with its task and id; ``within``:
    the root it must stay in (the lake)."""
    return atomic_write_table(_with_meta(table, task, procedure_id, sha256), path,
                              within=within)


#: What reading a lake file raises when it is missing or damaged (pyarrow's ArrowInvalid is a
#: ValueError, its I/O errors and FileNotFoundError OSErrors); each message names the file.
READ_ERRORS: tuple[type[BaseException], ...] = (OSError, ValueError)


@contextmanager
def _naming_file(path: str | os.PathLike) -> Iterator[None]:
    """Re-raise a read error (:data:`READ_ERRORS`) with a message that names ``path`` (the
    file reader's own does not), keeping its type where its constructor takes a message."""
    try:
        yield
    except READ_ERRORS as exc:
        if str(path) in str(exc):
            raise
        try:
            named = type(exc)(f"{path}: {exc}")
        except TypeError:  # a type whose constructor takes more than a message
            named = (OSError if isinstance(exc, OSError) else ValueError)(f"{path}: {exc}")
        raise named from exc


def read_file(path: str | os.PathLike, columns: Sequence[str] | None = None) -> pa.Table:
    """One lake file (only ``columns`` when given), read as the single file it is, not through
    pyarrow's dataset layer (``pq.read_table``), which infers a filesystem and the Hive
    partitions of every path it is given and adds their columns: the clock and gesture
    columns (what the nightly evaluation reads of every annotated procedure) read 1.8x as
    fast, a whole file 1.1x (``benchmarks/lake_read.py``). A read error keeps its type and
    names the file."""
    with _naming_file(path):
        return pq.ParquetFile(path).read(columns=None if columns is None else list(columns))


def read_metadata(path: str | os.PathLike) -> dict[bytes, bytes]:
    """A lake file's key-value metadata (its footer only); a read error names the file, as
    :func:`read_file`'s does."""
    with _naming_file(path):
        return dict(pq.read_schema(path).metadata or {})


def set_aside(path: str | os.PathLike) -> Path:
    """Move a damaged lake file out of the lake's layout (``<name>.damaged-<UTC time>`` beside
    it: kept for a look, never read as lake data), so that it counts as missing and the next
    run given its recording writes it again. Returns where it went."""
    path = Path(path)
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S%fZ")
    target = path.with_name(f"{path.name}.damaged-{stamp}")
    os.replace(path, target)
    return target


def read_kinematics(data_root: str | os.PathLike, task: str, procedure_id: str,
                    columns: Sequence[str] | None = None) -> pa.Table:
    """One procedure's kinematics (only ``columns``, in that order, when given: the clock and
    the gesture read in under a quarter of a whole file's time, ``benchmarks/lake_read.py``);
    ``FileNotFoundError`` naming the path if absent."""
    path = kinematics_path(data_root, task, procedure_id)
    if not path.is_file():
        raise FileNotFoundError(f"no kinematics for task={task!r} procedure_id={procedure_id!r}"
                                f" (expected {path})")
    names = KINEMATICS_SCHEMA.names if columns is None else list(columns)
    unknown = sorted(set(names) - set(KINEMATICS_SCHEMA.names))
    if unknown:
        raise ValueError(f"{path}: no kinematics column(s) {unknown}")
    return read_file(path, names).select(names)


def stored_sha256(path: str | os.PathLike) -> str | None:
    """The source sha256 recorded in a lake file, or None (absent file or no tag)."""
    path = Path(path)
    if not path.is_file():
        return None
    meta = read_metadata(path)
    raw = meta.get(META_SHA256)
    return raw.decode() if raw else None


def _list(data_root: str | os.PathLike, kind_dir: str, filename: str, task: str) -> list[str]:
    task_dir = lake_root(data_root) / kind_dir / f"{_TASK_COL}={safe_component(task, 'task')}"
    if not task_dir.is_dir():
        return []
    out = []
    for file in sorted(task_dir.glob(f"{_PROC_COL}=*/{filename}")):
        meta = read_metadata(file)
        raw = meta.get(META_PROCEDURE_ID)
        out.append(raw.decode() if raw else file.parent.name.split("=", 1)[1])
    return sorted(out)


def list_procedures(data_root: str | os.PathLike, task: str) -> list[str]:
    """Procedure ids (as recorded, unsanitised) with kinematics for ``task``, sorted."""
    return _list(data_root, KINEMATICS_DIR, KINEMATICS_FILE, task)


def list_feature_procedures(data_root: str | os.PathLike, task: str) -> list[str]:
    """Procedure ids with a features file for ``task``, sorted."""
    return _list(data_root, FEATURES_DIR, FEATURES_FILE, task)


def list_tasks(data_root: str | os.PathLike) -> list[str]:
    """Tasks with at least one kinematics file (as recorded), sorted."""
    base = lake_root(data_root) / KINEMATICS_DIR
    if not base.is_dir():
        return []
    tasks = set()
    for file in base.glob(f"{_TASK_COL}=*/{_PROC_COL}=*/{KINEMATICS_FILE}"):
        meta = read_metadata(file)
        raw = meta.get(META_TASK)
        tasks.add(raw.decode() if raw else file.parent.parent.name.split("=", 1)[1])
    return sorted(tasks)
