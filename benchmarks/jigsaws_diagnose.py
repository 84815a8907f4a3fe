"""Where TSC-Surgeme is lost on JIGSAWS, and whether a rule without the annotations could see
it: the pipeline's TSC refitted over several random states, its kept clusters broken down by
the switches they hold, beside the statistics a pruning rule could read (README, "Which
switches are missed").

    .venv/bin/python benchmarks/jigsaws_diagnose.py DATA --task suturing --task knot_tying \\
        [--random-states 0-9] [--set KEY=VALUE] [--out FILE.md] [--report-held-out]

``DATA``: a data root the pipeline ran on imported JIGSAWS recordings, as for
``benchmarks/jigsaws_sweep.py``, whose arguments and held-out rule this shares; two random
states at least (a transition's stability is measured against the other fits).
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # before benchmarks/ (see jigsaws_sweep.py)

from jigsaws_bench import diagnose, refit_cli  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    return refit_cli.run("jigsaws_diagnose", __doc__, diagnose.diagnose, argv)


if __name__ == "__main__":
    raise SystemExit(main())
