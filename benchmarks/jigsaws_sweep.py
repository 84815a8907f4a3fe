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

import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
# The repository root goes first: with benchmarks/ first, benchmarks/ingest.py would shadow
# the product's ingest package. jigsaws_bench is then found in benchmarks/ (sys.path[1]).
sys.path.insert(0, str(ROOT))

from jigsaws_bench import core, refit_cli, sweep  # noqa: E402


def _table(task: str, procs: Sequence[core.BenchProcedure], states: tuple[int, ...],
           params: dict[str, Any]) -> str:
    return sweep.table(task, params, sweep.sweep(procs, states, params))


def main(argv: list[str] | None = None) -> int:
    return refit_cli.run("jigsaws_sweep", __doc__, _table, argv)


if __name__ == "__main__":
    raise SystemExit(main())
