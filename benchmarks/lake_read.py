"""Reading lake files: ``ingest.lake.read_file`` (one Parquet file, ``pq.ParquetFile``) beside
pyarrow's dataset reader ``pq.read_table`` that it replaced, in the same process on the same
files, whole and for the clock and gesture columns (what the nightly evaluation reads).

    .venv/bin/python benchmarks/lake_read.py [--files 300] [--rows 1800] [--rounds 3]

Writes ``--files`` kinematics files of ``--rows`` rows (a 60 s procedure at 30 Hz) into a
temporary lake as the ingest writes them (Hive partition folders), then reads each file with
both readers, alternating, ``--rounds`` times; prints ms per file and the ratio.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ingest import lake  # noqa: E402
from schemas.lake import GESTURE_COLUMN, KINEMATICS_SCHEMA, T_NS  # noqa: E402


def _table(rows: int, seed: int) -> pa.Table:
    rng = np.random.default_rng(seed)
    cols = []
    for f in KINEMATICS_SCHEMA:
        if pa.types.is_floating(f.type):
            cols.append(pa.array(rng.standard_normal(rows), type=f.type))
        elif pa.types.is_boolean(f.type):
            cols.append(pa.array(rng.random(rows) < 0.5))
        elif pa.types.is_integer(f.type):
            cols.append(pa.array(np.arange(rows), type=f.type))
        else:
            cols.append(pa.array([f"G{1 + i // 200}" for i in range(rows)], type=f.type))
    return pa.Table.from_arrays(cols, schema=KINEMATICS_SCHEMA)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--files", type=int, default=300)
    ap.add_argument("--rows", type=int, default=1800)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i in range(args.files):
            pid = f"p{i:05d}"
            path = lake.kinematics_path(tmp, "suturing", pid)
            lake.write_partition_table(path, _table(args.rows, i), "suturing", pid,
                                       within=lake.lake_root(tmp))
            paths.append(path)
        readers = {"pq.read_table": lambda p, c: pq.read_table(p, columns=c),
                   "lake.read_file": lambda p, c: lake.read_file(p, c)}
        for what, cols in (("whole file", None), ("clock + gesture", [T_NS, GESTURE_COLUMN])):
            spent = dict.fromkeys(readers, 0.0)
            for _ in range(args.rounds):
                for name, read in readers.items():
                    t0 = time.perf_counter()
                    for p in paths:
                        read(p, cols)
                    spent[name] += time.perf_counter() - t0
            n = args.files * args.rounds
            old, new = (1e3 * spent[k] / n for k in readers)
            print(f"{what:16s} pq.read_table {old:6.2f} ms/file   lake.read_file {new:6.2f} "
                  f"ms/file   {old / new:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
