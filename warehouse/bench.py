"""Time the warehouse on a synthetic data set: ``python -m warehouse.bench [N] [K] [DIR]``.

N procedures of K segments each: record_procedure per procedure, one publish_model of all of
them, then every named query on a read-only connection. DIR must not hold a warehouse yet
(default: a temporary directory).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import warehouse as wh
from warehouse.testing import NS, cluster_rows, procedure_row, segmentation_rows


def run(n: int, k: int, root: Path) -> str:
    """Build and time; returns the one-line summary."""
    if (root / wh.WAREHOUSE_FILE).exists():
        raise SystemExit(f"{root} already holds a warehouse; give an empty directory")
    with wh.writer(root) as con:
        procs = [procedure_row(f"p{i:05d}", "suturing", start_ns=i * 1000 * NS,
                               duration_s=k * 2.0, operator=f"op{i % 7}", skill="novice")
                 for i in range(n)]
        t0 = time.perf_counter()
        for p in procs:
            wh.record_procedure(con, p)
        t_rec = time.perf_counter() - t0
        trans: list[dict] = []
        segs: list[dict] = []
        for p in procs:
            t, s = segmentation_rows(p, [(2.0 * j + 1, j % 5) for j in range(k - 1)],
                                     [(2.0 * j + 1.5, "compacted") for j in range(0, k - 1, 4)])
            trans += t
            segs += s
        t0 = time.perf_counter()
        wh.publish_model(con, {"model_id": "m1", "task": "suturing", "params": {}},
                         cluster_rows("suturing", 5), trans, segs,
                         [p["procedure_id"] for p in procs])
        t_pub = time.perf_counter() - t0
    with wh.reader(root) as con:
        t0 = time.perf_counter()
        for q in wh.list_queries():
            wh.run_named_query(con, q, {p: "p00001" for p in wh.query_params(q)})
        t_q = time.perf_counter() - t0
    return (f"{n} procedures: record_procedure {t_rec / n * 1e3:.1f} ms each; publish_model of "
            f"{len(segs)} segments + {len(trans)} transitions {t_pub:.2f} s; "
            f"{len(wh.list_queries())} named queries {t_q:.2f} s")


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    n = int(args[0]) if args else 500
    k = int(args[1]) if len(args) > 1 else 30
    if len(args) > 2:
        print(run(n, k, Path(args[2])))
    else:
        with tempfile.TemporaryDirectory() as d:
            print(run(n, k, Path(d)))


if __name__ == "__main__":
    main()
