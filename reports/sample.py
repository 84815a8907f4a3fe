"""A small real data root for the reports' tests: simulated recordings -> lake -> TSC -> warehouse.

Does what ``tsc-pipeline run`` does (ingest, features, fit, artifact, publish) with the same
functions but without Prefect, so the report/evaluate/segment/export tests run in seconds.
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
from flows.artifacts import (
    ProcedureClock,
    model_id_for,
    model_path,
    model_to_rows,
    save_model_atomic,
)
from ingest import features as F
from ingest import lake, pipeline
from ingest.writer import DEFAULT_START_NS, write_demo
from schemas.lake import FRAME, T_NS, T_S
from tsc import TransitionStateClustering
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
    # As the features flow: TSC on the model-rate rows when params name a model rate.
    tables = {r["procedure_id"]: F.model_rows(lake.read_kinematics(root, task, r["procedure_id"]),
                                              params.get("model_rate_hz"))
              for r in procs}
    mats, scaler = F.build_task_features(tables)
    demos_x, clocks = [], []
    for r in procs:
        pid, kin = r["procedure_id"], tables[r["procedure_id"]]
        F.write_features(root, task, pid, mats[pid], scaler.columns,
                         kin.column(T_NS).to_numpy(), kin.column(T_S).to_numpy(),
                         frame=kin.column(FRAME).to_numpy())
        ff = F.read_features(root, task, pid)
        demos_x.append(ff.X)
        clocks.append(ProcedureClock(pid, int(r["start_ns"]), int(r["end_ns"]), ff.t_ns,
                                     ff.frame))
    known = TransitionStateClustering().get_params()
    est = TransitionStateClustering(**{k: v for k, v in params.items() if k in known})
    est.fit(demos_x, times=[c.times_s() for c in clocks])
    model_id = model_id_for(task, params, [r["source_sha256"] for r in procs])
    rows = model_to_rows(est, model_id=model_id, task=task, params=params, clocks=clocks)
    save_model_atomic(model_path(root, task, model_id), {
        "model": est, "standardizer": scaler.to_dict(), "task": task, "model_id": model_id,
        "params": params, "procedure_ids": [r["procedure_id"] for r in procs],
    }, within=root)
    with warehouse.writer(root) as con:
        warehouse.publish_model(con, rows.model, rows.clusters, rows.transitions,
                                rows.segments, [r["procedure_id"] for r in procs])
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
