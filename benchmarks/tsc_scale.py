"""How a whole TSC fit scales with the number of procedures (nightly retraining budget).

    .venv/bin/python benchmarks/tsc_scale.py                 # 40, 100, 200, 400 demos
    .venv/bin/python benchmarks/tsc_scale.py --demos 40 200

Simulated suturing demos (``tsc.synthetic.simulate_task``, 2,000 frames each at the simulator
rate, 14 features, as in ``benchmarks/dpgmm.py``). For each size: wall time of
``TransitionStateClustering().fit`` and the peak memory it allocates (tracemalloc, which
numpy reports to, in a second fit), beside the size of the input itself.
"""

from __future__ import annotations

import argparse
import sys
import time
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dpgmm import build  # noqa: E402

from tsc import TransitionStateClustering  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, nargs="+", default=[40, 100, 200, 400])
    ap.add_argument("--frames", type=int, default=2000)
    args = ap.parse_args(argv)
    print("| demos | rows | input MiB | fit s | fit peak MiB | regimes | clusters |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for n in args.demos:
        xs, _, _ = build(n, args.frames, seed=0)
        rows = sum(len(x) for x in xs)
        t0 = time.perf_counter()
        model = TransitionStateClustering(random_state=0).fit(xs)
        wall = time.perf_counter() - t0
        # Memory in a second, traced fit: tracing slows numpy-heavy code about 2x.
        tracemalloc.start()
        TransitionStateClustering(random_state=0).fit(xs)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        size = sum(x.nbytes for x in xs) / 2**20
        print(f"| {n} | {rows:,} | {size:.0f} | {wall:.1f} | {peak / 2**20:.0f} | "
              f"{model.n_regimes_} | {len(model.clusters_)} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
