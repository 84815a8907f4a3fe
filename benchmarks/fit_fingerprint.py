"""A fit's fingerprint: sha256 of everything it decided, to show two checkouts fit alike.

    PYTHONPATH=. .venv/bin/python benchmarks/fit_fingerprint.py 1000 --shape 14x2000 --params paper
    TSC_SCALE_SRC=/path/to/other/checkout .venv/bin/python benchmarks/fit_fingerprint.py 1000

The fleet is ``benchmarks/tsc_scale.py``'s (same pool, same resampling; ``TSC_SCALE_SRC``
selects the ``tsc`` package as there). Prints one JSON line: wall and CPU time of
``TransitionStateClustering(random_state=0, **params).fit``, and a short sha256 of the
per-frame regime labels, the kept transitions, every transition state (demo, frame, regimes,
cluster, times, status, state), the clusters (ids, counts, windows, means, covariances) and
the regime map with the pruned regimes. Equal hashes: the same fit, bit for bit.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import tsc_scale as ts  # noqa: E402  (puts TSC_SCALE_SRC or this checkout first)

import tsc  # noqa: E402
from tsc import TransitionStateClustering  # noqa: E402


def _digest(arrays: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode())
        h.update(a.tobytes())
    return h.hexdigest()[:16]


def fingerprint(model: TransitionStateClustering) -> dict[str, str]:
    st, cl = model.transition_states_, model.clusters_
    return {
        "labels": _digest(model.regime_labels_),
        "transitions": _digest(model.transitions_),
        "states": _digest([
            np.array([[s.demo, s.frame, s.regime_from, s.regime_to,
                       -1 if s.cluster is None else s.cluster] for s in st], dtype=np.int64),
            np.array([s.shifted_time for s in st]), np.array([s.time for s in st]),
            np.array([str(s.status) for s in st]), np.array([s.state for s in st])]),
        "clusters": _digest([
            np.array([[c.cluster_id, c.n_transitions, c.n_demos, c.pruned] for c in cl]),
            np.array([[c.time_lo, c.time_hi, c.time_lo_recorded, c.time_hi_recorded]
                      for c in cl]),
            np.array([c.state_mean for c in cl]), np.array([c.state_cov for c in cl])]),
        "regime_map": _digest([model.regime_map_, model.pruned_regimes_]),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("demos", type=int)
    ap.add_argument("--params", choices=("paper", "pipeline"), default="paper")
    ap.add_argument("--shape", choices=sorted(ts.SHAPES), default="14x2000")
    ap.add_argument("--pool", type=int, default=400)
    ap.add_argument("--cache", type=Path, default=ts.CACHE)
    args = ap.parse_args(argv)
    xs, trs, hz = ts.pool(args.pool, args.shape, args.cache)
    xs, trs = ts.fleet(xs, trs, args.demos)
    t0, c0 = time.perf_counter(), time.process_time()
    model = TransitionStateClustering(random_state=0,
                                      **ts.params_for(args.params, args.shape)).fit(xs)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(json.dumps({"demos": args.demos, "shape": args.shape, "params": args.params,
                      "tsc": str(Path(tsc.__file__).parent), "wall_s": round(wall, 1),
                      "cpu_s": round(cpu, 1), "hash": fingerprint(model),
                      "f1": ts.f1(model, trs, hz, args.demos), "clusters": len(model.clusters_),
                      "kept": sum(not c.pruned for c in model.clusters_)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
