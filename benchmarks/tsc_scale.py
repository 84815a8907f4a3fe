"""How a whole TSC fit scales with the number of procedures (nightly retraining budget).

    .venv/bin/python benchmarks/tsc_scale.py --quick            # 100 / 200 / 400, minutes
    .venv/bin/python benchmarks/tsc_scale.py                    # 1,000 / 2,000 / 5,000 / 10,000
    .venv/bin/python benchmarks/tsc_scale.py --params pipeline --demos 1000 2000
    .venv/bin/python benchmarks/tsc_scale.py --shape 8x1000 --demos 5000 10000
    .venv/bin/python benchmarks/tsc_scale.py --demos 1000 2000 --before-src /path/to/old/checkout

Data: simulated suturing (``tsc.synthetic.simulate_task``, the 14 features of
``benchmarks/dpgmm.py``, about 2,000 frames each; ``--shape 8x1000``: per arm position and jaw,
about 1,000 frames). Simulating one procedure takes ~0.3 s, so a pool of ``--pool`` distinct
procedures is simulated once (cached under ``--cache``); a fleet of n procedures is n copies of
pool procedures (procedure i of pool procedure i mod pool), each resampled to its own random
speed (0.85-1.15x, truth resampled with it), so no two procedures are equal; beyond the pool's
size, procedures repeat the pool's motions at other speeds.

Per size: the wall time of ``TransitionStateClustering(random_state=0, **params).fit``,
t(n) / t(previous n) beside n / previous n, the peak memory the fit allocates beyond its input
(``--memory trace``: tracemalloc, which numpy reports to, in a second, traced fit, as tracing
slows numpy-heavy code; ``--memory rss``: each size in a fresh process, its RSS high-water mark
beyond what it held before the fit, one untraced fit; ``none``), and the boundary F1 of the
kept transitions against the simulator's true transitions at +-1 s (all procedures, and the
pool's own). ``--params``: ``paper`` (the estimator's defaults) or ``pipeline``
(``flows.training_flow.PRODUCT_TSC_PARAMS`` with rho 0.5, delta 0.05: per-procedure PELT
change points; their share of the fit is printed, summed over the fit's worker threads).
The fit labels n(t) on ``tsc.parallel.default_workers()`` threads (``TSC_WORKERS=1``: one);
``fit CPU s`` is the process's CPU time over all its threads. ``--before-src DIR``: the same
fits, in a subprocess, with the ``tsc`` package of another checkout (the code before a
change), side by side.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if os.environ.get("TSC_SCALE_SRC"):  # --before-src: another checkout's tsc
    sys.path.insert(0, os.environ["TSC_SCALE_SRC"])
else:
    sys.path.insert(0, str(ROOT))
sys.path.insert(1, str(Path(__file__).resolve().parent))

from dpgmm import demo_features  # noqa: E402

import tsc  # noqa: E402
import tsc.changepoints  # noqa: E402
from tsc import TransitionStateClustering  # noqa: E402
from tsc.metrics import boundary_scores  # noqa: E402
from tsc.synthetic import simulate_task  # noqa: E402

SHAPES = {"14x2000": (2000, None), "8x1000": (1000, [0, 1, 2, 4, 7, 8, 9, 11])}
# The 14 columns' names (benchmarks/dpgmm.py's order), for the pipeline's gripper weights.
_NAMES = [f"{arm}_{c}" for arm in ("psm1", "psm2")
          for c in ("x", "y", "z", "angle", "jaw", "grasp", "penetration")]


def params_for(name: str, shape: str) -> dict:
    """``paper``: the estimator's defaults. ``pipeline``: what the training flow fits with
    (``flows.training_flow``: its TSC parameters, rho, delta and the change-point weights of
    the columns)."""
    if name == "paper":
        return {}
    from flows.defaults import DEFAULT_DELTA, DEFAULT_RHO
    from flows.training_flow import PRODUCT_TSC_PARAMS
    from ingest.features import changepoint_weights

    cols = SHAPES[shape][1]
    names = _NAMES if cols is None else [_NAMES[c] for c in cols]
    return {**PRODUCT_TSC_PARAMS, "rho": DEFAULT_RHO, "delta": DEFAULT_DELTA,
            "regime_changepoint_weights": changepoint_weights(names)}
CACHE = Path(os.environ.get("TMPDIR", "/tmp")) / "tsc_scale_cache"


def pool(n: int, shape: str, cache: Path) -> tuple[list[np.ndarray], list[np.ndarray], float]:
    """``n`` simulated suturing procedures of ``shape`` (standardised over the pool) with
    their true transition frames; cached as one .npz."""
    frames, cols = SHAPES[shape]
    path = cache / f"suturing_{shape}_{n}.npz"
    if path.exists():
        f = np.load(path)
        k = int(f["n"])
        return [f[f"x{i}"] for i in range(k)], [f[f"t{i}"] for i in range(k)], float(f["hz"])
    xs, trs, hz = [], [], 0.0
    for d in simulate_task("suturing", n, seed=0):
        x, _, hz = demo_features(d, frames)
        step = max(1, int(round(d.n_frames / frames)))
        xs.append(x if cols is None else x[:, cols])
        trs.append(np.unique(np.asarray(d.true_transitions) // step))
    allx = np.vstack(xs)
    mu, sd = allx.mean(axis=0), allx.std(axis=0)
    xs = [(x - mu) / np.where(sd > 0, sd, 1.0) for x in xs]
    cache.mkdir(parents=True, exist_ok=True)
    arrays = {f"x{i}": x for i, x in enumerate(xs)} | {f"t{i}": t for i, t in enumerate(trs)}
    np.savez(path, n=n, hz=hz, **arrays)
    return xs, trs, hz


def fleet(xs: list[np.ndarray], trs: list[np.ndarray], n: int,
          seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``n`` procedures: procedure ``i`` is pool procedure ``i mod len(pool)`` resampled to
    a random speed (0.85-1.15x, linear interpolation; its true transitions scaled with it).
    Every procedure, the first copy of each pool procedure too, is made the same way, so
    copies are no population of their own for the regime model to tell apart."""
    rng = np.random.default_rng(seed)
    out, out_tr = [], []
    for i in range(n):
        x, tr = xs[i % len(xs)], trs[i % len(xs)]
        t_in = x.shape[0]
        t_out = int(round(t_in * rng.uniform(0.85, 1.15)))
        pos = np.linspace(0.0, t_in - 1.0, t_out)
        lo = np.floor(pos).astype(np.int64)
        hi = np.minimum(lo + 1, t_in - 1)
        w = (pos - lo)[:, None]
        out.append(x[lo] * (1 - w) + x[hi] * w)
        out_tr.append(np.unique(np.rint(tr * (t_out - 1) / max(t_in - 1, 1)).astype(np.int64)))
    return out, out_tr


def f1(model: TransitionStateClustering, trs: list[np.ndarray], hz: float, n: int) -> float:
    pred = [np.asarray(t, dtype=np.float64) / hz for t in model.transitions_[:n]]
    true = [np.asarray(t, dtype=np.float64) / hz for t in trs[:n]]
    return float(boundary_scores(true, pred, tolerance=1.0).f1)


def measure(n: int, args: argparse.Namespace) -> dict:
    xs, trs, hz = pool(args.pool, args.shape, args.cache)
    xs, trs = fleet(xs, trs, n)
    params = params_for(args.params, args.shape)
    cp_time = [0.0]
    orig = tsc.changepoints.changepoints

    def timed(*a: object, **k: object) -> np.ndarray:  # the change points' share of the fit
        t0 = time.perf_counter()
        out = orig(*a, **k)
        cp_time[0] += time.perf_counter() - t0
        return out

    tsc.changepoints.changepoints = timed
    rss0 = _rss_mib()
    t0, c0 = time.perf_counter(), time.process_time()
    model = TransitionStateClustering(random_state=0, **params).fit(xs)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    tsc.changepoints.changepoints = orig
    row = {"demos": n, "rows": sum(len(x) for x in xs), "input_mib": sum(
        x.nbytes for x in xs) / 2**20, "fit_s": wall, "cpu_s": cpu, "changepoints_s": cp_time[0],
        "regimes": model.n_regimes_, "clusters": len(model.clusters_),
        "kept": sum(not c.pruned for c in model.clusters_),
        "f1": f1(model, trs, hz, n), "f1_pool": f1(model, trs, hz, min(n, args.pool))}
    del model
    if args.memory == "rss":
        # The process's high-water mark beyond what it held before the fit (its input):
        # one fit per size, no tracing; an upper bound of the fit's own allocations.
        row["peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 - rss0
    elif args.memory == "trace":
        tracemalloc.start()
        TransitionStateClustering(random_state=0, **params).fit(xs)
        row["peak_mib"] = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
    return row


def _rss_mib() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def before(n: int, args: argparse.Namespace) -> dict:
    """The same fit with another checkout's ``tsc`` (a subprocess; no memory trace)."""
    return child(n, args, "none", {"TSC_SCALE_SRC": str(args.before_src)})


def child(n: int, args: argparse.Namespace, memory: str, env: dict[str, str]) -> dict:
    """One size measured in a fresh process (its own memory high-water mark)."""
    cmd = [sys.executable, __file__, "--json", "--memory", memory, "--demos", str(n),
           "--shape", args.shape, "--params", args.params, "--pool", str(args.pool),
           "--cache", str(args.cache)]
    env = dict(os.environ, **env)
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, nargs="+", default=None)
    ap.add_argument("--quick", action="store_true", help="100, 200 and 400 procedures")
    ap.add_argument("--params", choices=("paper", "pipeline"), default="paper")
    ap.add_argument("--shape", choices=sorted(SHAPES), default="14x2000")
    ap.add_argument("--pool", type=int, default=400, help="distinct simulated procedures")
    ap.add_argument("--cache", type=Path, default=CACHE)
    ap.add_argument("--memory", choices=("trace", "rss", "none"), default="trace",
                    help="trace: tracemalloc peak in a second fit; rss: each size in its own "
                         "process, the RSS high-water mark beyond its input (one fit)")
    ap.add_argument("--before-src", type=Path, default=None)
    ap.add_argument("--json", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    sizes = args.demos or ([100, 200, 400] if args.quick else [1000, 2000, 5000, 10000])
    if args.json:
        print(json.dumps(measure(sizes[0], args)))
        return 0
    print(f"tsc from {Path(tsc.__file__).parent}; params {args.params} "
          f"{params_for(args.params, args.shape)}; shape {args.shape}; pool {args.pool}")
    print("| procedures | rows | input MiB | fit s | t / t(prev) | fit CPU s | CPU / CPU(prev) | "
          "change points s | fit peak MiB | regimes | clusters (kept) | boundary F1 all / pool "
          "| before: fit s |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
          "| ---: |")
    prev = None
    for n in sizes:
        r = child(n, args, "rss", {}) if args.memory == "rss" else measure(n, args)
        ratio = f"{r['fit_s'] / prev['fit_s']:.2f} (n x{n / prev['demos']:.1f})" if prev else ""
        # CPU time: what the fit itself costs, whatever else the shared machine runs.
        cratio = f"{r['cpu_s'] / prev['cpu_s']:.2f}" if prev and "cpu_s" in prev else ""
        old = f"{before(n, args)['fit_s']:.1f}" if args.before_src else ""
        peak = f"{r['peak_mib']:.0f}" if "peak_mib" in r else ""
        print(f"| {n:,} | {r['rows']:,} | {r['input_mib']:.0f} | {r['fit_s']:.1f} | {ratio} | "
              f"{r.get('cpu_s', float('nan')):.1f} | {cratio} | {r['changepoints_s']:.1f} | "
              f"{peak} | {r['regimes']} | {r['clusters']} ({r['kept']}) | "
              f"{r['f1']:.3f} / {r['f1_pool']:.3f} | {old} |", flush=True)
        prev = r
    return 0


if __name__ == "__main__":
    sys.exit(main())
