"""The command line of the scripts that refit the pipeline's TSC on a data root over several
random states, one report per task (``benchmarks/jigsaws_sweep.py``,
``benchmarks/jigsaws_diagnose.py``)."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from jigsaws_bench import core, sweep

#: (task, its procedures, the random states, the parameter overrides) -> Markdown. A
#: ValueError names a request the refits cannot honour.
TaskReport = Callable[[str, Sequence[core.BenchProcedure], tuple[int, ...], dict[str, Any]],
                      str]


def parser(doc: str) -> argparse.ArgumentParser:
    """The arguments every refitting script takes; ``doc``: the script's docstring."""
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data", metavar="DATA", type=Path, help="the pipeline's data root")
    p.add_argument("--task", action="append", required=True, dest="tasks",
                   help="a task name as the lake has it (suturing, knot_tying); repeatable")
    p.add_argument("--set", action="append", default=[], dest="pairs", metavar="KEY=VALUE",
                   help="override one TSC parameter of the pipeline; repeatable")
    p.add_argument("--random-states", default="0-9", metavar="SPEC",
                   help="e.g. 0-9 (the default) or 0,2,5")
    p.add_argument("--out", type=Path, default=None, help="also write the reports here")
    p.add_argument("--report-held-out", action="store_true",
                   help="allow the held-out task (needle_passing)")
    return p


def run(prog: str, doc: str, report: TaskReport, argv: list[str] | None = None) -> int:
    """Parse ``argv``, then print (and with ``--out`` write) ``report`` of each task; exit
    status 2 naming the problem for a bad request."""
    args = parser(doc).parse_args(argv)
    try:
        params = sweep.overrides(args.pairs)
        states = sweep.random_states(args.random_states)
        for task in args.tasks:
            sweep.check_task(task, report_held_out=args.report_held_out)
    except sweep.SweepError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    reports = []
    for task in args.tasks:
        procs = core.load_task(args.data, task)
        if not procs:
            print(f"{prog}: {args.data}: no features of task {task!r} in its lake",
                  file=sys.stderr)
            return 2
        t0 = time.perf_counter()
        try:
            text = report(task, procs, states, params)
        except ValueError as exc:  # the estimator's parameter checks name the value
            print(f"{prog}: {task}: {exc}", file=sys.stderr)
            return 2
        reports.append(text + f"\n{len(procs)} procedures, {len(states)} refits in "
                              f"{time.perf_counter() - t0:.0f} s.\n")
        print(reports[-1], flush=True)
    if args.out is not None:
        args.out.write_text("\n".join(reports))
    return 0
