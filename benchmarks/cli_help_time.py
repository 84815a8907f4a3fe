"""How long ``tsc-pipeline --help`` takes, and that it imports nothing heavy.

Runs ``python -m flows.cli --help`` in fresh interpreters (what a user's shell does; the
console script is the same entry point) and prints the median and worst wall time against the
0.5 s budget of issue 11, then the heavy packages the help imported (none expected: Prefect,
numpy, pyarrow, scikit-learn, DuckDB are imported by the commands that need them).

    .venv/bin/python benchmarks/cli_help_time.py [--runs N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BUDGET_S = 0.5
HEAVY = ("prefect", "numpy", "pyarrow", "sklearn", "scipy", "duckdb", "matplotlib", "mcap")

_PROBE = (
    "import contextlib, io, sys\n"
    "from flows.cli import main\n"
    "with contextlib.redirect_stdout(io.StringIO()):\n"
    "    try:\n"
    "        main(['--help'])\n"
    "    except SystemExit:\n"
    "        pass\n"
    f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))\n"
)


def _env() -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))


def time_help(runs: int) -> list[float]:
    """Wall seconds of ``python -m flows.cli --help``, one fresh interpreter per run."""
    out = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "flows.cli", "--help"], cwd=ROOT, env=_env(),
                       check=True, stdout=subprocess.DEVNULL)
        out.append(time.perf_counter() - start)
    return out


def heavy_imports() -> list[str]:
    """The packages of :data:`HEAVY` that printing the help imported."""
    res = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=_env(), check=True,
                         capture_output=True, text=True)
    return res.stdout.split()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args(argv)
    times = time_help(args.runs)
    median = statistics.median(times)
    print(f"tsc-pipeline --help ({sys.executable} -m flows.cli --help, {args.runs} runs): "
          f"median {median:.3f} s, worst {max(times):.3f} s; budget {BUDGET_S} s "
          f"(median / budget = {median / BUDGET_S:.2f})")
    heavy = heavy_imports()
    print("heavy packages imported by --help: " + (", ".join(heavy) if heavy else "none"))


if __name__ == "__main__":
    main()
