"""``benchmarks/results/jigsaws.md`` and ``jigsaws.png`` from the benchmark's rows.

Tables are plain functions of :class:`~.core.Row` lists (tested on generated data); the
figure is matplotlib with the Agg backend: per task the boundary F1 (±1 s) of every row as
bars, and a timeline of a few procedures (annotated gestures, TSC's segments, the best
baseline's segments).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ingest.atomic import atomic_output  # noqa: E402
from reports.colors import cluster_hex  # noqa: E402
from reports.evaluate import (  # noqa: E402
    Evaluation,
    ProcedureLabels,
    filled_gestures,
)
from reports.evaluate import percent_text as _pct  # noqa: E402
from reports.switch_recall import PairRecall, group_counts, pair_groups  # noqa: E402
from tsc.labels import label_changes  # noqa: E402

from .core import (  # noqa: E402
    CHANGE_POINT_MIN_SIZE,
    CHANGE_POINT_PENALTY,
    UNSEEN_FOLDS,
    Row,
    boundary_frames,
)

#: The paper's Table 1 (../shared/paper/transition-state-clustering.md, section 5.6):
#: surgeme segments mean, sd; segments + C/P mean, sd; TSC clusters; TSC-Surgeme %;
#: Surgeme-TSC %. The paper has no knot-tying row.
PAPER_TABLE1: dict[str, tuple[float, float, float, float, int, int, int]] = {
    "suturing": (20.3, 3.5, 15.9, 3.11, 13, 73, 66),
    "needle_passing": (19.3, 3.2, 14.4, 2.57, 11, 83, 74),
}
HELD_OUT_TASK = "needle_passing"
#: Best published unsupervised boundary F1 on the task's kinematics, as issue 9 cites it.
PUBLISHED_F1: dict[str, tuple[float, str]] = {"suturing": (0.754, "Tsai et al., IROS 2019")}
TASK_TABLE_COLUMNS: tuple[str, ...] = (
    "method", "P ±1 s", "R ±1 s", "F1 ±1 s", "P ±2 s", "R ±2 s", "F1 ±2 s", "frame NMI",
    "change-point NMI", "edit", "TSC-Surgeme %", "Surgeme-TSC %", "boundaries / proc.",
    "proc. without boundary", "time (s)", "peak MB",
)
TABLE1_COLUMNS: tuple[str, ...] = (
    "task", "source", "surgeme segments", "segments + C/P", "TSC clusters",
    "TSC-Surgeme %", "Surgeme-TSC %",
)


@dataclass
class TaskBlock:
    """Everything the results show about one task."""

    task: str
    rows: list[Row]  # TSC first, then chance and the baselines
    n_procedures: int  # with features (what TSC and the baselines were fitted on)
    gestures: list[str]
    table1: Evaluation | None = None  # TSC's evaluation at ±1 s (None: no model)
    notes: list[str] = field(default_factory=list)  # model facts shown under the table
    # (what found them, the switches found by gesture pair at ±1 s), TSC's first
    switches: list[tuple[str, list[PairRecall]]] = field(default_factory=list)


def _num(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "n/a"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def task_table(rows: Sequence[Row]) -> str:
    """One task's rows: boundary P/R/F1 at ±1 s and ±2 s, NMIs, edit, counts, cost."""
    body = [[r.method, _num(r.precision_1s), _num(r.recall_1s), f"**{_num(r.f1_1s)}**",
             _num(r.precision_2s), _num(r.recall_2s), _num(r.f1_2s), _num(r.nmi),
             _num(r.changepoint_nmi), _num(r.edit_score), _pct(r.tsc_surgeme),
             _pct(r.surgeme_tsc), _num(r.boundaries_mean, 1),
             f"{r.n_no_boundary} of {r.n_scored}", _num(r.time_s, 1), _num(r.peak_mb, 0)]
            for r in rows]
    return markdown_table(TASK_TABLE_COLUMNS, body)


def _pct_spread(v: float, lo: float, hi: float) -> str:
    """A percentage with its interval over procedures: ``69 (65–75)``."""
    return _pct(v) if lo != lo else f"{_pct(v)} ({_pct(lo)}–{_pct(hi)})"


def table1(blocks: Sequence[TaskBlock]) -> str:
    """The paper's Table 1 columns, this run's row beside the paper's for each task."""
    body: list[list[str]] = []
    for b in blocks:
        e = b.table1
        if e is None:
            body.append([b.task, "this run", "no model", "", "", "", ""])
        else:
            body.append([b.task, "this run",
                         f"{e.annotated_segments_mean:.2f} ± {e.annotated_segments_sd:.2f}",
                         f"{e.compacted_segments_mean:.2f} ± {e.compacted_segments_sd:.2f}",
                         str(e.n_tsc_clusters),
                         _pct_spread(e.tsc_surgeme, e.tsc_surgeme_ci_lo, e.tsc_surgeme_ci_hi),
                         _pct_spread(e.surgeme_tsc, e.surgeme_tsc_ci_lo, e.surgeme_tsc_ci_hi)])
        p = PAPER_TABLE1.get(b.task)
        if p is not None:
            body.append([b.task, "paper", f"{p[0]} ± {p[1]}", f"{p[2]} ± {p[3]}", str(p[4]),
                         str(p[5]), str(p[6])])
        else:
            body.append([b.task, "paper", "—", "—", "—", "—", "—"])
    return markdown_table(TABLE1_COLUMNS, body)


def switch_table(columns: Sequence[tuple[str, Sequence[PairRecall]]]) -> str:
    """Switches found by gesture pair, one column per segmentation (all scored against the
    same annotation, so the first column's counts are every column's), grouped as
    ``tsc-pipeline evaluate`` prints them (``reports.switch_recall.pair_groups``), then all."""
    groups = pair_groups(columns[0][1]) if columns else []
    if not groups:
        return ""
    total = sum(group_counts(pairs)[0] for _, pairs in groups)
    found = [{(r.before, r.after): r.n_found for r in recalls} for _, recalls in columns]

    def cells(pairs: Sequence[PairRecall]) -> list[str]:
        m = group_counts(pairs)[0]
        hits = [sum(f.get((r.before, r.after), 0) for r in pairs) for f in found]
        return [str(m), _pct(m / total)] + [f"{h} ({_pct(h / m)})" for h in hits]

    body = [[name, *cells(pairs)] for name, pairs in groups]
    body.append(["all", *cells([r for _, pairs in groups for r in pairs])])
    header = ["switch", "switches", "share (%)", *(f"found by {name} (%)" for name, _ in columns)]
    return markdown_table(header, body)


def task_section(b: TaskBlock) -> str:
    """The Markdown section of one task: its facts, then its table."""
    held = " **(held-out task)**" if b.task == HELD_OUT_TASK else ""
    n_scored = b.rows[0].n_scored if b.rows else 0
    head = [f"### {b.task}{held}", "",
            f"{b.n_procedures} procedures with features, {n_scored} annotated (scored); "
            f"k = {len(b.gestures)} gestures ({', '.join(b.gestures)})."]
    head += [f"- {n}" for n in b.notes]
    if b.task in PUBLISHED_F1 and b.rows and b.rows[0].method.startswith("TSC"):
        f1, who = PUBLISHED_F1[b.task]
        head.append(f"- Best published unsupervised boundary F1 on {b.task} kinematics (as "
                    f"issue 9 cites it): {f1:.3f} ({who}); TSC here {_num(b.rows[0].f1_1s)}, "
                    f"{b.rows[0].f1_1s - f1:+.2f} from it.")
    parts = [*head, "", task_table(b.rows)]
    table = switch_table(b.switches)
    if table:
        parts += ["", "Which annotated switches are found (±1 s, matched one-to-one as for "
                  "boundary recall; the candidates are every transition the regime model "
                  "gave, before pruning):", "", table]
    return "\n".join(parts)


# ----------------------------------------------------------------------------- figure


def _runs(labels: np.ndarray, times: np.ndarray, starts: np.ndarray
          ) -> list[tuple[float, float, Any]]:
    """(start s, end s, label at the start) of each segment beginning at ``starts``."""
    edges = np.concatenate([[0], starts, [labels.size]]).astype(int)
    end_t = float(times[-1]) + (float(times[1] - times[0]) if times.size > 1 else 0.0)
    t = np.append(times, end_t)
    return [(float(t[s]), float(t[e]), labels[s]) for s, e in zip(edges[:-1], edges[1:],
                                                                     strict=True) if e > s]


def short_name(method: str) -> str:
    """A row name short enough for an axis label (``PELT, l2 (ruptures), ...`` -> ``PELT, l2``)."""
    return method.split(" (")[0] if len(method) > 28 else method


def _gesture_color(g: str, vocab: Sequence[str]) -> str:
    cmap = plt.get_cmap("cividis")
    i = list(vocab).index(g) if g in vocab else 0
    return matplotlib.colors.to_hex(cmap(0.1 + 0.85 * i / max(1, len(vocab) - 1)))


def _timeline(ax: Any, strips: Sequence[tuple[str, ProcedureLabels | None]],
              vocab: Sequence[str], title: str) -> None:
    """Strips top to bottom: the annotation, then each method's segments."""
    for i, (name, p) in enumerate(strips):
        y = len(strips) - 1 - i
        if p is None:
            continue
        if name == "annotated":
            f = filled_gestures(p.gestures)
            runs = _runs(f, p.times_s, label_changes(f))
            colors = [_gesture_color(str(g), vocab) for _, _, g in runs]
        else:
            runs = _runs(p.pred, p.times_s, boundary_frames(p))
            colors = ["#e6e6e6" if int(c) < 0 else cluster_hex(int(c)) for _, _, c in runs]
        ax.broken_barh([(s, e - s) for s, e, _ in runs], (y - 0.38, 0.76),
                       facecolors=colors, edgecolors="white", linewidth=0.5)
        if len(runs) == 1:
            ax.text((runs[0][0] + runs[0][1]) / 2, y, "no boundary: one segment",
                    ha="center", va="center", fontsize=7, color="#555555")
    ax.set_yticks(range(len(strips)))
    ax.set_yticklabels([n for n, _ in reversed(strips)], fontsize=7)
    ax.set_ylim(-0.6, len(strips) - 0.4)
    ax.set_title(title, fontsize=8, loc="left")
    ax.tick_params(axis="x", labelsize=7)


def _bars(ax: Any, b: TaskBlock) -> None:
    names = [r.method for r in b.rows]
    vals = [0.0 if r.f1_1s != r.f1_1s else r.f1_1s for r in b.rows]
    colors = ["#d62728" if i == 0 else ("#9a9a9a" if n.startswith("chance") else "#1f77b4")
              for i, n in enumerate(names)]
    y = np.arange(len(names))[::-1]
    ax.barh(y, vals, color=colors)
    for yi, v in zip(y, vals, strict=True):
        ax.text(v + 0.01, yi, f"{v:.2f}", va="center", fontsize=7)
    ax.set_yticks(y)
    ax.set_yticklabels([short_name(n) for n in names], fontsize=7)
    ax.set_xlim(0, 1)
    ax.set_xlabel("boundary F1 (±1 s)", fontsize=8)
    held = " (held out)" if b.task == HELD_OUT_TASK else ""
    ax.set_title(f"{b.task}{held}", fontsize=9)
    ax.tick_params(axis="x", labelsize=7)


def best_baseline(rows: Sequence[Row]) -> Row | None:
    """The row of highest boundary F1 (±1 s) that is not TSC's (TSC's rows, its seeds and
    unseen procedures included, are named "TSC..."); None when there is none."""
    others = [r for r in rows if not r.method.startswith("TSC") and r.f1_1s == r.f1_1s]
    return max(others, key=lambda r: r.f1_1s, default=None)


def plot_results(blocks: Sequence[TaskBlock], out: str | os.PathLike[str],
                 per_task: int = 2) -> Path:
    """The results figure: bars on top, then ``per_task`` procedures' timelines per task."""
    n = max(1, len(blocks))
    fig = plt.figure(figsize=(5.0 * n, 3.2 + 1.55 * per_task))
    grid = fig.add_gridspec(1 + per_task, n, height_ratios=[2.0] + [1.0] * per_task,
                            hspace=0.65, wspace=0.45)
    for j, b in enumerate(blocks):
        _bars(fig.add_subplot(grid[0, j]), b)
        tsc = b.rows[0]
        best = best_baseline(b.rows)
        scored = [i for i, p in enumerate(tsc.predictions)
                  if filled_gestures(p.gestures) is not None]
        picks = [scored[i * len(scored) // per_task] for i in range(min(per_task, len(scored)))]
        for k, i in enumerate(picks):
            p = tsc.predictions[i]
            other = _same_procedure(best, p.procedure_id)
            strips = [("annotated", p), ("TSC", p)]
            if best is not None:
                strips.append((f"best baseline: {short_name(best.method)}", other))
            ax = fig.add_subplot(grid[1 + k, j])
            _timeline(ax, strips, b.gestures, f"{p.procedure_id}")
            if k == len(picks) - 1:
                ax.set_xlabel("time from procedure start (s)", fontsize=7)
    fig.suptitle("TSC on JIGSAWS: boundary F1 per method (TSC red, chance grey) and segment "
                 "timelines (gestures; segments coloured by label)", fontsize=10)
    out = Path(out)
    with atomic_output(out) as fh:
        fig.savefig(fh, dpi=110, format="png", bbox_inches="tight")
    plt.close(fig)
    return out


def _same_procedure(row: Row | None, procedure_id: str) -> ProcedureLabels | None:
    if row is None:
        return None
    return next((p for p in row.predictions if p.procedure_id == procedure_id), None)


# --------------------------------------------------------------------------- document


@dataclass
class RunFacts:
    """How the results were produced (the data and the pipeline run)."""

    command: str  # the exact benchmark command
    layout: list[Any]  # pipeline.TaskLayout per task
    imported: int
    skipped: list[tuple[str, str]]  # (trial file, reason)
    notes: list[str]
    import_s: float
    run_command: str
    run_returncode: int
    run_s: float
    run_flow_s: float  # the run's own "time taken" (without the Prefect server's start/stop)
    run_peak_mb: float
    run_summary: str
    bench_s: float = float("nan")  # the whole benchmark (import, run, baselines, files)
    quick: bool = False
    revision: str = ""
    ephemeral: bool = True  # Prefect's ephemeral server (False: an existing server)


def _data_section(f: RunFacts) -> list[str]:
    rows = [[t.task, t.kinematics, t.empty_kinematics, t.transcriptions, t.both,
             t.kinematics_only, t.transcription_only, "yes" if t.meta_file else "no"]
            for t in f.layout]
    out = ["## Data", "",
           "The JIGSAWS release layout read from a local folder (never committed: research "
           "licence). Counts of its files, then what the product's importer did:", "",
           markdown_table(["task", "kinematics files", "of which empty", "transcriptions",
                           "trials with both", "kinematics only (imported unannotated)",
                           "transcription only (no kinematics: nothing to import)",
                           "meta file"], rows), "",
           f"Importer (`ingest.jigsaws.import_jigsaws`, {f.import_s:.1f} s): {f.imported} "
           f"recordings written, {len(f.skipped)} trials skipped, {len(f.notes)} notes."]
    out += [f"- skipped `{Path(trial).name}`: {reason}" for trial, reason in f.skipped]
    out += [f"- note: {n}" for n in f.notes]
    server = "Prefect's ephemeral server" if f.ephemeral else "an existing Prefect server"
    out += ["", f"Pipeline: `{f.run_command}` (defaults; {server}; exit status "
            f"{f.run_returncode}): **{f.run_s:.1f} s** wall, of which {f.run_flow_s:.1f} s "
            "in the flows (the summary's \"time taken\"; the rest is imports and the Prefect "
            f"server's start-up and shutdown), peak RSS **{f.run_peak_mb:.0f} MB** (largest "
            "single process of the run). Its summary:", "", "```", f.run_summary.strip(), "```"]
    return out


def _definitions() -> list[str]:
    c = CHANGE_POINT_PENALTY
    return [
        "## Definitions", "",
        "- Every row is scored by `reports.evaluate.evaluate_labels` (what `tsc-pipeline "
        "evaluate` runs) on the lake's 30 Hz clock, annotated procedures only; unlabelled "
        "frames take the preceding gesture, so gaps are not switches.",
        "- **Boundary P/R/F1 ±1 s / ±2 s**: predicted boundaries (TSC: kept transitions; a "
        "baseline: where its label changes, or its change points) matched one-to-one to the "
        "annotated gesture switches within the tolerance (`tsc.metrics.boundary_scores`, "
        "micro-averaged). n/a: undefined (no prediction at all).",
        "- **Frame NMI**: `tsc.metrics.nmi`, geometric, frames pooled over procedures, the "
        "annotated gesture against the predicted label (TSC: the cluster opening the "
        "segment).",
        "- **Change-point NMI** (TSC-DL, Murali et al. 2016): `tsc.metrics.changepoint_nmi`; "
        "per procedure each frame gets the index of its segment (annotated switches vs "
        "predicted boundaries), NMI (geometric), mean over procedures. It asks *where* the "
        "boundaries are, not which segments are alike.",
        "- **Edit**: segmental edit score (Lea et al.), predicted labels renamed to gestures by "
        "the best one-to-one matching first.",
        "- **Table 1** (paper section 5.6): surgeme segments per procedure (mean ± sd), after "
        "the paper's compaction/pruning of surgemes (+C/P), kept TSC clusters, TSC-Surgeme and "
        "Surgeme-TSC (each cluster's extent = its kept transitions in a procedure ± 1 s), as "
        "`tsc-pipeline evaluate` prints them. The task tables give TSC-Surgeme and "
        "Surgeme-TSC for every row, chance and the baselines included, a boundary's cluster "
        "being the label of the segment it starts (TSC: its transition cluster); a label a "
        "method reuses across a procedure (k labels for the whole task) holds several "
        "switches there, as a TSC cluster visited at every throw would.",
        "- **Intervals** (in brackets, 95 %): percentile bootstrap over the scored procedures "
        "(2,000 resamples, seed 0; `tsc.intervals`), the fitted model held fixed: how much a "
        "figure depends on which procedures were scored (the random_state row shows the "
        "fit's own randomness). TSC's lead over the best baseline is resampled paired, the "
        "same procedures drawn for both.",
        "- **TSC on unseen procedures**: what `tsc-pipeline segment` gives a recording its "
        "model never saw. The procedures (in id order) are dealt into "
        f"{UNSEEN_FOLDS} folds; each fold is segmented by the model fitted on the others "
        "(`segment`, no refit; the features' task standardiser saw every procedure). Each "
        "fold has its own clusters: frame NMI pools them as distinct labels, and the edit "
        "score, which matches labels to gestures one-to-one over all procedures, is n/a. "
        "Time: the five fits and segmentations.",
        "- **Baselines**, fitted on all of the task's procedures (as TSC) on the standardised "
        "features the pipeline wrote to `lake/features/task=<task>/` (model rate), labels held "
        "to the next model row on the 30 Hz clock. k = the task's number of distinct "
        "gestures. Chance: uniformly random boundaries among the model rows, as many as the "
        "procedure's annotated switches, a uniformly random label of k per segment, mean "
        "over seeds (the row says how many). K-Means, GMM+T, GMM+HMM: `tsc.baselines` "
        "defaults. PELT: ruptures "
        "`KernelCPD` (exact PELT) per procedure, penalty rule fixed for every task: "
        f"`pen = {c:g} · d · log T` (linear kernel = l2 cost: BIC for a new d-dimensional mean "
        f"with unit noise variance) and `pen = {c:g} · log T` (rbf kernel, median-heuristic "
        f"bandwidth), at least {CHANGE_POINT_MIN_SIZE} model rows per segment; segments "
        "labelled by K-Means (k) on their mean features. Nothing is tuned on the annotations.",
        "- **Time / peak MB**: TSC: the task's training in the pipeline run (from its "
        "progress lines) and the run's peak RSS (whole process, all tasks). Baselines: the "
        "fit's wall time and peak traced allocation (`tracemalloc`), one BLAS thread.",
    ]


def document(facts: RunFacts, blocks: Sequence[TaskBlock], figure: str) -> str:
    """The whole results file."""
    quick = (" **Quick mode: a few procedures per task only; not the benchmark's "
             "figures.**" if facts.quick else "")
    out = ["# TSC on JIGSAWS: the product on real da Vinci recordings", "",
           f"Generated by `benchmarks/jigsaws.py` (code {facts.revision or 'unknown'}); the "
           f"whole benchmark took {facts.bench_s:.0f} s.{quick} It shows the product with "
           "its current defaults.", "",
           "Reproduce:", "", "```sh",
           ".venv/bin/pip install -e '.[dev]'", facts.command, "```", ""]
    out += _data_section(facts)
    out += ["", "## Held-out task", "",
            "**Needle passing is the held-out task**: features and defaults are to be chosen "
            "on suturing and knot tying only; needle passing is reported as it falls.", "",
            "## The paper's Table 1", "", table1(blocks), "",
            "## Per task: TSC beside chance and the baselines, on the same features", "",
            f"![boundary F1 per method and segment timelines]({figure})", ""]
    for b in blocks:
        out += [task_section(b), ""]
    out += _definitions()
    return "\n".join(out) + "\n"


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """``text`` at ``path``, written atomically (``ingest.atomic``)."""
    path = Path(path)
    with atomic_output(path) as fh:
        fh.write(text.encode("utf-8"))
    return path
