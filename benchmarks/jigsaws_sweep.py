"""Refit the pipeline's TSC on JIGSAWS with parameter overrides, over several random states:
how each default of README's "Choices worth knowing" was chosen (issue 9).

    .venv/bin/python benchmarks/jigsaws_sweep.py DATA --task suturing --task knot_tying \\
        [--set rho=0.35 --set regime_changepoint_penalty=1.75] [--random-states 0-9] \\
        [--out FILE.md] [--report-held-out]

``DATA``: a data root the pipeline ran on imported JIGSAWS recordings
(``tsc-pipeline import-jigsaws JIGSAWS_DIR DATA/incoming``, then ``tsc-pipeline run
DATA/incoming --data DATA``; or ``benchmarks/jigsaws.py --data DATA``). The refits read its
lake features and annotations only (no warehouse, no Prefect). Each ``--set KEY=VALUE``
replaces one of the pipeline's TSC parameters (``flows.training_flow.model_params``; VALUE
as JSON, else a string); without any, the defaults. Needle passing, the held-out task, is
refused unless ``--report-held-out``: defaults are chosen without looking at it.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The repository root goes first: with benchmarks/ first, benchmarks/ingest.py would shadow
# the product's ingest package. jigsaws_bench is then found in benchmarks/ (sys.path[1]).
sys.path.insert(0, str(ROOT))

from jigsaws_bench import core, sweep  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data", metavar="DATA", type=Path, help="the pipeline's data root")
    p.add_argument("--task", action="append", required=True, dest="tasks",
                   help="a task name as the lake has it (suturing, knot_tying); repeatable")
    p.add_argument("--set", action="append", default=[], dest="pairs", metavar="KEY=VALUE",
                   help="override one TSC parameter of the pipeline; repeatable")
    p.add_argument("--random-states", default="0-9", metavar="SPEC",
                   help="e.g. 0-9 (the default) or 0,2,5")
    p.add_argument("--out", type=Path, default=None, help="also write the tables here")
    p.add_argument("--report-held-out", action="store_true",
                   help="allow the held-out task (needle_passing)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        params = sweep.overrides(args.pairs)
        states = sweep.random_states(args.random_states)
        for task in args.tasks:
            sweep.check_task(task, report_held_out=args.report_held_out)
    except sweep.SweepError as exc:
        print(f"jigsaws_sweep: {exc}", file=sys.stderr)
        return 2
    tables = []
    for task in args.tasks:
        procs = core.load_task(args.data, task)
        if not procs:
            print(f"jigsaws_sweep: {args.data}: no features of task {task!r} in its lake",
                  file=sys.stderr)
            return 2
        t0 = time.perf_counter()
        try:
            rows = sweep.sweep(procs, states, params)
        except ValueError as exc:  # the estimator's parameter checks name the value
            print(f"jigsaws_sweep: {task}: {exc}", file=sys.stderr)
            return 2
        tables.append(sweep.table(task, params, rows)
                      + f"\n{len(procs)} procedures, {len(states)} refits in "
                        f"{time.perf_counter() - t0:.0f} s.\n")
        print(tables[-1], flush=True)
    if args.out is not None:
        args.out.write_text("\n".join(tables))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
