"""The product as a user runs it on a JIGSAWS folder, and what the run left behind.

1. :func:`layout_counts`: what the release folder holds (trials with kinematics, with a
   transcription, empty files...), read from the file names only;
2. :func:`import_recordings`: the product's importer (``ingest.jigsaws.import_jigsaws``, what
   ``tsc-pipeline import-jigsaws`` calls), optionally on a subset of tasks / trials;
3. :func:`run_pipeline`: ``tsc-pipeline run <recordings> --data DIR`` in a child process with
   the environment of ``Makefile`` / ``.ci/run`` (no telemetry, Prefect's ephemeral server
   with a long start-up timeout, a private ``PREFECT_HOME``): wall time, the peak RSS of the
   largest process of the run (``getrusage(RUSAGE_CHILDREN)``), the per-task training times
   from its progress lines;
4. :func:`tsc_result`: per task, the current model and its per-procedure labels, read with
   ``warehouse`` and ``reports.evaluate`` as ``tsc-pipeline evaluate`` reads them.
"""

from __future__ import annotations

import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import warehouse
from ingest.jigsaws import ImportResult, import_jigsaws, task_name
from reports.evaluate import ProcedureLabels, load_procedure_labels
from schemas.warehouse import MODELS
from warehouse import reads

PIPELINE_ENV: dict[str, str] = {
    "DO_NOT_TRACK": "1",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "120",
}
_PROGRESS = re.compile(r"^\[tsc-pipeline\s+(?P<t>[\d.]+)s\] train: (?P<task>[^\s:]+)"
                       r"(?P<rest>.*)$")


@dataclass
class TaskLayout:
    """What one task folder of the release holds."""

    task: str  # product task name (suturing)
    kinematics: int = 0  # kinematics/AllGestures/*.txt
    empty_kinematics: int = 0  # of those, empty files
    transcriptions: int = 0  # transcriptions/*.txt
    both: int = 0  # trials with a non-empty kinematics file and a transcription
    kinematics_only: int = 0  # non-empty kinematics, no transcription (imported unannotated)
    transcription_only: int = 0  # a transcription whose kinematics file is missing
    meta_file: bool = False


def _task_dirs(root: Path, tasks: Sequence[str] | None) -> list[Path]:
    dirs = sorted(p for p in root.iterdir() if (p / "kinematics" / "AllGestures").is_dir())
    if tasks:
        wanted = {t.lower() for t in tasks}
        dirs = [d for d in dirs if d.name.lower() in wanted or task_name(d.name) in wanted]
    return dirs


def layout_counts(root: str | os.PathLike, tasks: Sequence[str] | None = None
                  ) -> list[TaskLayout]:
    """Per task folder of a JIGSAWS layout: counts of its files (see :class:`TaskLayout`)."""
    out = []
    for d in _task_dirs(Path(root), tasks):
        kin = {p.stem: p for p in (d / "kinematics" / "AllGestures").glob("*.txt")}
        tr = {p.stem for p in (d / "transcriptions").glob("*.txt")}
        full = {k for k, p in kin.items() if p.stat().st_size > 0}
        out.append(TaskLayout(
            task=task_name(d.name), kinematics=len(kin), empty_kinematics=len(kin) - len(full),
            transcriptions=len(tr), both=len(full & tr), kinematics_only=len(full - tr),
            transcription_only=len(tr - set(kin)),
            meta_file=(d / f"meta_file_{d.name}.txt").is_file()))
    return out


def subset_layout(src: str | os.PathLike, dst: str | os.PathLike,
                  tasks: Sequence[str] | None = None, limit: int | None = None) -> Path:
    """A JIGSAWS layout of symbolic links under ``dst``: the chosen task folders (all by
    default) and, with ``limit``, only their first ``limit`` kinematics files (by name)."""
    src, dst = Path(src), Path(dst)
    for d in _task_dirs(src, tasks):
        out = dst / d.name
        (out / "kinematics" / "AllGestures").mkdir(parents=True, exist_ok=True)
        (out / "transcriptions").mkdir(exist_ok=True)
        kin = sorted((d / "kinematics" / "AllGestures").glob("*.txt"))[:limit]
        for p in kin:
            (out / "kinematics" / "AllGestures" / p.name).symlink_to(p.resolve())
            t = d / "transcriptions" / p.name
            if t.is_file():
                (out / "transcriptions" / p.name).symlink_to(t.resolve())
        for meta in d.glob("meta_file_*.txt"):
            (out / meta.name).symlink_to(meta.resolve())
    return dst


def import_recordings(jigsaws_dir: str | os.PathLike, out_dir: str | os.PathLike
                      ) -> tuple[ImportResult, float]:
    """The product's importer on the layout; its result and wall time (s)."""
    t0 = time.perf_counter()
    result = import_jigsaws(jigsaws_dir, out_dir)
    return result, time.perf_counter() - t0


@dataclass
class PipelineRun:
    """One ``tsc-pipeline run`` in a child process."""

    command: list[str]
    returncode: int
    elapsed_s: float
    peak_rss_mb: float  # the largest single process of the run (RUSAGE_CHILDREN ru_maxrss)
    stdout: str
    stderr: str
    train_s: dict[str, float] = field(default_factory=dict)  # task -> training time (s)

    @property
    def flow_s(self) -> float:
        """The run's own "time taken" (its summary): the flows, without Prefect's server
        start-up and shutdown; NaN if the summary does not say."""
        m = re.search(r"^time taken\s+([\d.]+)\s*s", self.stdout, re.MULTILINE)
        return float(m.group(1)) if m else float("nan")


def training_times(progress: str) -> dict[str, float]:
    """task -> seconds from "train: <task> on N procedures" to the next "train: <task>: ..."
    progress line (the fit and publish); tasks whose lines are missing are left out."""
    start: dict[str, float] = {}
    out: dict[str, float] = {}
    for line in progress.splitlines():
        m = _PROGRESS.match(line.strip())
        if not m:
            continue
        t, task, rest = float(m["t"]), m["task"], m["rest"]
        if rest.startswith(" on "):
            start[task] = t
        elif rest.startswith(":") and task in start:
            out[task] = t - start.pop(task)
    return out


def run_pipeline(recordings: str | os.PathLike, data_root: str | os.PathLike,
                 prefect_api_url: str | None = None) -> PipelineRun:
    """``python -m flows.cli run RECORDINGS --data DATA`` with the product's defaults, on
    Prefect's ephemeral server (a user's ``PREFECT_API_URL`` is ignored) unless
    ``prefect_api_url`` names a running server (the tests' session server)."""
    cmd = [sys.executable, "-m", "flows.cli", "run", str(recordings), "--data", str(data_root)]
    with tempfile.TemporaryDirectory(prefix="jigsaws-bench-prefect-") as home:
        env = {**os.environ, **PIPELINE_ENV, "PREFECT_HOME": home}
        env.pop("PREFECT_API_URL", None)
        if prefect_api_url:
            env["PREFECT_API_URL"] = prefect_api_url
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
        elapsed = time.perf_counter() - t0
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss  # KiB on Linux
    return PipelineRun(cmd, proc.returncode, elapsed, peak_kb / 1024, proc.stdout, proc.stderr,
                       training_times(proc.stderr))


@dataclass
class TSCResult:
    """One task's current model as the warehouse holds it."""

    task: str
    model: dict[str, Any]  # the models row
    cluster_windows: dict[int, tuple[float, float]]  # kept clusters: recorded time window
    n_clusters_all: int  # kept and pruned
    procedures: list[ProcedureLabels]  # every procedure the model segmented
    # per procedure id, the times (s from its start) of every transition found, before
    # pruning: what the regime model's change points offered the clustering
    candidate_times_s: dict[str, np.ndarray] = field(default_factory=dict)

    def candidates(self) -> list[np.ndarray]:
        """:attr:`candidate_times_s` in the order of :attr:`procedures`."""
        return [self.candidate_times_s.get(p.procedure_id, np.empty(0))
                for p in self.procedures]

    @property
    def extra(self) -> dict[str, Any]:
        """Columns of the models row beyond the contract's (e.g. why a model kept nothing)."""
        known = set(MODELS.column_names)
        return {k: v for k, v in self.model.items() if k not in known and v is not None}


def tsc_result(data_root: str | os.PathLike, task: str) -> TSCResult | None:
    """``task``'s current model and its per-procedure labels; None without a model."""
    with warehouse.reader(Path(data_root)) as con:
        model = warehouse.current_model(con, task)
        if model is None:
            return None
        model_id = str(model["model_id"])
        clusters = reads.model_clusters(con, model_id)
        procs = load_procedure_labels(con, data_root, model_id, task).procedures
        found: dict[str, list[float]] = {}
        for t in reads.model_transitions(con, model_id):
            found.setdefault(str(t["procedure_id"]), []).append(float(t["t_s"]))
    windows = {int(c["cluster_id"]): (float(c["time_lo_s"]), float(c["time_hi_s"]))
               for c in clusters if not c["pruned"]}
    candidates = {pid: np.sort(np.array(v)) for pid, v in found.items()}
    return TSCResult(task, dict(model), windows, len(clusters), procs, candidates)
