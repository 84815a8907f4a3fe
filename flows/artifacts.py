"""Fitted model -> warehouse rows, and model artifact files. Pure Python, no Prefect.

The conversion maps TSC's frame indices (rows of each procedure's feature matrix) onto the
procedure's kinematics clock, so the warehouse speaks in ns since the epoch:

- ``transitions``: every transition state with its status; ``cluster_id`` only when kept.
- ``segments``: for each procedure, half-open ``[start_ns, end_ns)`` segments covering the
  procedure's span (``procedures.start_ns`` .. ``procedures.end_ns``); inner boundaries are the
  kept transitions; each ``end_ns`` is the next ``start_ns``; the first segment has no
  ``start_cluster_id``, the last no ``end_cluster_id``.
- ``transition_clusters``: ellipsoids (``state_cov`` row-major) and time intervals in seconds
  from the procedure's start.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.util
import json
import os
import pickle
import uuid
from collections.abc import Collection
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from flows import model_store
from ingest.atomic import atomic_output, atomic_write_bytes
from ingest.paths import path_within, safe_component
from schemas.warehouse import (
    MODELS,
    PRUNED_BY_RHO,
    PRUNED_BY_TRANSIENT_MERGE,
    SEGMENTS,
    TRANSITION_CLUSTERS,
    TRANSITIONS,
)
from tsc.slots import regions
from tsc.types import KEPT

MODELS_DIR = "models"
DATA_ID_FILE = ".tsc-data-id"


@dataclass
class ProcedureClock:
    """How one procedure's feature rows map onto time.

    ``t_ns[i]`` / ``frames[i]`` are the kinematics log time and lake frame index of feature row
    ``i`` (the demo's row ``i`` given to TSC); ``start_ns`` / ``end_ns`` the procedure's span as
    recorded in ``procedures``, ``n_frames`` its lake rows (the last segment's
    ``end_frame``: the model reads every k-th lake row, the span's last frames follow its
    last one).
    """

    procedure_id: str
    start_ns: int
    end_ns: int
    t_ns: np.ndarray
    frames: np.ndarray
    n_frames: int

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64)
        self.frames = np.asarray(self.frames, dtype=np.int64)
        self.n_frames = int(self.n_frames)
        if self.frames.size and self.n_frames <= int(self.frames[-1]):
            raise ValueError(f"procedure {self.procedure_id}: {self.n_frames} lake frames, "
                             f"but a feature row is at frame {int(self.frames[-1])}")
        if self.t_ns.shape != self.frames.shape or self.t_ns.ndim != 1 or not len(self.t_ns):
            raise ValueError(
                f"procedure {self.procedure_id}: t_ns and frames must be equal-length, non-empty "
                f"1-d arrays (got {self.t_ns.shape} and {self.frames.shape})"
            )
        if self.end_ns < self.start_ns:
            raise ValueError(
                f"procedure {self.procedure_id}: end_ns {self.end_ns} before start_ns "
                f"{self.start_ns}"
            )

    def times_s(self) -> np.ndarray:
        """Seconds from the procedure's start of each feature row (TSC's ``times``)."""
        return (self.t_ns - self.start_ns).astype(np.float64) / 1e9


@dataclass
class ModelRows:
    """Warehouse rows of one fitted model, as dicts keyed by ``schemas.warehouse`` columns."""

    model: dict[str, Any]
    clusters: list[dict[str, Any]] = field(default_factory=list)
    transitions: list[dict[str, Any]] = field(default_factory=list)
    segments: list[dict[str, Any]] = field(default_factory=list)


def model_id_for(task: str, params: dict[str, Any], source_sha256s: list[str]) -> str:
    """Deterministic model id: the task plus a digest of the parameters and the sorted
    sha256s of its procedures. Retraining on the same content gives the same id, which makes
    publishing idempotent (a rerun publishes nothing new)."""
    return f"{task}-{content_key(params, source_sha256s)[:16]}"


@functools.cache
def code_version(*modules: str) -> str:
    """sha256 (16 hex) of the source files of ``modules`` (packages or modules, importable
    names). Part of the task cache keys, so a cached result never outlives the code that
    produced it (e.g. a reader fix re-reads a file it had rejected)."""
    h = hashlib.sha256()
    for name in modules:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ModuleNotFoundError(f"no module {name!r} to version")
        origin = Path(spec.origin)
        files = sorted(origin.parent.rglob("*.py")) if origin.name == "__init__.py" else [origin]
        for f in files:
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def content_key(params: dict[str, Any], source_sha256s: list[str]) -> str:
    """sha256 over the canonical JSON of ``params`` and the sorted procedure sha256s."""
    blob = json.dumps({"params": params, "sources": sorted(source_sha256s)}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def _opt_int(v: Any) -> int | None:
    return None if v is None else int(v)


def _recorded(recorded: float | None, shifted: float) -> float:
    # Models pickled before clusters had a recorded window carry None: the shifted one then.
    return shifted if recorded is None else recorded


def transition_row(ts: Any, *, model_id: str, clock: ProcedureClock) -> dict[str, Any]:
    """The ``transitions`` row of one ``TransitionState`` whose ``frame`` is a row of ``clock``.

    Raises ``ValueError`` when the frame is outside the procedure's feature rows (the model and
    the clock disagree)."""
    if not 0 <= ts.frame < len(clock.t_ns):
        raise ValueError(
            f"model {model_id}: transition at row {ts.frame} outside procedure "
            f"{clock.procedure_id}'s {len(clock.t_ns)} feature rows"
        )
    t_ns = int(clock.t_ns[ts.frame])
    return {
        "model_id": model_id,
        "procedure_id": clock.procedure_id,
        "t_ns": t_ns,
        "t_s": (t_ns - clock.start_ns) / 1e9,
        "frame": int(clock.frames[ts.frame]),
        "regime_from": int(ts.regime_from),
        "regime_to": int(ts.regime_to),
        "cluster_id": _opt_int(ts.cluster) if ts.status == KEPT else None,
        "status": ts.status,
    }


def cluster_row(c: Any, *, model_id: str, task: str, thinned: Collection[int] = (),
                slot: tuple[int, int] | None = None) -> dict[str, Any]:
    """The ``transition_clusters`` row of one fitted ``tsc.TransitionCluster``; ``thinned``:
    the ids the transient merge left under rho (the model's ``thinned_clusters_``);
    ``slot``: (region, 1-based visit rank) when it is a slot (:func:`slot_ranks`)."""
    pruned_by = None
    if c.pruned:
        pruned_by = PRUNED_BY_TRANSIENT_MERGE if c.cluster_id in thinned else PRUNED_BY_RHO
    return {
        "model_id": model_id,
        "cluster_id": int(c.cluster_id),
        "task": task,
        "state_mean": [float(v) for v in np.ravel(c.state_mean)],
        "state_cov": [float(v) for v in np.ravel(np.asarray(c.state_cov), order="C")],
        # recorded time (seconds from the procedure's start, like transitions.t_s), not
        # the loop-compaction-shifted clock of time_lo/time_hi that segment() tests against
        "time_lo_s": float(_recorded(c.time_lo_recorded, c.time_lo)),
        "time_hi_s": float(_recorded(c.time_hi_recorded, c.time_hi)),
        "n_transitions": int(c.n_transitions),
        "n_procedures": int(c.n_demos),
        "pruned": bool(c.pruned),
        "pruned_by": pruned_by,
        "slot_region": None if slot is None else slot[0],
        "slot_rank": None if slot is None else slot[1],
    }


def slot_ranks(clusters: Any) -> dict[int, tuple[int, int]]:
    """cluster id -> (region, visit rank from 1) of every slot among a model's clusters
    (``tsc.slots.regions``, kept and pruned alike: a rank says which visit, not which kept);
    a region is named by the cluster id of its first slot."""
    return {c.cluster_id: (int(slots[0].cluster_id), rank)
            for slots in regions(clusters).values()
            for rank, c in enumerate(slots, start=1)}


def model_to_rows(
    model: Any,
    *,
    model_id: str,
    task: str,
    params: dict[str, Any],
    clocks: list[ProcedureClock],
    trained_at: datetime | None = None,
) -> ModelRows:
    """Convert a fitted ``TransitionStateClustering`` into warehouse rows.

    ``clocks[i]`` describes demo ``i`` of the fit; ``trained_at`` None: the warehouse stamps
    the time it publishes the model. Raises ``ValueError`` when the model and the
    clocks disagree (a transition frame outside its procedure's feature rows).
    """
    if len(clocks) != len(model.transitions_):
        raise ValueError(
            f"model {model_id}: fitted on {len(model.transitions_)} demos but "
            f"{len(clocks)} procedure clocks given"
        )
    thinned = set(getattr(model, "thinned_clusters_", ()))  # absent in older model files
    slots = slot_ranks(model.clusters_)
    clusters = [cluster_row(c, model_id=model_id, task=task, thinned=thinned,
                            slot=slots.get(c.cluster_id))
                for c in model.clusters_]
    transitions: list[dict[str, Any]] = []
    kept_by_demo: list[list[tuple[int, int | None]]] = [[] for _ in clocks]
    for ts in model.transition_states_:
        row = transition_row(ts, model_id=model_id, clock=clocks[ts.demo])
        transitions.append(row)
        if ts.status == KEPT:
            kept_by_demo[ts.demo].append((ts.frame, row["cluster_id"]))
    segments: list[dict[str, Any]] = []
    for clock, kept in zip(clocks, kept_by_demo, strict=True):
        segments += procedure_segments(model_id, task, clock, kept)
    n_clusters = sum(1 for c in model.clusters_ if not c.pruned)
    model_row = {
        "model_id": model_id,
        "task": task,
        "trained_at": trained_at,
        "is_current": True,
        "params": json.dumps(params, sort_keys=True),
        "n_procedures": len(clocks),
        "n_regimes": int(model.n_regimes_),
        "n_transition_clusters": n_clusters,
        "empty_reason": getattr(model, "empty_reason_", None),
        "n_procedures_without_transitions": sum(1 for kept in kept_by_demo if not kept),
        "clock_reference_procedure": _clock_reference(model, clocks),
    }
    _check_columns(model_row, clusters, transitions, segments)
    return ModelRows(model_row, clusters, transitions, segments)


def _clock_reference(model: Any, clocks: list[ProcedureClock]) -> str | None:
    """The procedure ``model``'s aligned clock is the timeline of, or None (the duration's
    clock, or a model file written before it)."""
    demo = getattr(model, "clock_reference_demo_", None)
    return None if demo is None else clocks[int(demo)].procedure_id


def procedure_segments(
    model_id: str, task: str, clock: ProcedureClock, kept: list[tuple[int, int | None]]
) -> list[dict[str, Any]]:
    """Segments of one procedure from its kept transitions ``(row, cluster)``.

    Boundaries that would give an empty segment (a transition at the procedure's first or last
    instant, or two at the same instant) are merged so every segment has positive length.
    """
    bounds: list[tuple[int, int, int | None]] = []  # (t_ns, kinematics frame, cluster)
    for row, cluster in sorted(kept, key=lambda rc: rc[0]):
        t = int(clock.t_ns[row])
        if t <= clock.start_ns or t >= clock.end_ns or (bounds and t <= bounds[-1][0]):
            continue
        bounds.append((t, int(clock.frames[row]), cluster))
    starts = [(clock.start_ns, int(clock.frames[0]), None), *bounds]
    ends = [*bounds, (clock.end_ns, clock.n_frames, None)]
    rows = []
    for i, (s, e) in enumerate(zip(starts, ends, strict=True)):
        rows.append(
            {
                "model_id": model_id,
                "procedure_id": clock.procedure_id,
                "task": task,
                "segment_index": i,
                "start_ns": s[0],
                "end_ns": e[0],
                "start_frame": s[1],
                "end_frame": e[1],
                "duration_s": (e[0] - s[0]) / 1e9,
                "start_cluster_id": s[2],
                "end_cluster_id": e[2],
            }
        )
    return rows


def _check_columns(model_row, clusters, transitions, segments) -> None:
    # The row dicts must carry exactly the contract columns: a drift here is a bug, not data.
    for table, rows in (
        (MODELS, [model_row]), (TRANSITION_CLUSTERS, clusters),
        (TRANSITIONS, transitions), (SEGMENTS, segments),
    ):
        for r in rows[:1]:
            if list(r) != table.column_names:
                raise AssertionError(f"{table.name} row keys {list(r)} != {table.column_names}")


def data_root_id(data_root: str | os.PathLike[str]) -> str:
    """A random id stored in the data root (created on first use). Cache keys use it instead
    of the root's path, so results never leak between data roots and survive a move."""
    root = Path(data_root)
    root.mkdir(parents=True, exist_ok=True)
    path = root / DATA_ID_FILE
    try:
        return path.read_text().strip()
    except FileNotFoundError:
        value = uuid.uuid4().hex
        # atomic create-if-absent: of concurrent creators exactly one wins
        with contextlib.suppress(FileExistsError):
            atomic_write_bytes(path, value.encode(), exclusive=True, within=root)
        return path.read_text().strip()


# --- model artifact files ------------------------------------------------------------------

#: Set to 1 to load model files pickled by tsc-pipeline before model files were ``.npz``
#: (a pickle can run code when loaded: only for files you trust). Off by default.
ALLOW_PICKLE_ENV = "TSC_ALLOW_PICKLE_MODELS"
LEGACY_SUFFIX = ".pkl"


def model_path(data_root: str | os.PathLike[str], task: str, model_id: str) -> Path:
    """``<data>/models/<task>/<model_id>.npz``, both names through the one sanitiser
    (:func:`ingest.paths.safe_component`) and the result checked to lie under the data root:
    a task named ``../../x`` cannot choose where a model file goes."""
    path = (Path(data_root) / MODELS_DIR / safe_component(task, "task")
            / f"{safe_component(model_id, 'model_id')}{model_store.SUFFIX}")
    return path_within(data_root, path, "the data root")


def save_model_atomic(path: str | os.PathLike[str], artifact: dict[str, Any],
                      *, within: str | os.PathLike[str] | None = None) -> Path:
    """Store ``artifact`` at ``path`` in the ``.npz`` + JSON format of
    :mod:`flows.model_store` (no pickle), atomically: a temp file in the same folder, fsync,
    then ``os.replace``, so a reader (or a run killed half-way) never sees a partial file.
    A value the format cannot hold raises :class:`flows.model_store.ModelFormatError` before
    anything is written. ``within``: the root the file must stay in (the data root)."""
    path = Path(path)
    encoded = model_store.encode_artifact(artifact)  # fails before any file is touched
    with atomic_output(path, within=within) as fh:
        model_store.write_encoded(fh, encoded)
    return path


def _pickles_allowed(allow: bool | None) -> bool:
    if allow is not None:
        return allow
    return os.environ.get(ALLOW_PICKLE_ENV, "").strip().lower() in ("1", "true", "yes")


def _load_legacy_pickle(path: Path, allow: bool | None) -> dict[str, Any]:
    if not _pickles_allowed(allow):
        raise model_store.ModelFormatError(
            f"model file {path} is a pickle from an older tsc-pipeline; pickles can run code "
            "when loaded, so they are not read by default. Retrain (the next `tsc-pipeline "
            f"run` refits every task after an upgrade), or set {ALLOW_PICKLE_ENV}=1 to load "
            "pickle models you trust")
    try:
        with path.open("rb") as fh:
            return pickle.load(fh)
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError) as exc:
        raise ValueError(f"model artifact {path} is not a readable model: {exc}") from exc


def load_model(path: str | os.PathLike[str], *, model_id: str | None = None,
               allow_pickle: bool | None = None) -> dict[str, Any]:
    """Read a model artifact written by :func:`save_model_atomic`.

    A ``.pkl`` (the format before ``.npz``, also looked for beside a missing ``.npz``) is
    read only when ``allow_pickle`` is true, or, when it is None, when the environment sets
    ``TSC_ALLOW_PICKLE_MODELS=1``; otherwise it is refused with a message saying so.
    ``model_id``: the model the file must hold (a valid file of another model, copied or
    renamed over it, is refused). ``FileNotFoundError`` when neither exists; ``ValueError``
    (``ModelFormatError``) naming the file for anything unreadable."""
    path = Path(path)
    legacy = path if path.suffix == LEGACY_SUFFIX else path.with_suffix(LEGACY_SUFFIX)
    if path.suffix == LEGACY_SUFFIX or (not path.exists() and legacy.is_file()):
        if not legacy.is_file():
            raise FileNotFoundError(f"model artifact {path} does not exist")
        artifact = _load_legacy_pickle(legacy, allow_pickle)
    else:
        artifact = model_store.read_artifact(path)
    if not isinstance(artifact, dict) or "model" not in artifact:
        raise ValueError(f"model artifact {path} is not a tsc-pipeline model artifact")
    _check_model_id(path, artifact.get("model_id"), model_id)
    return artifact


def _check_model_id(path: Path, held: Any, model_id: str | None) -> None:
    """ModelFormatError when the file ``path`` holds another model than ``model_id``."""
    if model_id is not None and held is not None and held != model_id:
        raise model_store.ModelFormatError(
            f"model file {path} holds model {held!r}, not {model_id!r} (copied or renamed "
            "over it?)")


def model_file_problem(data_root: str | os.PathLike[str], task: str,
                       model_id: str) -> str | None:
    """Why the model file of ``model_id`` cannot be used (missing, damaged, another
    model's), or None: what a run checks of each current model, so that a lost or damaged
    file is fitted again instead of failing every ``segment``. The archive is checked
    (:func:`flows.model_store.check_artifact`), not decoded; an older ``.pkl`` beside a
    missing ``.npz`` is loaded as :func:`load_model` would."""
    path = model_path(data_root, task, model_id)
    try:
        if path.is_file():
            _check_model_id(path, model_store.check_artifact(path), model_id)
        else:
            load_model(path, model_id=model_id)
    except (FileNotFoundError, ValueError) as exc:
        return str(exc)
    return None
