"""TSC on the real JIGSAWS data, end to end as a user runs it, beside chance, the paper's
baselines and a change-point peer on the same features (issue 9, item 1).

    .venv/bin/python benchmarks/jigsaws.py JIGSAWS_DIR [--out benchmarks/results] [--data DIR]
                                           [--tasks Suturing ...] [--quick]

1. imports the release layout (``Suturing/``, ``Needle_Passing/``, ``Knot_Tying/``, missing
   and empty files as they come) with the product's importer into ``DATA/incoming/``;
2. runs ``tsc-pipeline run DATA/incoming --data DATA`` (defaults, Prefect's ephemeral server)
   in a child process: wall time and peak RSS;
3. per task, scores the current model from the warehouse and lake with
   ``reports.evaluate`` (the paper's Table 1, boundary P/R/F1 at ±1 s and ±2 s, frame NMI,
   TSC-DL's change-point NMI, edit score) and, on the features the pipeline wrote, chance,
   K-Means, GMM+T, GMM+HMM (k = the task's gestures) and ruptures' PELT (fixed penalty rule);
4. writes ``OUT/jigsaws.md`` and ``OUT/jigsaws.png`` (``jigsaws-quick.*`` with ``--quick``).

``DATA`` (default: a temporary folder, removed afterwards) must be empty or absent: the run is
timed from scratch. ``--tasks``: task folders or names (``Suturing``, ``needle_passing``).
``--quick``: the first few trials of each task (a smoke run; the figures mean little). About
4-5 minutes on 2 cores for the whole data set (pipeline ~2.5 min, baselines ~2 min).
"""

from __future__ import annotations

import argparse
import math
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# The repository root goes first: with benchmarks/ first, benchmarks/ingest.py would shadow
# the product's ingest package. jigsaws_bench is then found in benchmarks/ (sys.path[1]).
sys.path.insert(0, str(ROOT))

from jigsaws_bench import core, pipeline, report  # noqa: E402

from reports.evaluate import cluster_agreement_text  # noqa: E402
from reports.stability import assess_stability  # noqa: E402
from reports.switch_recall import PairRecall, switch_recall_by_pair  # noqa: E402

TASK_ORDER = ("suturing", "needle_passing", "knot_tying")
QUICK_TRIALS = 5  # per task with --quick
QUICK_SEEDS = (0, 1)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("jigsaws_dir", metavar="JIGSAWS_DIR", type=Path,
                   help="the unpacked JIGSAWS release (Suturing/, Needle_Passing/, ...)")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results",
                   help="folder for jigsaws.md and jigsaws.png (default benchmarks/results)")
    p.add_argument("--data", type=Path, default=None,
                   help="data root of the pipeline run, kept afterwards (empty or absent)")
    p.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                   help="only these task folders or names (default: all)")
    p.add_argument("--prefect-api-url", default=None, metavar="URL",
                   help="run on this Prefect server instead of the ephemeral one (the tests "
                        "use their session server); the run time then excludes a server start")
    p.add_argument("--quick", action="store_true",
                   help=f"first {QUICK_TRIALS} trials per task, {len(QUICK_SEEDS)} chance seeds")
    return p


def _revision() -> str:
    def git(*a: str) -> str:
        return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True,
                              check=False).stdout.strip()
    rev = git("rev-parse", "--short", "HEAD")
    return rev + ("-dirty" if rev and git("status", "--porcelain", "--untracked-files=no")
                  else "")


def _ordered(tasks: list[str]) -> list[str]:
    return sorted(tasks, key=lambda t: (TASK_ORDER.index(t) if t in TASK_ORDER else 99, t))


def _task_block(data: Path, task: str, run: pipeline.PipelineRun,
                seeds: tuple[int, ...]) -> report.TaskBlock:
    """TSC's row (from the warehouse) and every baseline row of one task."""
    procs = core.load_task(data, task)
    rows = core.task_rows(procs, chance_seeds=seeds)
    block = report.TaskBlock(task, rows, len(procs), core.gesture_vocabulary(procs))
    tsc = pipeline.tsc_result(data, task)
    if tsc is None:
        block.notes.append("no current model: the run did not train this task")
        return block
    ev = core.evaluations(tsc.procedures, tsc.cluster_windows,
                          n_clusters=len(tsc.cluster_windows), name=str(tsc.model["model_id"]))
    rows.insert(0, core.score("TSC (product defaults)", tsc.procedures, evaluated=ev,
                              time_s=run.train_s.get(task, float("nan")),
                              peak_mb=run.peak_rss_mb))
    block.table1 = ev[core.TOLERANCES_S[0]]
    no_kept = sum(len(p.kept_times_s) == 0 for p in tsc.procedures)
    block.notes += [
        f"TSC model `{tsc.model['model_id']}`: {tsc.model.get('n_regimes')} regimes, "
        f"{len(tsc.cluster_windows)} kept clusters of {tsc.n_clusters_all}; "
        f"**{no_kept} of {len(tsc.procedures)} procedures have no kept transition** "
        "(all procedures, annotated or not).",
    ]
    block.notes += [f"model `{k}`: {v}" for k, v in tsc.extra.items()]
    block.notes.append(_procedure_spread(rows, block.table1))
    block.notes.append(_seed_spread(procs, rows))
    block.notes.append(_unseen(procs, rows))
    agreement = cluster_agreement_text(block.table1)
    if agreement is not None:  # the clusters TSC-Surgeme loses (README "Which switches ...")
        block.notes.append(agreement[0].upper() + agreement[1:] + ".")
    block.notes.append(_stability(data, task, block.table1))
    block.switches = _switches_found(tsc, rows)
    return block


def _stability(data: Path, task: str, ev: core.Evaluation) -> str:
    """A note of the product model's stability (``tsc-pipeline stability``, its default
    refits; no annotation read), beside the clusters' agreement with the annotation."""
    a = assess_stability(data, task)
    if not a.clusters:
        return "Stability: no kept cluster to assess."
    states = f"{a.refit_random_states[0]}–{a.refit_random_states[-1]}"
    least = ", ".join(f"{c.cluster_id} ({c.stability:.2f})" for c in a.least_stable())
    text = (f"Stability (`tsc-pipeline stability`: the share of refits with random states "
            f"{states} keeping a kept transition within {a.window_s:g} s; {a.seconds:.0f} s): "
            f"mean {a.mean_stability:.2f} over the kept clusters, least stable {least}; "
            f"cohesion (the share a refit keeps in one of its clusters) {a.mean_cohesion:.2f}.")
    holds = {c.cluster_id: 2 * c.n_one_switch > c.n_procedures for c in ev.clusters}
    scored = [c for c in a.clusters if c.cluster_id in holds]
    if len({holds[c.cluster_id] for c in scored}) == 2:
        def mean(attr: str, held: bool) -> float:
            return float(np.mean([getattr(c, attr) for c in scored
                                  if holds[c.cluster_id] == held]))
        text += (" The clusters that hold one switch in most of their annotated procedures "
                 f"average {mean('stability', True):.2f} / {mean('cohesion', True):.2f} "
                 f"(stability / cohesion), the others {mean('stability', False):.2f} / "
                 f"{mean('cohesion', False):.2f}.")
    return text


def _switches_found(tsc: pipeline.TSCResult, rows: list[core.Row]
                    ) -> list[tuple[str, list[PairRecall]]]:
    """The annotated switches found at ±1 s by gesture pair: by TSC's kept transitions, by
    every transition it found before pruning, and by the best baseline."""
    tol = core.TOLERANCES_S[0]
    out = [("TSC", switch_recall_by_pair(tsc.procedures, tol)),
           ("TSC's candidates", switch_recall_by_pair(tsc.procedures, tol, tsc.candidates()))]
    best = report.best_baseline(rows)
    if best is not None:
        out.append((report.short_name(best.method),
                    switch_recall_by_pair(best.predictions, tol)))
    return out


def _procedure_spread(rows: list[core.Row], ev: core.Evaluation) -> str:
    """A note of how much the product row's figures depend on which procedures were scored,
    and whether its lead over the best baseline holds whichever are (paired)."""
    text = (f"Over the scored procedures (95 % bootstrap intervals, the model fixed): boundary "
            f"F1 ±1 s {ev.boundary_f1:.2f} ({ev.boundary_f1_ci_lo:.2f}–"
            f"{ev.boundary_f1_ci_hi:.2f}), TSC-Surgeme {100 * ev.tsc_surgeme:.0f} % "
            f"({100 * ev.tsc_surgeme_ci_lo:.0f}–{100 * ev.tsc_surgeme_ci_hi:.0f}), Surgeme-TSC "
            f"{100 * ev.surgeme_tsc:.0f} % ({100 * ev.surgeme_tsc_ci_lo:.0f}–"
            f"{100 * ev.surgeme_tsc_ci_hi:.0f}).")
    best = report.best_baseline(rows)
    if best is None:
        return text
    lo, hi = core.f1_lead_interval(rows[0], best)
    return (text + f" TSC's lead in boundary F1 ±1 s over the best baseline "
            f"({report.short_name(best.method)}): {rows[0].f1_1s - best.f1_1s:+.2f} "
            f"({lo:+.2f} to {hi:+.2f}, the same procedures drawn for both).")


def _unseen(procs: list[core.BenchProcedure], rows: list[core.Row]) -> str:
    """A row of TSC on procedures its model never saw (:func:`core.tsc_unseen_prediction`),
    inserted after the seeds' row, and a note of its Table 1 fractions."""
    unseen, t, mb = core.timed(lambda: core.tsc_unseen_prediction(procs))
    ev = core.evaluations(unseen.procedures, unseen.cluster_windows,
                          n_clusters=round(float(np.mean(unseen.n_clusters))), name="unseen")
    folds = len(unseen.n_clusters)
    row = core.score(f"TSC on unseen procedures ({folds}-fold, `segment`)",
                     unseen.procedures, evaluated=ev, time_s=t, peak_mb=mb)
    # The edit score matches labels to gestures one-to-one over all procedures: with each
    # fold's own clusters, only one fold's cluster could be matched to each gesture.
    row.edit_score = math.nan
    rows.insert(2, row)
    one = ev[core.TOLERANCES_S[0]]
    return (f"Unseen procedures (what `tsc-pipeline segment` gives a new recording): each of "
            f"{folds} folds segmented by the model fitted on the other folds (random_state 0; "
            f"kept clusters {min(unseen.n_clusters)}–{max(unseen.n_clusters)}): boundary F1 "
            f"±1 s {one.boundary_f1:.2f}, TSC-Surgeme {100 * one.tsc_surgeme:.0f} %, "
            f"Surgeme-TSC {100 * one.surgeme_tsc:.0f} %.")


def _seed_spread(procs: list[core.BenchProcedure], rows: list[core.Row]) -> str:
    """A row of TSC's mean over :data:`core.TSC_SEEDS` (fitted here on the same features),
    inserted after the product's row, and a note of the spread."""
    seeded, table1, n_clusters = core.tsc_seed_rows(procs)
    seeds = core.TSC_SEEDS
    rows.insert(1, core.mean_row(seeded, f"TSC, mean of random_state {seeds[0]}–{seeds[-1]}"))
    f1 = np.array([r.f1_1s for r in seeded])
    ts = np.array([e.tsc_surgeme for e in table1])
    st = np.array([e.surgeme_tsc for e in table1])
    return (f"Over random_state {', '.join(map(str, seeds))} (the product fits with 0): boundary "
            f"F1 ±1 s {f1.mean():.2f} ± {f1.std():.2f} (min {f1.min():.2f}, max {f1.max():.2f}); "
            f"TSC-Surgeme {100 * ts.mean():.0f} ± {100 * ts.std():.0f} %, Surgeme-TSC "
            f"{100 * st.mean():.0f} ± {100 * st.std():.0f} %; kept clusters "
            f"{min(n_clusters)}–{max(n_clusters)}; procedures without a kept transition "
            f"{', '.join(str(r.n_no_boundary) for r in seeded)} (annotated ones).")


def _check_args(args: argparse.Namespace) -> None:
    if not args.jigsaws_dir.is_dir():
        raise SystemExit(f"JIGSAWS_DIR {args.jigsaws_dir} is not a folder")
    if args.data is not None and args.data.exists() and any(args.data.iterdir()):
        raise SystemExit(f"--data {args.data} is not empty: the benchmark times a run from "
                         "scratch (give an empty or new folder)")


def run(args: argparse.Namespace, argv: list[str], work: Path) -> tuple[Path, Path]:
    """The whole benchmark in ``work`` (a scratch folder); returns the files written."""
    t0 = time.perf_counter()
    data = args.data or work / "data"
    src = args.jigsaws_dir
    if args.tasks or args.quick:
        src = pipeline.subset_layout(src, work / "layout", args.tasks,
                                     QUICK_TRIALS if args.quick else None)
    layout = pipeline.layout_counts(src)
    if not layout:
        raise SystemExit(f"{args.jigsaws_dir}: no <Task>/kinematics/AllGestures folder"
                         + (f" for tasks {args.tasks}" if args.tasks else ""))
    result, import_s = pipeline.import_recordings(src, data / "incoming")
    print(f"imported {len(result.written)} recordings in {import_s:.1f} s", file=sys.stderr)
    run_ = pipeline.run_pipeline(data / "incoming", data, args.prefect_api_url)
    print(f"pipeline: exit {run_.returncode}, {run_.elapsed_s:.1f} s, "
          f"{run_.peak_rss_mb:.0f} MB", file=sys.stderr)
    if run_.returncode != 0 and not any(pipeline.tsc_result(data, t.task) for t in layout):
        raise SystemExit(f"the pipeline run failed (exit {run_.returncode}):\n"
                         + run_.stderr[-3000:])
    seeds = QUICK_SEEDS if args.quick else core.CHANCE_SEEDS
    blocks = []
    for task in _ordered([t.task for t in layout]):
        print(f"scoring {task}", file=sys.stderr)
        blocks.append(_task_block(data, task, run_, seeds))
    stem = "jigsaws-quick" if args.quick else "jigsaws"
    facts = report.RunFacts(
        command=shlex.join([".venv/bin/python", "benchmarks/jigsaws.py", *argv]),
        layout=layout, imported=len(result.written), skipped=result.skipped,
        notes=result.notes, import_s=import_s, run_command=shlex.join(
            ["tsc-pipeline", "run", "DATA/incoming", "--data", "DATA"]),
        run_returncode=run_.returncode, run_s=run_.elapsed_s, run_flow_s=run_.flow_s,
        run_peak_mb=run_.peak_rss_mb, ephemeral=args.prefect_api_url is None,
        run_summary=run_.stdout, quick=args.quick, revision=_revision())
    png = report.plot_results(blocks, args.out / f"{stem}.png")
    facts.bench_s = time.perf_counter() - t0
    md = args.out / f"{stem}.md"
    report.write_text(md, report.document(facts, blocks, png.name))
    return md, png


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    args = _parser().parse_args(argv)
    _check_args(args)
    with tempfile.TemporaryDirectory(prefix="jigsaws-bench-") as work:
        md, png = run(args, argv, Path(work))
    print(md.read_text())
    print(f"wrote {md} and {png}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
