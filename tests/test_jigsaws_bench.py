"""benchmarks/jigsaws.py: its core (baselines and scoring on the lake's features), its tables,
its figure and its reading of a JIGSAWS layout, on a generated layout (the real data set is
never in the repository); one slow end-to-end run of the script itself."""

from __future__ import annotations

import importlib
import importlib.util
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import ModuleType, SimpleNamespace

import numpy as np
import pytest

from flows.features_flow import build_task_features
from ingest.jigsaws import import_jigsaws, write_jigsaws_layout
from ingest.pipeline import ingest_file
from reports.evaluate import DEFAULT_SURGEME_RHO, ProcedureLabels, compact_surgemes
from tsc import metrics
from tsc.labels import filled_gestures
from tsc.synthetic import simulate_task
from tsc.types import TransitionCluster

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks" / "jigsaws_bench"


def _bench(name: str) -> ModuleType:
    """A module of benchmarks/jigsaws_bench, loaded from its path (benchmarks/ is not on the
    import path: benchmarks/ingest.py would shadow the ingest package)."""
    if "jigsaws_bench" not in sys.modules:
        spec = importlib.util.spec_from_file_location(
            "jigsaws_bench", BENCH / "__init__.py", submodule_search_locations=[str(BENCH)])
        assert spec is not None and spec.loader is not None
        pkg = importlib.util.module_from_spec(spec)
        sys.modules["jigsaws_bench"] = pkg
        spec.loader.exec_module(pkg)
    return importlib.import_module(f"jigsaws_bench.{name}")


core, pipeline, report = _bench("core"), _bench("pipeline"), _bench("report")
sweep, diagnose = _bench("sweep"), _bench("diagnose")


@pytest.fixture(scope="module")
def layout(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A JIGSAWS layout of 3 simulated suturing procedures."""
    root = tmp_path_factory.mktemp("jigsaws")
    demos = simulate_task("suturing", 3, seed=5, operators=[("B", "novice"), ("E", "expert")])
    write_jigsaws_layout(demos, root)
    return root


@pytest.fixture(scope="module")
def bench_data(layout: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A data root with the layout imported, ingested and featurised as the pipeline does
    (without Prefect)."""
    work = tmp_path_factory.mktemp("bench")
    written = import_jigsaws(layout, work / "mcap").written
    data = work / "data"
    pids = []
    for path in written:
        out = ingest_file(path, data, known_sha256s=set(), known_procedures={})
        assert out.status == "ok", out
        pids.append(out.procedure_row["procedure_id"])
    build_task_features.fn(str(data), "suturing", sorted(pids))
    return data


@pytest.fixture(scope="module")
def procs(bench_data: Path) -> list:
    """The data root's suturing procedures as the benchmark reads them."""
    return core.load_task(bench_data, "suturing")


def _perfect(procs: list) -> list:
    """The annotation itself, at the model rows: gesture ids as labels, their switches."""
    vocab = core.gesture_vocabulary(procs)
    out = []
    for p in procs:
        g = filled_gestures(p.gestures)[p.rows]
        ids = np.array([vocab.index(str(v)) for v in g])
        out.append(core.procedure_labels(p, ids, metrics.boundaries_from_labels(ids)))
    return out


def test_load_task_reads_the_model_rate_features_and_the_30_hz_annotation(procs) -> None:
    assert [p.procedure_id for p in procs] == ["Suturing_B001", "Suturing_B002",
                                               "Suturing_E001"]
    for p in procs:
        assert p.X.shape[0] == p.rows.size and p.X.shape[1] > 0
        assert p.times_s.size == p.gestures.size
        # the default model rate (10 Hz) keeps every 3rd of the lake's 30 Hz rows
        np.testing.assert_array_equal(p.rows, np.arange(0, p.times_s.size, 3))


def test_the_table_has_one_row_per_method_and_the_documented_columns(procs) -> None:
    rows = core.task_rows(procs, chance_seeds=(0, 1))
    k = len(core.gesture_vocabulary(procs))
    assert [r.method for r in rows] == [
        "chance (uniform boundaries, mean of 2 seeds)", f"K-Means (k={k})", f"GMM+T (k={k})",
        f"GMM+HMM (k={k})", "PELT, l2 (ruptures), pen = d log T",
        "PELT, rbf (ruptures), pen = log T"]
    for r in rows:
        assert r.n_scored == 3
        assert 0.0 <= r.f1_1s <= r.f1_2s <= 1.0  # a wider tolerance never matches fewer
        assert r.time_s >= 0 and r.peak_mb > 0
        assert len(r.predictions) == 3
    lines = report.task_table(rows).splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header == list(report.TASK_TABLE_COLUMNS)
    assert len(lines) == 2 + len(rows)
    assert all(line.count("|") == len(header) + 1 for line in lines)


def test_chance_scores_below_a_perfect_predictor(procs) -> None:
    perfect = core.score("perfect", _perfect(procs))
    assert perfect.f1_1s == 1.0 and perfect.precision_1s == 1.0
    assert perfect.changepoint_nmi > 0.95 and perfect.edit_score == 1.0
    chance = core.chance_row(procs, len(core.gesture_vocabulary(procs)), seeds=(0, 1, 2))
    assert chance.f1_1s < perfect.f1_1s - 0.2
    assert chance.changepoint_nmi < perfect.changepoint_nmi
    assert chance.nmi < perfect.nmi and chance.edit_score < perfect.edit_score
    # chance draws as many boundaries as the annotation has switches
    assert chance.boundaries_mean == pytest.approx(perfect.boundaries_mean, abs=0.5)


def test_chance_is_reproducible_per_seed_and_differs_between_seeds(procs) -> None:
    a = core.chance_prediction(procs, 5, seed=1)
    b = core.chance_prediction(procs, 5, seed=1)
    c = core.chance_prediction(procs, 5, seed=2)
    np.testing.assert_array_equal(a[0].kept_times_s, b[0].kept_times_s)
    assert not np.array_equal(a[0].kept_times_s, c[0].kept_times_s)


def test_procedures_without_a_prediction_are_counted_and_precision_is_not_invented(
        procs) -> None:
    empty = [core.procedure_labels(p, np.zeros(p.rows.size, dtype=int), np.array([], int))
             for p in procs]
    row = core.score("nothing", empty)
    assert row.n_no_boundary == 3 and row.boundaries_mean == 0.0
    assert np.isnan(row.precision_1s) and np.isnan(row.precision_2s)  # undefined, not 1.0
    assert row.recall_1s == 0.0 and row.f1_1s == 0.0
    assert "| nothing | n/a | 0.00 | **0.00** | n/a |" in report.task_table([row])
    assert row.changepoint_nmi == 0.0
    assert np.isnan(row.tsc_surgeme) and np.isnan(row.surgeme_tsc)


def test_every_row_gets_table1s_measures_and_one_cluster_per_switch_scores_full_marks(
        procs) -> None:
    filled = [filled_gestures(p.gestures) for p in procs]
    compacted = compact_surgemes(filled, DEFAULT_SURGEME_RHO)
    one_each = []
    for p, c in zip(procs, compacted, strict=True):
        at_rows = c[p.rows]
        b = metrics.boundaries_from_labels(at_rows)
        one_each.append(core.procedure_labels(
            p, metrics.labels_from_boundaries(b, p.rows.size), b))  # a new id per segment
    row = core.score("one cluster per switch", one_each)
    assert row.tsc_surgeme == 1.0 and row.surgeme_tsc == 1.0
    # the gestures themselves as clusters: a gesture entered again holds several switches
    perfect = core.score("perfect", _perfect(procs))
    assert perfect.tsc_surgeme < 1.0
    cells = report.task_table([row, perfect]).splitlines()[2].split("|")
    assert [c.strip() for c in cells[11:13]] == ["100", "100"]


def test_table1_puts_the_paper_rows_beside_this_run(procs) -> None:
    ev = core.evaluations(_perfect(procs))[1.0]
    blocks = [report.TaskBlock("suturing", [], 3, [], ev),
              report.TaskBlock("knot_tying", [], 3, [], None)]
    text = report.table1(blocks)
    assert "| suturing | paper | 20.3 ± 3.5 | 15.9 ± 3.11 | 13 | 73 | 66 |" in text
    assert "| knot_tying | this run | no model |" in text
    assert "| knot_tying | paper | — |" in text
    assert f"{ev.annotated_segments_mean:.2f} ± {ev.annotated_segments_sd:.2f}" in text
    # this run's fractions carry their interval over procedures
    def pct(v: float) -> str:
        return f"{100 * v:.0f}"

    assert (f"| {pct(ev.tsc_surgeme)} ({pct(ev.tsc_surgeme_ci_lo)}–{pct(ev.tsc_surgeme_ci_hi)}) "
            f"| {pct(ev.surgeme_tsc)} ({pct(ev.surgeme_tsc_ci_lo)}–"
            f"{pct(ev.surgeme_tsc_ci_hi)}) |") in text
    assert ev.tsc_surgeme_ci_lo <= ev.tsc_surgeme <= ev.tsc_surgeme_ci_hi


def test_the_lead_over_a_baseline_is_resampled_on_the_same_procedures(procs) -> None:
    perfect = core.score("perfect", _perfect(procs))
    chance = core.chance_row(procs, len(core.gesture_vocabulary(procs)), seeds=(0,))
    assert core.f1_lead_interval(perfect, perfect) == (0.0, 0.0)
    lo, hi = core.f1_lead_interval(perfect, chance)
    assert 0 < lo <= perfect.f1_1s - chance.f1_1s <= hi
    lo_r, hi_r = core.f1_lead_interval(chance, perfect)
    assert (lo_r, hi_r) == pytest.approx((-hi, -lo))
    counts = core.boundary_counts(perfect.predictions)
    assert sorted(counts) == sorted(p.procedure_id for p in procs)
    assert all(c[0] == c[1] == c[2] for c in counts.values())  # every switch found, no more


def test_the_figure_is_written_as_a_png(procs, tmp_path: Path) -> None:
    rows = core.task_rows(procs, chance_seeds=(0,), only=["PELT, l2"])
    tsc = core.score("TSC", _perfect(procs))
    block = report.TaskBlock("suturing", [tsc, *rows], 3, core.gesture_vocabulary(procs))
    out = report.plot_results([block], tmp_path / "fig.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_unseen_procedures_are_each_segmented_by_a_model_fitted_without_them(procs) -> None:
    from flows.training_flow import _estimator, model_params

    unseen = core.tsc_unseen_prediction(procs, folds=5)  # 3 procedures: 3 folds of one
    assert [p.procedure_id for p in unseen.procedures] == [p.procedure_id for p in procs]
    assert len(unseen.n_clusters) == 3
    assert all(len(p.kept_times_s) for p in unseen.procedures)  # something to compare
    for k, (proc, got) in enumerate(zip(procs, unseen.procedures, strict=True)):
        others = [p for p in procs if p is not proc]  # the reference: a fit without it
        est = _estimator(model_params(random_state=0), proc.columns)
        est.fit([p.X for p in others], times=[p.times_s[p.rows] for p in others])
        seg = est.segment(proc.X, times=proc.times_s[proc.rows])
        np.testing.assert_allclose(got.kept_times_s, proc.times_s[proc.rows[seg.transitions]])
        # each fold's cluster ids are its own: offset so pooled measures keep them apart
        assert all(1000 * k <= c < 1000 * (k + 1) for c in got.kept_clusters)
        assert {c for c in got.kept_clusters} <= set(unseen.cluster_windows)
    with pytest.raises(ValueError, match="2 folds"):
        core.tsc_unseen_prediction(procs[:1])


def test_the_figure_sets_tsc_beside_the_best_baseline_not_beside_another_tsc_row(procs) -> None:
    rows = core.task_rows(procs, chance_seeds=(0,), only=["PELT"])
    tsc = core.score("TSC (product defaults)", _perfect(procs))
    unseen = core.score("TSC on unseen procedures (3-fold, `segment`)", _perfect(procs))
    best = max(rows, key=lambda r: r.f1_1s)
    assert unseen.f1_1s > best.f1_1s  # a TSC row would win if it were a candidate
    assert report.best_baseline([tsc, unseen, *rows]) is best
    assert report.best_baseline([tsc, unseen]) is None


def test_the_switch_table_shows_frequent_pairs_and_sums_the_rest() -> None:
    from reports.switch_recall import PairRecall

    tsc = [PairRecall("G2", "G3", 60, 3), PairRecall("G3", "G6", 36, 30),
           PairRecall("G1", "G5", 2, 1), PairRecall("G9", "G6", 2, 0)]
    pelt = [PairRecall("G2", "G3", 60, 6), PairRecall("G3", "G6", 36, 20),
            PairRecall("G1", "G5", 2, 2)]
    lines = report.switch_table([("TSC", tsc), ("PELT", pelt)]).splitlines()
    assert lines[0] == "| switch | switches | share (%) | found by TSC (%) | found by PELT (%) |"
    assert lines[2] == "| G2 → G3 | 60 | 60 | 3 (5) | 6 (10) |"
    assert lines[3] == "| G3 → G6 | 36 | 36 | 30 (83) | 20 (56) |"
    assert lines[4] == "| 2 other pairs | 4 | 4 | 1 (25) | 2 (50) |"  # under 5 % each
    assert lines[5] == "| all | 100 | 100 | 34 (34) | 28 (28) |"
    assert report.switch_table([]) == ""


def test_layout_counts_report_missing_and_empty_files(layout: Path, tmp_path: Path) -> None:
    sub = pipeline.subset_layout(layout, tmp_path / "sub")
    (sub / "Suturing" / "transcriptions" / "Suturing_B002.txt").unlink()
    kin = sub / "Suturing" / "kinematics" / "AllGestures"
    (kin / "Suturing_E001.txt").unlink()
    (kin / "Suturing_E001.txt").write_text("")
    (sub / "Suturing" / "transcriptions" / "Suturing_C001.txt").write_text("1 10 G1\n")
    [c] = pipeline.layout_counts(sub)
    assert (c.task, c.kinematics, c.empty_kinematics, c.transcriptions) == ("suturing", 3, 1, 3)
    assert (c.both, c.kinematics_only, c.transcription_only, c.meta_file) == (1, 1, 1, True)
    assert [t.task for t in pipeline.layout_counts(sub, ["needle_passing"])] == []
    few = pipeline.subset_layout(layout, tmp_path / "few", ["suturing"], limit=2)
    assert [t.kinematics for t in pipeline.layout_counts(few)] == [2]


def test_training_times_come_from_the_progress_lines() -> None:
    progress = "\n".join([
        "[tsc-pipeline   10.0s] train: tasks to retrain: a, b",
        "[tsc-pipeline   12.5s] train: suturing on 29 procedures",
        "[tsc-pipeline   30.0s] train: suturing: 0 clusters, model suturing-1",
        "[tsc-pipeline   31.0s] train: knot_tying on 3 procedures",
        "[tsc-pipeline   33.0s] train: knot_tying: FAILED (boom)",
        "[tsc-pipeline   34.0s] train: needle_passing on 3 procedures",
    ])
    assert pipeline.training_times(progress) == {"suturing": 17.5, "knot_tying": 2.0}


def test_the_flow_time_comes_from_the_run_summary() -> None:
    run = pipeline.PipelineRun([], 0, 100.0, 1.0, "tasks retrained  x\ntime taken   75.7 s\n", "")
    assert run.flow_s == 75.7
    assert np.isnan(pipeline.PipelineRun([], 0, 1.0, 1.0, "", "").flow_s)


@pytest.mark.slow
def test_the_script_runs_end_to_end_on_a_generated_layout(
        layout: Path, tmp_path: Path, prefect_harness: str) -> None:
    out = tmp_path / "results"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "jigsaws.py"), str(layout), "--out", str(out),
         "--data", str(tmp_path / "data"), "--prefect-api-url", prefect_harness],
        capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    text = (out / "jigsaws.md").read_text()
    assert "| suturing | 3 | 0 | 3 | 3 | 0 | 0 | yes |" in text  # the layout's counts
    assert "3 recordings written, 0 trials skipped" in text
    assert "| TSC (product defaults) |" in text and "| suturing | paper |" in text
    unseen = next(r for r in text.splitlines() if r.startswith("| TSC on unseen procedures"))
    assert unseen.startswith("| TSC on unseen procedures (3-fold, `segment`) |")
    assert unseen.split("|")[10].strip() == "n/a"  # the edit score: no cross-fold matching
    assert "held-out task" in text and "](jigsaws.png)" in text
    assert "- Kept clusters holding one switch (±1 s) in most of their procedures: " in text
    assert "- Stability (`tsc-pipeline stability`: the share of refits with random states 1–3" \
        in text and "mean " in text
    assert "an existing Prefect server" in text
    assert "| switch | switches | share (%) | found by TSC (%) | found by TSC's candidates (%)" \
        in text and "\n| all | " in text
    assert (out / "jigsaws.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "data" / "warehouse.duckdb").is_file()  # --data is kept


def test_a_sweep_override_replaces_one_pipeline_parameter_and_keeps_the_others(procs) -> None:
    est = core.fit_tsc(procs, 3, {"rho": 0.9})
    assert (est.rho, est.random_state) == (0.9, 3)
    default = core.fit_tsc(procs, 3)
    assert default.rho != 0.9
    assert {k: v for k, v in est.get_params().items() if k != "rho"} == \
        {k: v for k, v in default.get_params().items() if k != "rho"}


def test_a_sweep_row_is_what_evaluate_scores_for_that_refit(procs) -> None:
    (row,) = sweep.sweep(procs, (1,), {"rho": 0.5})
    pred, n = core.tsc_prediction(procs, 1, {"rho": 0.5})
    ev = core.evaluations(pred, n_clusters=n)[1.0]
    assert row.random_state == 1 and row.kept_clusters == n
    assert (row.recall, row.f1, row.tsc_surgeme, row.surgeme_tsc) == (
        ev.boundary_recall, ev.boundary_f1, ev.tsc_surgeme, ev.surgeme_tsc)
    strict, lax = sweep.sweep(procs, (1,), {"rho": 1.0}), sweep.sweep(procs, (1,), {"rho": 0.01})
    assert strict[0].kept_clusters <= lax[0].kept_clusters  # rho only ever prunes more


def test_random_states_read_ranges_and_lists_in_order() -> None:
    assert sweep.random_states("0-3,7") == (0, 1, 2, 3, 7)
    assert sweep.random_states("5") == (5,)
    with pytest.raises(sweep.SweepError, match="'x' is not N or N-M"):
        sweep.random_states("0-2,x")


def test_overrides_read_json_else_strings_and_refuse_unknown_or_fixed_keys() -> None:
    assert sweep.overrides(["rho=0.35", "regime_merge_tol=null", "regime_pruning=absorb"]) == {
        "rho": 0.35, "regime_merge_tol": None, "regime_pruning": "absorb"}
    with pytest.raises(sweep.SweepError, match="--set rhoo: not a parameter"):
        sweep.overrides(["rhoo=1"])
    with pytest.raises(sweep.SweepError, match="--set random_state: not a parameter"):
        sweep.overrides(["random_state=1"])  # what a sweep varies
    with pytest.raises(sweep.SweepError, match="expected KEY=VALUE"):
        sweep.overrides(["rho"])


def test_the_held_out_task_is_refused_unless_a_default_is_to_be_reported_on_it() -> None:
    with pytest.raises(sweep.SweepError, match="needle_passing is the held-out task"):
        sweep.check_task("needle_passing", report_held_out=False)
    sweep.check_task("needle_passing", report_held_out=True)
    sweep.check_task("suturing", report_held_out=False)


def test_the_sweep_table_ends_with_the_mean_and_sd_of_its_rows() -> None:
    rows = [sweep.SweepRow(s, k, 0.5, 0.6, f1, 0.7, 0.8, 0) for s, k, f1 in
            ((0, 8, 0.60), (1, 10, 0.64))]
    text = sweep.table("knot_tying", {"rho": 0.4}, rows)
    lines = text.splitlines()
    assert lines[0] == "### knot_tying: rho=0.4"
    assert lines[-2].startswith("| **mean** | 9.0 | 0.500 | 0.600 | 0.620 | 70.0 | 80.0 |")
    assert lines[-1].startswith("| sd | 1.4 | 0.000 | 0.000 | 0.028 |")


def test_the_sweep_script_writes_its_table_and_exits_2_naming_a_bad_request(
        bench_data: Path, tmp_path: Path) -> None:
    script = [sys.executable, str(ROOT / "benchmarks" / "jigsaws_sweep.py"), str(bench_data)]
    out = tmp_path / "sweep.md"
    ok = subprocess.run([*script, "--task", "suturing", "--random-states", "0",
                         "--set", "rho=0.5", "--out", str(out)],
                        capture_output=True, text=True, timeout=300, check=False)
    assert ok.returncode == 0, ok.stderr[-3000:]
    assert out.read_text().startswith("### suturing: rho=0.5\n")
    assert "3 procedures, 1 refits" in ok.stdout
    held = subprocess.run([*script, "--task", "needle_passing"], capture_output=True,
                          text=True, timeout=300, check=False)
    assert held.returncode == 2 and "held-out task" in held.stderr
    empty = subprocess.run([*script, "--task", "knot_tying"], capture_output=True, text=True,
                           timeout=300, check=False)
    assert empty.returncode == 2 and "no features of task 'knot_tying'" in empty.stderr
    bad = subprocess.run([*script, "--task", "suturing", "--set", "rho=2"], capture_output=True,
                         text=True, timeout=300, check=False)
    assert bad.returncode == 2 and "suturing: rho must be in (0, 1], got 2" in bad.stderr


def _labelled(kept_s: list[float], clusters: list[int], pid: str = "P") -> ProcedureLabels:
    """A 30 s procedure at 10 Hz, gestures G1 | G2 | G3 switching at 10 s and 20 s."""
    t = np.arange(300) / 10.0
    gestures = np.array(["G1"] * 100 + ["G2"] * 100 + ["G3"] * 100, dtype=object)
    return ProcedureLabels(pid, t, gestures, np.zeros(300, dtype=np.int64),
                           np.array(kept_s, dtype=float), list(clusters))


def _cluster(cid: int, n_transitions: int, n_demos: int, width: float,
             region: int | None = None) -> TransitionCluster:
    return TransitionCluster(cluster_id=cid, state_mean=np.zeros(2), state_cov=np.eye(2) * 2.0,
                             time_lo=0.0, time_hi=1.0, n_transitions=n_transitions,
                             n_demos=n_demos, pruned=False, fraction_lo=0.5 - width / 2,
                             fraction_hi=0.5 + width / 2, region=region)


def test_a_transitions_stability_is_the_share_of_the_other_fits_keeping_one_near_it() -> None:
    fits = [diagnose.Fit(s, None, [_labelled(times, [0] * len(times))])
            for s, times in ((0, [1.0, 5.0]), (1, [1.2, 9.0]), (2, [0.9, 5.4]))]
    stability = diagnose.transition_stability(fits, window_s=0.5)
    np.testing.assert_allclose(stability[0][0], [1.0, 0.5])  # 1.0: both others; 5.0: fit 2
    np.testing.assert_allclose(stability[1][0], [1.0, 0.0])
    np.testing.assert_allclose(stability[2][0], [1.0, 0.5])
    alone = diagnose.transition_stability(fits[:1])
    assert np.isnan(alone[0][0]).all()  # no other fit: undefined, not 0


def test_each_cluster_row_counts_the_switches_its_extent_holds_per_procedure() -> None:
    # switches at 10 s and 20 s; cluster 0 at a switch, 1 far from both, 2 at both
    labels = [_labelled([9.6, 10.3, 15.0, 20.4], [2, 0, 1, 2], "A"),
              _labelled([9.5, 3.0], [0, 1], "B")]
    est = SimpleNamespace(clusters_=[_cluster(0, 2, 2, 0.1), _cluster(1, 2, 2, 0.3, region=4),
                                     _cluster(2, 2, 1, 0.2)])
    fit = diagnose.Fit(7, est, labels)
    stability = [np.array([0.5, 1.0, 0.0, 0.5]), np.array([0.0, 1.0])]
    rows = {r.cluster_id: r for r in diagnose.cluster_rows(fit, stability, tolerance_s=1.0)}
    assert rows[0].held == (0, 2, 0) and rows[0].holds_a_switch
    assert rows[1].held == (2, 0, 0) and not rows[1].holds_a_switch
    assert rows[2].held == (0, 0, 1) and not rows[2].holds_a_switch
    assert rows[2].statistics["support"] == 0.5 and rows[0].statistics["support"] == 1.0
    assert rows[1].statistics["slot"] == 1.0 and rows[0].statistics["slot"] == 0.0
    assert rows[1].statistics["aligned_width"] == pytest.approx(0.3)
    assert rows[0].statistics["stability"] == 0.5  # mean of its transitions' 1.0 and 0.0
    assert rows[0].statistics["log_det_covariance"] == pytest.approx(2 * np.log(2.0))


def test_separability_is_the_share_of_good_bad_pairs_ordered_ties_counting_half() -> None:
    rng = np.random.default_rng(3)
    holds, values = rng.integers(0, 2, 60), rng.integers(0, 5, 60)
    rows = [diagnose.ClusterRow(0, i, (int(h == 0), int(h == 1), 0), {"support": float(v)})
            for i, (h, v) in enumerate(zip(holds, values, strict=True))]
    good = [r.statistics["support"] for r in rows if r.holds_a_switch]
    bad = [r.statistics["support"] for r in rows if not r.holds_a_switch]
    reference = np.mean([1.0 if g > b else 0.5 if g == b else 0.0 for g in good for b in bad])
    assert diagnose.separability(rows, "support") == pytest.approx(reference)
    assert np.isnan(diagnose.separability([r for r in rows if r.holds_a_switch], "support"))


def test_a_transitions_stability_is_scored_against_lying_near_a_switch() -> None:
    # switches at 10 s and 20 s: the stable transitions are the ones near them
    fit = diagnose.Fit(0, None, [_labelled([10.2, 15.0, 19.9, 25.0], [0, 1, 2, 3])])
    assert diagnose.stability_separability([fit], [[np.array([0.9, 0.1, 0.8, 0.2])]]) == 1.0
    assert diagnose.stability_separability([fit], [[np.array([0.1, 0.9, 0.2, 0.8])]]) == 0.0
    unannotated = replace(fit.labels[0], gestures=np.full(300, None, dtype=object))
    assert np.isnan(diagnose.stability_separability(
        [diagnose.Fit(0, None, [unannotated])], [[np.array([0.9, 0.1, 0.8, 0.2])]]))


def test_dropping_clusters_removes_exactly_their_transitions_and_the_first_row_drops_none(
        procs) -> None:
    labels = [_labelled([10.0, 15.0, 20.0], [0, 1, 2])]
    (out,) = diagnose.without_clusters(labels, {1})
    assert out.kept_clusters == [0, 2] and out.kept_times_s.tolist() == [10.0, 20.0]
    assert labels[0].kept_clusters == [0, 1, 2]  # the input is left as it was
    fits = diagnose.refits(procs, (0, 1))
    stability = diagnose.transition_stability(fits)
    rows = [r for f, s in zip(fits, stability, strict=True)
            for r in diagnose.cluster_rows(f, s)]
    table = diagnose.tradeoff(fits, rows, "support", (-1.0, 2.0), drop_above=True)
    (_, none), (_, every), (_, nothing) = table
    evs = [core.evaluations(f.labels, n_clusters=len(f.kept_clusters))[1.0] for f in fits]
    assert none[0] == np.mean([len(f.kept_clusters) for f in fits]) > 0
    assert none[1] == pytest.approx(np.mean([e.boundary_f1 for e in evs]))
    assert every[0] == 0 and every[1] == 0.0  # every support is above -1: all dropped
    np.testing.assert_allclose(nothing, none)  # none is above 2


def test_the_diagnosis_script_reports_a_task_and_exits_2_naming_a_bad_request(
        bench_data: Path, tmp_path: Path) -> None:
    script = [sys.executable, str(ROOT / "benchmarks" / "jigsaws_diagnose.py"), str(bench_data)]
    out = tmp_path / "diagnosis.md"
    ok = subprocess.run([*script, "--task", "suturing", "--random-states", "0,1",
                         "--out", str(out)], capture_output=True, text=True, timeout=300,
                        check=False)
    assert ok.returncode == 0, ok.stderr[-3000:]
    text = out.read_text()
    assert text.startswith("### suturing, random states 0, 1\n")
    assert "| `stability` |" in text and "3 procedures, 2 refits" in text
    one = subprocess.run([*script, "--task", "suturing", "--random-states", "0"],
                         capture_output=True, text=True, timeout=300, check=False)
    assert one.returncode == 2 and "two random states at least" in one.stderr
    held = subprocess.run([*script, "--task", "needle_passing"], capture_output=True,
                          text=True, timeout=300, check=False)
    assert held.returncode == 2 and "held-out task" in held.stderr
