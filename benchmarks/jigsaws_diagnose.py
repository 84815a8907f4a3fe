"""Where TSC-Surgeme is lost on JIGSAWS, and whether a rule without the annotations could see
it: the pipeline's TSC refitted over several random states, its kept clusters broken down by
the switches they hold, beside the statistics a pruning rule could read (README, "Which
switches are missed").

    .venv/bin/python benchmarks/jigsaws_diagnose.py DATA --task suturing --task knot_tying \\
        [--random-states 0-9] [--set KEY=VALUE] [--out FILE.md] [--report-held-out]

``DATA``: a data root the pipeline ran on imported JIGSAWS recordings (as for
``benchmarks/jigsaws_sweep.py``, whose ``--set`` and held-out rule this shares).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # before benchmarks/ (see jigsaws_sweep.py)

from jigsaws_bench import core, diagnose, sweep  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data", metavar="DATA", type=Path, help="the pipeline's data root")
    p.add_argument("--task", action="append", required=True, dest="tasks",
                   help="a task name as the lake has it (suturing, knot_tying); repeatable")
    p.add_argument("--set", action="append", default=[], dest="pairs", metavar="KEY=VALUE",
                   help="override one TSC parameter of the pipeline; repeatable")
    p.add_argument("--random-states", default="0-9", metavar="SPEC",
                   help="e.g. 0-9 (the default) or 0,2,5; two at least (stability)")
    p.add_argument("--out", type=Path, default=None, help="also write the sections here")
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
        if len(states) < 2:
            raise sweep.SweepError("the stability of a transition needs two random states "
                                   f"at least, got {args.random_states!r}")
    except sweep.SweepError as exc:
        print(f"jigsaws_diagnose: {exc}", file=sys.stderr)
        return 2
    sections = []
    for task in args.tasks:
        procs = core.load_task(args.data, task)
        if not procs:
            print(f"jigsaws_diagnose: {args.data}: no features of task {task!r} in its lake",
                  file=sys.stderr)
            return 2
        t0 = time.perf_counter()
        try:
            text = diagnose.diagnose(task, procs, states, params)
        except ValueError as exc:  # the estimator's parameter checks name the value
            print(f"jigsaws_diagnose: {task}: {exc}", file=sys.stderr)
            return 2
        sections.append(text + f"\n{len(procs)} procedures, {len(states)} refits in "
                               f"{time.perf_counter() - t0:.0f} s.\n")
        print(sections[-1], flush=True)
    if args.out is not None:
        args.out.write_text("\n".join(sections))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
