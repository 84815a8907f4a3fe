"""A run scores every model it publishes against its task's annotated procedures
(``flows.evaluation``), stores the evaluation as ``tsc-pipeline evaluate`` does, and says in
its summary how the new model compares with the one it replaced."""

from __future__ import annotations

import pytest
from conftest import run_flows, sql_rows

import flows.evaluation as evaluation
from flows import cli
from flows.summary import (
    RunSummary,
    TaskEvaluation,
    TaskTraining,
    evaluation_text,
    format_summary,
)
from reports.evaluate import NoAnnotationsError, evaluate_task


def _stored_f1(data, model_id: str) -> list[float]:
    return [r[0] for r in sql_rows(data, "SELECT boundary_f1 FROM evaluations WHERE model_id = ?",
                                   [model_id])]


@pytest.mark.slow
def test_a_run_scores_each_model_it_publishes_and_compares_it_with_the_one_it_replaced(
        prefect_harness, sim_recordings, extra_suturing_recording, tmp_path):
    data = tmp_path / "data"
    first = run_flows([sim_recordings], data)
    assert first.ok
    current = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    assert sorted(e.task for e in first.evaluated) == sorted(current)
    for e in first.evaluated:
        assert e.error is None and e.model_id == current[e.task]
        assert e.previous_model_id is None and e.n_procedures > 0
        # what was stored and summarised is what `tsc-pipeline evaluate` computes
        again = evaluate_task(data, e.task, store=False)
        assert _stored_f1(data, e.model_id) == [pytest.approx(again.boundary_f1)]
        assert e.boundary_f1 == pytest.approx(again.boundary_f1)
        assert e.tsc_surgeme == pytest.approx(again.tsc_surgeme)
    assert "evaluated on 4 annotated procedures: boundary F1" in format_summary(first)

    # A new suturing recording: only suturing is retrained, and evaluated beside its
    # predecessor's stored F1.
    second = run_flows([sim_recordings, extra_suturing_recording], data)
    assert second.ok and [e.task for e in second.evaluated] == ["suturing"]
    (e,) = second.evaluated
    assert e.previous_model_id == current["suturing"]
    assert e.previous_boundary_f1 == pytest.approx(_stored_f1(data, current["suturing"])[0])
    assert e.n_procedures == 5
    assert f"previous model {current['suturing']}: F1 " in format_summary(second)

    # Nothing new: nothing published, nothing evaluated again.
    n_rows = sql_rows(data, "SELECT count(*) FROM evaluations")
    assert run_flows([sim_recordings, extra_suturing_recording], data).evaluated == []
    assert sql_rows(data, "SELECT count(*) FROM evaluations") == n_rows == [(3,)]


@pytest.mark.slow
def test_a_current_model_left_unscored_is_scored_by_the_next_run_even_with_nothing_to_train(
        prefect_harness, sim_recordings, tmp_path):
    # As a run killed between publishing and scoring leaves it (here: --no-evaluate).
    data = tmp_path / "data"
    assert run_flows([sim_recordings], data, evaluate=False).evaluated == []
    current = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    night2 = run_flows([sim_recordings], data)
    assert night2.ok and night2.trained == []  # nothing new to train ...
    assert {e.task: e.model_id for e in night2.evaluated} == current  # ... but scored
    assert all(e.error is None and e.previous_model_id is None for e in night2.evaluated)
    assert run_flows([sim_recordings], data).evaluated == []  # once
    assert sql_rows(data, "SELECT count(*) FROM evaluations") == [(len(current),)]


@pytest.mark.slow
def test_a_model_scored_late_is_still_set_beside_the_one_it_replaced(
        prefect_harness, sim_recordings, extra_suturing_recording, tmp_path):
    data = tmp_path / "data"
    assert run_flows([sim_recordings], data).ok
    first = dict(sql_rows(data, "SELECT task, model_id FROM models WHERE is_current"))
    assert run_flows([sim_recordings, extra_suturing_recording], data, evaluate=False).ok
    late = run_flows([sim_recordings, extra_suturing_recording], data)
    (e,) = late.evaluated
    assert e.task == "suturing" and e.previous_model_id == first["suturing"]
    assert e.previous_boundary_f1 == pytest.approx(_stored_f1(data, first["suturing"])[0])


@pytest.mark.slow
def test_no_evaluate_publishes_the_models_and_scores_none(prefect_harness, sim_recordings,
                                                          tmp_path):
    data = tmp_path / "data"
    s = run_flows([sim_recordings], data, evaluate=False)
    assert s.ok and sorted(s.tasks_retrained) == ["circle_cutting", "suturing"]
    assert s.evaluated == []
    assert sql_rows(data, "SELECT count(*) FROM evaluations") == [(0,)]


def test_the_command_line_turns_the_evaluation_off_with_no_evaluate(tmp_path):
    parse = cli.build_parser().parse_args
    on = cli._pipeline_config(parse(["run", str(tmp_path), "--data", str(tmp_path)]))
    off = cli._pipeline_config(parse(["run", str(tmp_path), "--data", str(tmp_path),
                                      "--no-evaluate"]))
    assert on.evaluate is True and off.evaluate is False
    assert off.flow_parameters()["evaluate"] is False  # what `serve` stores for the schedule


def test_a_run_scores_a_sample_of_at_most_evaluate_max_procedures_unless_told_every_one(
        tmp_path):
    parse = cli.build_parser().parse_args
    base = ["run", str(tmp_path), "--data", str(tmp_path)]
    assert cli._pipeline_config(parse(base)).evaluate_max == 500
    assert cli._pipeline_config(parse([*base, "--evaluate-max", "40"])).evaluate_max == 40
    every = cli._pipeline_config(parse([*base, "--evaluate-max", "0"]))
    assert every.evaluate_max is None and every.flow_parameters()["evaluate_max"] is None
    with pytest.raises(cli.CliError, match="--evaluate-max must be >= 1"):
        cli._pipeline_config(parse([*base, "--evaluate-max", "-3"]))


def test_the_nightly_step_passes_its_sample_size_and_the_summary_names_a_sample(
        monkeypatch, tmp_path):
    seen = {}

    def fake(data_root, task, max_procedures=None):
        seen["max"] = max_procedures
        from reports.evaluate import Evaluation
        return Evaluation("m1", task, 2, 0.5, 0.5, 0.5, 0.5, 0.5, 1.0, 0.1, 0.2, 10.0, 1.0,
                          9.0, 1.0, 3, 4.0, n_annotated_procedures=7)

    monkeypatch.setattr(evaluation, "evaluate_task", fake)
    e = evaluation.evaluate_model.fn(str(tmp_path), "suturing", "m1", None, 2)
    assert seen["max"] == 2 and (e.n_procedures, e.n_annotated) == (2, 7)
    assert evaluation_text(e).startswith(
        "evaluated on 2 annotated procedures (a sample of 7: --evaluate-max; "
        "`tsc-pipeline evaluate` scores every one): boundary F1 0.50")
    whole = TaskEvaluation("suturing", "m1", n_procedures=7, n_annotated=7, boundary_f1=0.5,
                           tolerance_s=1.0)
    assert "evaluated on 7 annotated procedures: boundary F1 0.50" in evaluation_text(whole)


def test_a_failed_evaluation_is_reported_and_leaves_the_run_ok(monkeypatch, tmp_path):
    def broken(data_root, task, max_procedures=None):
        raise ValueError(f"{data_root}/lake/kinematics/task={task}/p1.parquet: bad footer")

    monkeypatch.setattr(evaluation, "evaluate_task", broken)
    result = evaluation.evaluate_model.fn(str(tmp_path), "suturing", "suturing-abc", None)
    assert result is not None and result.error.startswith("ValueError: ")
    assert "p1.parquet: bad footer" in result.error
    summary = RunSummary(trained=[TaskTraining("suturing", "suturing-abc", 4, 12, True)],
                         evaluated=[result])
    assert summary.ok  # the model is published: a missing score is not a failed run
    assert ("EVALUATION FAILED (model published): ValueError: " in format_summary(summary))


def test_a_task_without_annotations_is_not_evaluated(monkeypatch, tmp_path):
    def unannotated(data_root, task, max_procedures=None):
        raise NoAnnotationsError(f"task {task!r}: no procedure has gesture annotations")

    monkeypatch.setattr(evaluation, "evaluate_task", unannotated)
    assert evaluation.evaluate_model.fn(str(tmp_path), "suturing", "suturing-abc", None) is None


def test_the_summary_line_says_n_a_for_an_undefined_f1_and_when_the_predecessor_was_unscored():
    e = TaskEvaluation("suturing", "suturing-new", n_procedures=3, boundary_f1=None,
                       tolerance_s=1.0, tsc_surgeme=0.5, surgeme_tsc=0.25,
                       previous_model_id="suturing-old")
    assert evaluation_text(e) == (
        "evaluated on 3 annotated procedures: boundary F1 n/a (±1 s), TSC-Surgeme 50 %, "
        "Surgeme-TSC 25 %; previous model suturing-old: not evaluated")



def test_the_summary_line_names_a_procedure_left_out_for_an_unreadable_lake_file():
    e = TaskEvaluation("suturing", "suturing-new", n_procedures=3, boundary_f1=0.5,
                       tolerance_s=1.0, tsc_surgeme=0.5, surgeme_tsc=0.5,
                       unreadable={"p2": "ArrowInvalid: p2/kinematics.parquet: no footer",
                                   "p1": "FileNotFoundError: no kinematics for p1"})
    assert evaluation_text(e).endswith(
        "; 2 not scored, lake file unreadable (p1: FileNotFoundError: no kinematics for p1)")
