"""The whole pipeline at fleet scale: a first full run, a night with nothing new, a night
with 1 % new recordings.

    .venv/bin/python benchmarks/fleet.py --per-task 100          # 300 recordings
    .venv/bin/python benchmarks/fleet.py --per-task 1000         # the issue's 3,000 fleet

Recordings: ``flows.demo.write_demo_recordings`` (simulated suturing, needle passing and
circle cutting, ~5 MB each), ``--per-task`` per task with seed 0, plus 1 % more per task
(at least one) with seed 1 for the third night. They are written once under ``--recordings``
(one writer process per task) and reused by later runs of this script; the data root is
fresh for every run of the script. Each night is ``flows.nightly.run_pipeline`` in a fresh
process: a trivial Prefect flow runs first, so Prefect's start-up (the ephemeral API server)
is timed apart from the night; then the night's wall time, the time inside each stage's flow
(ingest, features, training), and the process's peak RSS (``ru_maxrss``; the Prefect server
is another process). Writes ``benchmarks/results/fleet.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RESULTS = ROOT / "benchmarks" / "results" / "fleet.md"
TASKS = ("suturing", "needle_passing", "circle_cutting")


def _write_task(out: str, n: int, task: str, seed: int) -> int:
    from flows.demo import write_demo_recordings

    return len(write_demo_recordings(out, n, tasks=(task,), seed=seed, bad_files=False))


def recordings(base: Path, per_task: int) -> tuple[list[Path], list[Path]]:
    """(the fleet's folders, the 1 % new folders), written unless already complete."""
    extra = max(1, math.ceil(per_task / 100))
    jobs = [(base / f"fleet{per_task}" / t, per_task, t, 0) for t in TASKS]
    jobs += [(base / f"new{extra}" / t, extra, t, 1) for t in TASKS]
    todo = [j for j in jobs if len(list(j[0].rglob("*.mcap"))) != j[1]]
    if todo:
        print(f"writing {sum(j[1] for j in todo)} recordings under {base}", flush=True)
        for d, *_ in todo:
            shutil.rmtree(d, ignore_errors=True)
        with ProcessPoolExecutor(max_workers=min(2, len(todo))) as pool:
            list(pool.map(_write_task, *zip(*[(str(d), n, t, s) for d, n, t, s in todo],
                                            strict=True)))
    return [j[0] for j in jobs[:3]], [j[0] for j in jobs[3:]]


def night(data: str, paths: list[str]) -> dict:
    """One night in this process (run as a child): Prefect start-up, then the pipeline."""
    from prefect import flow

    import flows.nightly as nightly

    t0 = time.perf_counter()
    flow(name="warm-up")(lambda: None)()
    startup = time.perf_counter() - t0
    # Prefect's own cost of a night that does nothing: a flow run with one sub-flow run (the
    # nightly flow and its ingest flow), measured on no-op flows.
    inner = flow(name="noop-sub")(lambda: None)
    t0 = time.perf_counter()
    flow(name="noop-night")(lambda: inner())()
    flow_runs = time.perf_counter() - t0
    stages: dict[str, float] = {}

    def timed(name: str, run: Callable[..., object]) -> Callable[..., object]:
        """``run``, its calls' wall time summed into ``stages[name]``."""

        def call(*a: object, **k: object) -> object:
            s = time.perf_counter()
            try:
                return run(*a, **k)
            finally:
                stages[name] = stages.get(name, 0.0) + time.perf_counter() - s
        return call

    class Timed:
        """A stage's flow: each ``with_options`` run timed into ``stages``."""

        def __init__(self, f: object, name: str) -> None:
            self.f, self.name = f, name

        def with_options(self, **kw: object) -> object:
            return timed(self.name, self.f.with_options(**kw))

    for attr, name in (("ingest_flow", "ingest"), ("features_flow", "features"),
                       ("training_flow", "training")):
        setattr(nightly, attr, Timed(getattr(nightly, attr), name))
    # Scoring the published models: a step of the night, not a flow.
    nightly._evaluate = timed("evaluation", nightly._evaluate)
    t0 = time.perf_counter()
    summary = nightly.run_pipeline(paths, data)
    wall = time.perf_counter() - t0
    return {"startup_s": startup, "flow_runs_s": flow_runs, "night_s": wall, "stages": stages,
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
            "ingested": len(summary.ingested) + len(summary.salvaged),
            "skipped": len(summary.skipped), "retrained": summary.tasks_retrained,
            "ok": summary.ok}


def run_night(data: Path, paths: list[Path]) -> dict:
    env = dict(os.environ, DO_NOT_TRACK="1", PREFECT_SERVER_ANALYTICS_ENABLED="false",
               PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS="120")
    cmd = [sys.executable, __file__, "--child", str(data), *map(str, paths)]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode:
        sys.stderr.write(out.stderr[-4000:])
        raise SystemExit(f"night failed: {out.returncode}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["process_s"] = time.perf_counter() - t0
    return r


def table(rows: list[tuple[str, dict]]) -> list[str]:
    lines = ["| night | recordings ingested | tasks retrained | Prefect start-up s | "
             "night s | ingest s | features s | training s | evaluation s | "
             "no-op flow + sub-flow s | peak RSS MiB | process s |",
             "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, r in rows:
        st = r["stages"]
        lines.append(
            f"| {name} | {r['ingested']} | {', '.join(r['retrained']) or '-'} | "
            f"{r['startup_s']:.1f} | {r['night_s']:.1f} | {st.get('ingest', 0):.1f} | "
            f"{st.get('features', 0):.1f} | {st.get('training', 0):.1f} | "
            f"{st.get('evaluation', 0):.1f} | {r['flow_runs_s']:.1f} | "
            f"{r['peak_rss_mib']:.0f} | {r['process_s']:.1f} |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-task", type=int, default=100)
    ap.add_argument("--recordings", type=Path,
                    default=Path(tempfile.gettempdir()) / "tsc_fleet_recordings")
    ap.add_argument("--data", type=Path, default=None, help="data root (default: a temp dir)")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        print(json.dumps(night(args.child[0], args.child[1:])))
        return 0
    fleet, new = recordings(args.recordings, args.per_task)
    data = args.data or Path(tempfile.mkdtemp(prefix="tsc-fleet-data-"))
    # One Prefect home for the three nights, as a server keeps its own between nights.
    os.environ.setdefault("PREFECT_HOME", tempfile.mkdtemp(prefix="prefect-fleet-"))
    shutil.rmtree(data, ignore_errors=True)
    rows = []
    for name, paths in (("first full run", fleet), ("nothing new", fleet),
                        ("1 % new", fleet + new)):
        r = run_night(data, paths)
        rows.append((name, r))
        print(table(rows)[-1], flush=True)
    first, empty, one = (r for _, r in rows)
    n = 3 * args.per_task
    lines = [
        "# The whole pipeline at fleet scale",
        "",
        f"Command: `.venv/bin/python benchmarks/fleet.py --per-task {args.per_task}` "
        f"({n:,} recordings, {len(TASKS)} tasks; the 1 % night adds "
        f"{rows[2][1]['ingested']} recordings).",
        f"Machine: {platform.machine()}, Python {platform.python_version()}, "
        f"{len(os.sched_getaffinity(0))} cores (shared with other jobs: wall times are noisy).",
        "",
        *table(rows),
        "",
        f"- 1 % new night / first full run: **{one['night_s'] / first['night_s']:.1%}** "
        f"(night wall time, Prefect's start-up excluded; target < 25 %).",
        f"- Night with nothing new: **{empty['night_s']:.1f} s** beyond Prefect's start-up "
        f"({empty['startup_s']:.1f} s), of which Prefect's flow-run machinery for its two "
        f"flow runs ~{empty['flow_runs_s']:.1f} s (no-op flows), so "
        f"**{max(empty['night_s'] - empty['flow_runs_s'], 0):.1f} s** of the pipeline's own "
        f"work (target < 3 s).",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines[-4:]))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
