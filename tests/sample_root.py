"""A small real data root for the reports' tests: simulated recordings -> lake -> TSC -> warehouse.

Does what ``tsc-pipeline run`` does (ingest, features, fit, artifact, publish) with the run's
own task functions (``build_task_features.fn``, ``fit_task_model.fn``: no Prefect), so the
report/evaluate/segment/export tests run in seconds on what a run would have written.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import warehouse
from flows.artifacts import data_root_id
from flows.features_flow import build_task_features
from flows.training_flow import fit_task_model
from ingest import pipeline
from ingest.writer import DEFAULT_START_NS, write_demo
from tsc.synthetic import simulate_task

_HOUR_NS = 3600 * 1_000_000_000


@dataclass
class SampleRoot:
    """What :func:`build_sample_root` made."""

    data_root: Path
    task: str
    model_id: str
    recordings: list[Path] = field(default_factory=list)  # ingested and trained on
    held_out: list[Path] = field(default_factory=list)  # written, not ingested


def build_sample_root(
    data_root: str | os.PathLike[str],
    task: str = "suturing",
    n_train: int = 6,
    n_held_out: int = 1,
    seed: int = 0,
    params: dict | None = None,
) -> SampleRoot:
    """Write ``n_train + n_held_out`` simulated recordings under ``<root>/recordings``, ingest
    and train on the first ``n_train``, publish the model; the rest are left for ``segment``."""
    root = Path(data_root)
    rec_dir = root / "recordings"
    rec_dir.mkdir(parents=True, exist_ok=True)
    demos = simulate_task(task, n_train + n_held_out, seed=seed)
    paths = []
    for i, demo in enumerate(demos):
        paths.append(write_demo(rec_dir / f"{demo.procedure_id}.mcap", demo,
                                start_ns=DEFAULT_START_NS + i * _HOUR_NS, seed=seed + i))
    train, held = paths[:n_train], paths[n_train:]
    procs = []
    with warehouse.writer(root) as con:
        for p in train:
            out = pipeline.ingest_file(p, root, known_sha256s=set(), known_procedures={})
            if not out.ingested:
                raise RuntimeError(f"{p}: sample recording not ingested: {out.message}")
            warehouse.record_procedure(con, out.procedure_row, out.details_row)
            procs.append(out.procedure_row)
    procs.sort(key=lambda r: r["procedure_id"])
    params = dict(params or {"rho": 0.8, "delta": 1.0, "random_state": 0})
    rate = params.get("model_rate_hz")
    feats = build_task_features.fn(str(root), task, [r["procedure_id"] for r in procs],
                                   *([] if rate is None else [float(rate)]))
    fitted = fit_task_model.fn(str(root), data_root_id(str(root)), task, procs, params,
                               feats.standardizer)
    rows = fitted.rows
    with warehouse.writer(root) as con:
        warehouse.publish_model(con, rows.model, rows.clusters, rows.transitions,
                                rows.segments, fitted.procedure_ids)
    model_id = fitted.model_id
    return SampleRoot(root, task, model_id, train, held)


_CACHE: dict[tuple, SampleRoot] = {}


def sample_root_copy(dest: str | os.PathLike[str], **kwargs: Any) -> SampleRoot:
    """A private copy at ``dest`` of a sample root built once per process (tests share the
    ~10 s build). Recordings stay in the cached build: ``procedures.source_uri`` points there."""
    key = tuple(sorted(kwargs.items()))
    if key not in _CACHE:
        tmp = Path(tempfile.mkdtemp(prefix="tsc-sample-"))
        atexit.register(shutil.rmtree, tmp, ignore_errors=True)
        _CACHE[key] = build_sample_root(tmp / "data", **kwargs)
    src = _CACHE[key]
    dest = Path(dest)
    shutil.copytree(src.data_root, dest, ignore=shutil.ignore_patterns(".run.lock"))
    return SampleRoot(dest, src.task, src.model_id, list(src.recordings), list(src.held_out))
