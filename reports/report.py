"""``tsc-pipeline report --task TASK --out DIR``: one self-contained HTML page per task model.

The page (``index.html``, images embedded as data URIs, the same PNGs written beside it) shows,
for the task's current model:

(a) the transition states in tool-tip (x, y, z) per arm (PSM1, PSM2), positions read from the
    lake kinematics at each transition's frame: kept ones coloured by cluster, pruned (grey x)
    and compacted (hollow) ones marked (the paper's Figs. 6-9 a);
(b) each kept cluster's 75 % confidence ellipsoid (``state_mean``/``state_cov`` of
    ``transition_clusters`` are in the task's standardised feature space: the position block
    is mapped back to metres with the model's standardiser);
(c) a timeline of every procedure's segments, one row per procedure, sorted by skill;
(d) a table of the clusters (time interval, support, procedures);
(e) with gesture annotations, the evaluation of ``reports.evaluate`` (Table 1).
"""

from __future__ import annotations

import base64
import datetime as dt
import html
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import warehouse
from flows.artifacts import load_model, model_path
from ingest import lake
from ingest.atomic import atomic_write_bytes
from ingest.features import FEATURE_ARMS, TaskStandardizer
from reports import evaluate as ev_mod
from reports import plots
from reports.colors import cluster_hex
from reports.export import positions_at_frames
from reports.switch_recall import group_counts, pair_groups
from schemas.lake import GESTURE_COLUMN, T_NS
from schemas.topics import SKILL_LEVELS, arm_column
from schemas.warehouse import PRUNED_BY_RHO, PRUNED_BY_TRANSIENT_MERGE, TRANSITION_STATUSES
from tsc.labels import filled_gestures
from tsc.types import KEPT
from warehouse import reads

STATES_PNG = "transition_states.png"
CLUSTERS_PNG = "transition_clusters.png"
TIMELINE_PNG = "segments_timeline.png"
HTML_FILE = "index.html"


class ReportError(Exception):
    """The report cannot be built (no model for the task, unusable output folder...)."""


@dataclass
class TaskReportData:
    """Everything the page shows, gathered from the warehouse, the lake and the artifact."""

    task: str
    model: dict[str, Any]
    clusters: list[dict[str, Any]]
    procedures: list[dict[str, Any]]
    transitions: list[dict[str, Any]]  # with "positions": {arm: (x, y, z)}
    segments: dict[str, list[dict[str, Any]]]
    gestures: dict[str, list[tuple[float, float, str]]]
    ellipsoids: dict[str, list[plots.Ellipsoid]]
    ellipsoid_source: str  # "model" (standardiser), "positions" or "empirical" (see gather)
    evaluation: ev_mod.Evaluation | None = None
    notes: list[str] = field(default_factory=list)
    # cluster id -> its row of the model's latest stability assessment (``cluster_stability``)
    stability: dict[int, dict[str, Any]] = field(default_factory=dict)


def position_ellipsoids(
    clusters: Sequence[dict[str, Any]], scaler: TaskStandardizer, arms: Sequence[str]
) -> dict[str, list[plots.Ellipsoid]]:
    """Per arm, each kept cluster's (x, y, z) mean and covariance in metres (an arm whose
    positions were standardised within each procedure has none: :func:`within_procedure`).

    ``state_mean``/``state_cov`` are in standardised feature space (column order
    ``scaler.columns``); with ``z = (x - mu) / s`` the position block maps back as
    ``mean = m * s + mu`` and ``cov = diag(s) C diag(s)``.
    """
    d = len(scaler.columns)
    out: dict[str, list[plots.Ellipsoid]] = {}
    for arm in arms:
        names = [arm_column(arm, s) for s in ("x", "y", "z")]
        if not all(n in scaler.columns for n in names) or within_procedure(scaler, names):
            continue
        idx = [scaler.columns.index(n) for n in names]
        s = np.asarray(scaler.scale)[idx]
        mu = np.asarray(scaler.mean)[idx]
        for c in clusters:
            if c["pruned"]:
                continue
            m = np.asarray(c["state_mean"], dtype=float)
            cov = np.asarray(c["state_cov"], dtype=float)
            if m.shape != (d,) or cov.size != d * d:
                raise ReportError(
                    f"cluster {c['cluster_id']}: state has {m.size} dims but the model's "
                    f"standardiser has {d} columns"
                )
            cov = cov.reshape(d, d)[np.ix_(idx, idx)]
            out.setdefault(arm, []).append(plots.Ellipsoid(
                int(c["cluster_id"]), m[idx] * s + mu, cov * np.outer(s, s)))
    return out


def within_procedure(scaler: TaskStandardizer, columns: Sequence[str]) -> bool:
    """Whether any of ``columns`` was standardised within each procedure before the task's
    standardiser (``ingest.features.PER_PROCEDURE_SUFFIXES``): the model's states are then on
    each procedure's own scale, and its ellipsoids have no common scale in metres."""
    return bool(set(columns) & set(scaler.per_procedure))


def empirical_ellipsoids(
    transitions: Sequence[dict[str, Any]], arms: Sequence[str]
) -> dict[str, list[plots.Ellipsoid]]:
    """Fallback without the model's standardiser: mean/covariance of each cluster's kept
    transition positions (needs at least 4 finite points per cluster and arm)."""
    out: dict[str, list[plots.Ellipsoid]] = {}
    ids = sorted({t["cluster_id"] for t in transitions if t["status"] == KEPT})
    for arm in arms:
        for cid in ids:
            pts = np.array([t["positions"][arm] for t in transitions
                            if t["status"] == KEPT and t["cluster_id"] == cid
                            and arm in t["positions"]], dtype=float).reshape(-1, 3)
            pts = pts[np.all(np.isfinite(pts), axis=1)]
            if len(pts) >= 4:
                out.setdefault(arm, []).append(
                    plots.Ellipsoid(int(cid), pts.mean(axis=0), np.cov(pts.T)))
    return out


def _skill_rank(skill: str | None) -> int:
    return SKILL_LEVELS.index(skill) if skill in SKILL_LEVELS else len(SKILL_LEVELS)


def sort_by_skill(procedures: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Procedures ordered novice, intermediate, expert, unknown; then operator, id."""
    return sorted(procedures, key=lambda p: (_skill_rank(p.get("skill")),
                                             p.get("operator") or "", p["procedure_id"]))


def _gesture_runs(t_s: np.ndarray, g: list[Any], end_s: float) -> list[tuple[float, float, str]]:
    runs: list[tuple[float, float, str]] = []
    start = 0
    for i in range(1, len(g) + 1):
        if i == len(g) or g[i] != g[start]:
            lab = g[start]
            if lab:
                stop = t_s[i] if i < len(g) else end_s
                runs.append((float(t_s[start]), float(stop), str(lab)))
            start = i
    return runs


def gather(data_root: str | os.PathLike[str], task: str, *, wait_s: float = 30.0,
           with_evaluation: bool = True) -> TaskReportData:
    """Read the current model of ``task`` and what the page needs."""
    data_root = Path(data_root)
    with warehouse.reader(data_root, wait_s=wait_s) as con:
        model = warehouse.current_model(con, task)
        if model is None:
            raise ReportError(f"task {task!r} has no current model in {data_root} "
                              "(run `tsc-pipeline run` or `tsc-pipeline demo` first)")
        model_id = str(model["model_id"])
        clusters = reads.model_clusters(con, model_id)
        procedures = sort_by_skill(reads.segmented_procedures(con, model_id))
        transitions = reads.model_transitions(con, model_id)
        seg_rows = reads.model_segments(con, model_id)
        stability = {int(r["cluster_id"]): r
                     for r in reads.latest_cluster_stability(con, model_id)}
        procs_eval = (ev_mod.load_procedure_labels(con, data_root, model_id, task,
                                                   annotated_only=True).procedures
                      if with_evaluation else [])
    notes: list[str] = []
    segments: dict[str, list[dict[str, Any]]] = {}
    for s in seg_rows:
        segments.setdefault(s["procedure_id"], []).append(s)
    by_proc: dict[str, list[dict[str, Any]]] = {}
    for t in transitions:
        t["positions"] = {}
        by_proc.setdefault(t["procedure_id"], []).append(t)
    gestures: dict[str, list[tuple[float, float, str]]] = {}
    for p in procedures:
        pid = p["procedure_id"]
        try:
            kin = lake.read_kinematics(data_root, task, pid)
        except lake.READ_ERRORS as exc:  # missing or damaged: the page shows the others
            notes.append(f"{pid} left out: {type(exc).__name__}: {exc}")
            continue
        t_s = (kin.column(T_NS).to_numpy() - int(p["start_ns"])) / 1e9
        g = kin.column(GESTURE_COLUMN).to_pylist()
        gestures[pid] = _gesture_runs(t_s, g, (int(p["end_ns"]) - int(p["start_ns"])) / 1e9)
        mine = by_proc.get(pid, [])
        for t, pos in zip(mine, positions_at_frames(kin, [int(t["frame"]) for t in mine],
                                                    FEATURE_ARMS), strict=True):
            t["positions"] = pos
    arms = [a for a in FEATURE_ARMS if any(a in t["positions"] for t in transitions)]
    ellipsoids, source = _ellipsoids(model_path(data_root, task, model_id), clusters,
                                     transitions, arms, notes)
    evaluation = None
    if procs_eval and any(filled_gestures(p.gestures) is not None for p in procs_eval):
        kept = [c for c in clusters if not c["pruned"]]
        windows = {int(c["cluster_id"]): (float(c["time_lo_s"]), float(c["time_hi_s"]))
                   for c in kept}
        evaluation = ev_mod.evaluate_labels(procs_eval, windows, model_id=model_id, task=task,
                                            n_tsc_clusters=len(kept))
    return TaskReportData(task, model, clusters, procedures, transitions, segments, gestures,
                          ellipsoids, source, evaluation, notes, stability)


def _ellipsoids(artifact_path: Path, clusters: Sequence[dict[str, Any]],
                transitions: Sequence[dict[str, Any]], arms: Sequence[str], notes: list[str]
                ) -> tuple[dict[str, list[plots.Ellipsoid]], str]:
    """Panel (b)'s ellipsoids and where they come from (``TaskReportData.ellipsoid_source``):
    the model's, mapped back to metres; else fitted to the transitions' positions, when the
    model standardised positions within each procedure ("positions") or its file is unusable
    ("empirical", with a note)."""
    try:
        artifact = load_model(artifact_path, model_id=artifact_path.stem)
        scaler = TaskStandardizer.from_dict(artifact["standardizer"])
        ellipsoids = position_ellipsoids(clusters, scaler, arms)
    except (FileNotFoundError, ValueError, KeyError, TypeError) as exc:
        notes.append(f"ellipsoids from the transitions' positions (model artifact unusable: "
                     f"{exc})")
        return empirical_ellipsoids(transitions, arms), "empirical"
    positions = [arm_column(a, s) for a in arms for s in ("x", "y", "z")]
    if within_procedure(scaler, positions):  # no common scale: draw them in metres
        return empirical_ellipsoids(transitions, arms), "positions"
    return ellipsoids, "model"


def timeline_rows(data: TaskReportData) -> list[plots.TimelineRow]:
    """One timeline row per procedure (in ``data.procedures`` order)."""
    rows = []
    for p in data.procedures:
        pid, t0 = p["procedure_id"], int(p["start_ns"])
        segs = sorted(data.segments.get(pid, []), key=lambda s: s["segment_index"])
        label = f"{pid} ({p.get('skill') or 'unknown'})"
        rows.append(plots.TimelineRow(
            label,
            [((s["start_ns"] - t0) / 1e9, (s["end_ns"] - t0) / 1e9, s["start_cluster_id"])
             for s in segs],
            data.gestures.get(pid, []),
        ))
    return rows


def _arrays(data: TaskReportData, arms: Sequence[str]):
    status = [t["status"] for t in data.transitions]
    cluster = [t["cluster_id"] for t in data.transitions]
    points = {arm: np.array([t["positions"].get(arm, (np.nan,) * 3) for t in data.transitions],
                            dtype=float).reshape(-1, 3) for arm in arms}
    return points, status, cluster


def _esc(v: Any) -> str:
    return html.escape("" if v is None else str(v))


_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;
max-width:1200px;color:#222;padding:0 1em}
h1{font-size:1.5em}h2{font-size:1.15em;margin-top:2em;border-bottom:1px solid #ddd}
table{border-collapse:collapse;font-size:.9em}td,th{padding:.25em .7em;border-bottom:1px solid
#eee;text-align:right}th{background:#f6f6f6}td.l,th.l{text-align:left}
.sw{display:inline-block;width:.9em;height:.9em;border-radius:2px;vertical-align:middle;
margin-right:.4em}img{max-width:100%;border:1px solid #eee}.muted{color:#777}
tr.pruned td{color:#999}
"""


def _cluster_table(data: TaskReportData) -> str:
    n_procs = int(data.model.get("n_procedures") or len(data.procedures) or 1)
    kept_counts: dict[int, int] = {}
    for t in data.transitions:
        if t["status"] == KEPT and t["cluster_id"] is not None:
            kept_counts[int(t["cluster_id"])] = kept_counts.get(int(t["cluster_id"]), 0) + 1
    agreement = ({a.cluster_id: a for a in data.evaluation.clusters}
                 if data.evaluation is not None else None)
    head = ("<tr><th class=l>cluster</th><th>time interval (s)</th><th>transitions</th>"
            "<th>procedures</th><th>support</th><th>kept transitions (all procedures)</th>"
            + ("" if agreement is None else
               "<th>annotated procedures where it holds one switch</th>")
            + ("<th>stability</th><th>cohesion</th>" if data.stability else "")
            + "<th class=l>status</th></tr>")
    rows = []
    for c in sorted(data.clusters, key=lambda c: (c["pruned"], c["time_lo_s"])):
        cid = int(c["cluster_id"])
        sw = "" if c["pruned"] else f'<span class=sw style="background:{cluster_hex(cid)}"></span>'
        rows.append(
            f'<tr class="{"pruned" if c["pruned"] else "kept"}">'
            f"<td class=l>{sw}cluster {cid}</td>"
            f"<td>{c['time_lo_s']:.2f} – {c['time_hi_s']:.2f}</td>"
            f"<td>{c['n_transitions']}</td><td>{c['n_procedures']}</td>"
            f"<td>{100 * c['n_procedures'] / n_procs:.0f} %</td>"
            f"<td>{kept_counts.get(cid, 0)}</td>"
            + ("" if agreement is None else f"<td>{_one_switch_text(agreement.get(cid))}</td>")
            + (_stability_cells(data.stability.get(cid)) if data.stability else "")
            + f"<td class=l>{_status_text(c)}</td></tr>"
        )
    return f"<table>{head}{''.join(rows)}</table>"


#: How the cluster table names each pruning rule (``transition_clusters.pruned_by``).
_PRUNED_BY_TEXT = {PRUNED_BY_RHO: "pruned (support under rho)",
                   PRUNED_BY_TRANSIENT_MERGE: "pruned (thinned by the transient merge)"}


def _status_text(cluster: dict[str, Any]) -> str:
    """``kept``, or which rule pruned the cluster."""
    if not cluster["pruned"]:
        return "kept"
    return _PRUNED_BY_TEXT.get(cluster.get("pruned_by"), "pruned")


def _stability_cells(row: dict[str, Any] | None) -> str:
    """A kept cluster's stability and cohesion to two places; "–" for one not assessed."""
    return "".join(f"<td>{'–' if row is None or row[k] is None else format(row[k], '.2f')}</td>"
                   for k in ("stability", "cohesion"))


def _one_switch_text(a: ev_mod.ClusterAgreement | None) -> str:
    """"k of n (p %)" for a cluster the evaluation scored; "–" for one it did not (pruned,
    or with no kept transition in an annotated procedure)."""
    if a is None or not a.n_procedures:
        return "–"
    return (f"{a.n_one_switch} of {a.n_procedures} "
            f"({ev_mod.percent_text(a.n_one_switch / a.n_procedures)} %)")


def _stability_caption(data: TaskReportData) -> str:
    """What the stability column is, from the latest assessment's rows ("" without one)."""
    if not data.stability:
        return ""
    row = next(iter(data.stability.values()))
    return (" Stability: of the kept cluster's transitions, the share that refits of the same "
            f"procedures with random states {_esc(row['refit_random_states'])} keep again "
            f"within {row['window_s']:g} s in the same procedure; cohesion: the share they "
            "keep in one of their own clusters (<code>tsc-pipeline stability</code>; no "
            "annotation read).")


def _evaluation_html(e: ev_mod.Evaluation) -> str:
    pct, frac = ev_mod.percent_text, ev_mod.fraction_text
    return (
        "<table><tr><th class=l></th><th>No. of surgeme segments</th>"
        "<th>No. of segments + C/P</th><th>No. of TSC clusters</th><th>TSC-Surgeme (%)</th>"
        "<th>Surgeme-TSC (%)</th></tr>"
        f"<tr><td class=l>{_esc(e.task)} (this model, {e.n_procedures} annotated procedures)"
        f"</td><td>{e.annotated_segments_mean:.1f} ± {e.annotated_segments_sd:.1f}</td>"
        f"<td>{e.compacted_segments_mean:.1f} ± {e.compacted_segments_sd:.2f}</td>"
        f"<td>{e.n_tsc_clusters}</td><td>{pct(e.tsc_surgeme)}</td><td>{pct(e.surgeme_tsc)}</td>"
        "</tr><tr class=pruned><td class=l>paper, needle passing (JIGSAWS)</td><td>19.3 ± 3.2"
        "</td><td>14.4 ± 2.57</td><td>11</td><td>83</td><td>74</td></tr>"
        "<tr class=pruned><td class=l>paper, suturing (JIGSAWS)</td><td>20.3 ± 3.5</td>"
        "<td>15.9 ± 3.11</td><td>13</td><td>73</td><td>66</td></tr></table>"
        f"<p>Boundaries within ±{e.boundary_tolerance_s:g} s of an annotated gesture switch: "
        f"precision {frac(e.boundary_precision)}, recall {frac(e.boundary_recall)}, "
        f"F1 {frac(e.boundary_f1)}. NMI (geometric) {e.nmi:.2f}; edit score {e.edit_score:.2f}; "
        f"TSC segments per procedure {e.tsc_segments_mean:.1f}. A cluster's extent in a "
        f"procedure is its kept transitions there ±{e.boundary_tolerance_s:g} s; with the "
        f"clusters' global time windows instead, TSC-Surgeme {pct(e.window_tsc_surgeme)} % and "
        f"Surgeme-TSC {pct(e.window_surgeme_tsc)} %. 95 % intervals over these procedures "
        f"(bootstrap, the model fixed): TSC-Surgeme {pct(e.tsc_surgeme_ci_lo)}–"
        f"{pct(e.tsc_surgeme_ci_hi)} %, Surgeme-TSC {pct(e.surgeme_tsc_ci_lo)}–"
        f"{pct(e.surgeme_tsc_ci_hi)} %, boundary F1 {frac(e.boundary_f1_ci_lo)}–"
        f"{frac(e.boundary_f1_ci_hi)}. Annotations are used only here, never by the model.</p>"
        + _switches_html(e)
    )


def _switches_html(e: ev_mod.Evaluation) -> str:
    """Which annotated switches were found, by gesture pair, grouped as ``evaluate`` prints
    them (``reports.switch_recall.pair_groups``)."""
    rows = []
    for name, pairs in pair_groups(e.switches):
        n, k = group_counts(pairs)
        rows.append(f"<tr><td class=l>{_esc(name)}</td><td>{n}</td><td>{k}</td>"
                    f"<td>{ev_mod.percent_text(k / n)}</td></tr>")
    if not rows:
        return ""
    return (f"<p>Annotated switches found (±{e.boundary_tolerance_s:g} s), by the gestures "
            "they join:</p><table><tr><th class=l>switch</th><th>switches</th><th>found</th>"
            f"<th>found (%)</th></tr>{''.join(rows)}</table>")


#: Panel (b)'s caption by ``TaskReportData.ellipsoid_source``.
_ELLIPSOID_CAPTIONS = {
    "model": "Ellipsoids of the model's clusters (position block of the state, back in metres "
             "through the task standardiser)",
    "positions": "Ellipsoids fitted to each cluster's kept transition positions, in metres as "
                 "in (a) (the model standardises positions within each procedure, so its own "
                 "ellipsoids have no common scale in metres)",
    "empirical": "Ellipsoids fitted to each cluster's kept transition positions",
}


def _img(path: Path, alt: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" alt="{_esc(alt)}" title="{path.name}">'


def render_html(data: TaskReportData, images: dict[str, Path]) -> str:
    """The page as a string (images embedded)."""
    m = data.model
    kept = [c for c in data.clusters if not c["pruned"]]
    n_by_status = {s: sum(t["status"] == s for t in data.transitions)
                   for s in TRANSITION_STATUSES}
    applied = len(data.procedures) - int(m.get("n_procedures") or 0)
    parts = [
        "<!doctype html><html lang=en><head><meta charset=utf-8>",
        f"<title>TSC report: {_esc(data.task)}</title><style>{_CSS}</style></head><body>",
        f"<h1>Transition State Clustering: {_esc(data.task)}</h1>",
        f"<p>Model <code>{_esc(m['model_id'])}</code>, trained {_esc(m.get('trained_at'))} on "
        f"{_esc(m.get('n_procedures'))} procedures"
        + (f" (+{applied} segmented with it since)" if applied > 0 else "")
        + f"; {_esc(m.get('n_regimes'))} regimes, {len(kept)} transition clusters kept, "
        f"{len(data.clusters) - len(kept)} pruned. Parameters: <code>{_esc(m.get('params'))}"
        f"</code>. Transition states: {n_by_status['kept']} kept, {n_by_status['pruned']} "
        f"pruned, {n_by_status['compacted']} compacted.</p>",
        "<h2>(a) Transition states in tool-tip space</h2>",
        "<p>Tool-tip position of each arm at every transition state (lake kinematics at the "
        "transition's frame). Kept states are coloured by cluster; pruned ones are grey "
        "crosses, compacted (loop) ones hollow grey circles.</p>",
        _img(images["states"], "transition states"),
        "<h2>(b) Transition clusters, 75 % confidence ellipsoids</h2>",
        "<p>" + _ELLIPSOID_CAPTIONS[data.ellipsoid_source]
        + "; radius the chi-square (3 dof) 0.75 quantile.</p>",
        _img(images["clusters"], "transition clusters"),
        "<h2>(c) Segments per procedure</h2>",
        "<p>One row per procedure, novices first; each segment coloured by the cluster of the "
        "transition that opens it" + (", annotated gestures in the thin bar below"
                                      if any(data.gestures.values()) else "") + ".</p>",
        _img(images["timeline"], "segments timeline"),
        "<h2>(d) Transition clusters</h2>",
        "<p>Support: share of the model's training procedures with a transition in the "
        "cluster, as fitted. A cluster is pruned when its support is under rho, or when "
        "one boundary per transient (the merge of two motion changes closer than the "
        "transient window) leaves it kept transitions in fewer than rho of the procedures: "
        "then its support as fitted can be above rho."
        + ("" if data.evaluation is None else
           " Where it holds one switch: the annotated procedures in which the kept cluster's "
           f"transitions come within ±{data.evaluation.boundary_tolerance_s:g} s of exactly "
           "one compacted gesture switch, of those with one of its transitions (TSC-Surgeme "
           "by cluster, section (e)).") + _stability_caption(data) + "</p>",
        _cluster_table(data),
    ]
    if data.evaluation is not None:
        parts += ["<h2>(e) Evaluation against the gesture annotations</h2>",
                  _evaluation_html(data.evaluation)]
    if data.notes:
        parts.append("<h2>Notes</h2><ul>" + "".join(f"<li>{_esc(n)}</li>" for n in data.notes)
                     + "</ul>")
    parts.append(f"<p class=muted>Generated {dt.datetime.now(dt.UTC):%Y-%m-%d %H:%M} UTC by "
                 "tsc-pipeline report.</p></body></html>")
    return "\n".join(parts)


def build_report(
    data_root: str | os.PathLike[str], task: str, out_dir: str | os.PathLike[str],
    *, wait_s: float = 30.0,
) -> Path:
    """Write ``out_dir/index.html`` and its PNGs for ``task``'s current model; returns the page."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ReportError(f"{out}: exists and is not a folder")
    data = gather(data_root, task, wait_s=wait_s)  # no model, no folder made
    out.mkdir(parents=True, exist_ok=True)
    arms = [a for a in FEATURE_ARMS if any(a in t["positions"] for t in data.transitions)]
    if not arms:
        raise ReportError(f"task {task!r}: no tool-tip position found for any transition "
                          "(lake kinematics missing?)")
    points, status, cluster = _arrays(data, arms)
    mid = data.model["model_id"]
    images = {
        "states": plots.plot_transition_states(
            points, status, cluster, out / STATES_PNG,
            f"{task}: transition states ({mid})"),
        "clusters": plots.plot_clusters(
            points, status, cluster, data.ellipsoids, out / CLUSTERS_PNG,
            f"{task}: transition clusters, 75 % confidence ellipsoids"),
        "timeline": plots.plot_timeline(
            timeline_rows(data), out / TIMELINE_PNG, f"{task}: segments per procedure"),
    }
    page = out / HTML_FILE
    atomic_write_bytes(page, render_html(data, images).encode("utf-8"))
    return page
