"""Evaluation against gesture annotations: the paper's Table 1 measures, exact on small cases."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from sample_root import sample_root_copy

import warehouse
from reports.evaluate import (
    ClusterAgreement,
    EvaluationError,
    ProcedureLabels,
    compact_surgemes,
    evaluate_labels,
    evaluate_task,
    format_evaluation,
    frame_labels,
    local_surgeme_agreement,
    scored_sample,
)
from reports.switch_recall import PairRecall
from tsc.labels import filled_gestures
from warehouse import reads

RATE = 10.0  # frames per second in the hand-made cases


def _proc(pid: str, spans: list[tuple[float, float, str]], kept: list[tuple[float, int]],
          ) -> ProcedureLabels:
    """A procedure whose gestures are ``spans`` and whose kept transitions are ``kept``."""
    end = spans[-1][1]
    t = np.arange(0.0, end, 1.0 / RATE)
    g = np.empty(t.size, dtype=object)
    for s, e, lab in spans:
        g[(t >= s) & (t < e)] = lab
    pred = np.full(t.size, -1, dtype=np.int64)
    for tt, c in kept:
        pred[t >= tt] = c
    return ProcedureLabels(pid, t, g, pred, np.array([k[0] for k in kept], dtype=float),
                           [k[1] for k in kept])


THREE = [(0.0, 10.0, "G1"), (10.0, 20.0, "G2"), (20.0, 30.0, "G3")]
WINDOWS = {0: (9.0, 11.0), 1: (19.0, 21.0)}


def _evaluate(procs, windows=WINDOWS, **kw):
    return evaluate_labels(procs, windows, model_id="m", task="suturing", n_tsc_clusters=2, **kw)


def test_a_segmentation_matching_the_annotation_scores_one_everywhere():
    procs = [_proc(f"p{i}", THREE, [(10.0 + 0.05 * i, 0), (20.0, 1)]) for i in range(3)]
    ev = _evaluate(procs)
    assert ev.n_procedures == 3
    assert ev.tsc_surgeme == 1.0 and ev.surgeme_tsc == 1.0
    assert ev.window_tsc_surgeme == 1.0 and ev.window_surgeme_tsc == 1.0
    assert (ev.boundary_precision, ev.boundary_recall, ev.boundary_f1) == (1.0, 1.0, 1.0)
    assert ev.nmi == pytest.approx(1.0, abs=0.02)
    assert ev.edit_score == 1.0
    assert (ev.annotated_segments_mean, ev.annotated_segments_sd) == (3.0, 0.0)
    assert ev.tsc_segments_mean == 3.0
    row = ev.row()
    assert row["n_tsc_clusters"] == 2 and row["boundary_tolerance_s"] == 1.0
    assert row["window_tsc_surgeme"] == 1.0 and row["compacted_segments_mean"] == 3.0
    assert row["tsc_segments_mean"] == 3.0
    nan = _evaluate(procs)
    nan.window_surgeme_tsc = float("nan")
    assert nan.row()["window_surgeme_tsc"] is None  # stored as NULL


def test_a_boundary_outside_the_tolerance_is_missed():
    # second transition 2.5 s late: one of two boundaries matched within +-1 s, not within 0.5
    procs = [_proc("p0", THREE, [(10.0, 0), (22.5, 1)])]
    ev = _evaluate(procs)
    assert (ev.boundary_precision, ev.boundary_recall) == (0.5, 0.5)
    # cluster 1's extent (22.5 +- 1 s) holds no switch; the switch at 20 s is in no cluster
    assert ev.tsc_surgeme == 0.5 and ev.surgeme_tsc == 0.5
    assert _evaluate(procs, tolerance_s=3.0).boundary_recall == 1.0


def test_one_cluster_holding_two_switches_is_not_a_match():
    kept = [(np.array([10.0, 20.0]), [0, 0])]  # the same cluster at both switches
    agreement = local_surgeme_agreement(kept, [np.array([10.0, 20.0])], 1.0)
    assert agreement.tsc_surgeme == 0.0  # its one cluster holds two switches
    assert agreement.surgeme_tsc == 1.0  # each switch is in exactly one cluster
    overlapping = [(np.array([10.0, 10.5]), [0, 1])]
    agreement = local_surgeme_agreement(overlapping, [np.array([10.2, 30.0])], 1.0)
    assert agreement.surgeme_tsc == 0.0  # 10.2 in two clusters, 30 in none
    # each cluster holds exactly one switch (the shared one): TSC-Surgeme counts per cluster
    assert agreement.tsc_surgeme == 1.0


def test_unlabelled_frames_take_the_previous_gesture():
    g = np.array(["", None, "G1", "", "G2", None], dtype=object)
    assert filled_gestures(g).tolist() == ["G1", "G1", "G1", "G1", "G2", "G2"]
    assert filled_gestures(np.array(["", None], dtype=object)) is None


def test_surgeme_compaction_and_pruning_as_in_the_paper():
    a = np.array("G1 G2 G3 G2 G3 G6 G4".split(), dtype=object)  # a retried G2 G3
    b = np.array("G1 G2 G3 G9 G6 G4".split(), dtype=object)  # G9 used once
    c = np.array("G1 G2 G3 G6 G4".split(), dtype=object)
    out = compact_surgemes([a, b, c], rho=0.8)
    assert out[0].tolist() == "G1 G2 G3 G3 G3 G6 G4".split()  # loop folded into G3
    assert out[1].tolist() == "G1 G2 G3 G3 G6 G4".split()  # rare G9 merged into G3
    assert out[2].tolist() == c.tolist()
    # the task's own repetition (a 4-gesture throw, twice) is not a retry
    throws = np.array("G2 G3 G6 G4 G2 G3 G6 G4".split(), dtype=object)
    assert compact_surgemes([throws], rho=0.8)[0].tolist() == throws.tolist()


def test_frame_labels_follow_the_segments():
    segs = [
        {"segment_index": 0, "start_ns": 0, "start_cluster_id": None},
        {"segment_index": 1, "start_ns": 100, "start_cluster_id": 4},
        {"segment_index": 2, "start_ns": 200, "start_cluster_id": 2},
    ]
    assert frame_labels(np.array([0, 99, 100, 150, 200, 999]), segs).tolist() == [
        -1, -1, 4, 4, 2, 2]


def test_no_annotation_is_a_clear_error():
    p = _proc("p0", THREE, [(10.0, 0)])
    p.gestures[:] = ""
    with pytest.raises(EvaluationError, match="no procedure of model m has gesture annotations"):
        _evaluate([p])


def test_evaluate_task_stores_the_row_in_the_warehouse(tmp_path: Path):
    s = sample_root_copy(tmp_path / "data")
    ev = evaluate_task(s.data_root, s.task)
    assert ev.model_id == s.model_id and ev.n_procedures == len(s.recordings)
    with warehouse.reader(s.data_root) as con:
        row = reads.latest_evaluation(con, s.model_id)
        n_kept = sum(not c["pruned"] for c in reads.model_clusters(con, s.model_id))
    assert row is not None and row["task"] == s.task
    for key in ("tsc_surgeme", "surgeme_tsc", "boundary_precision", "boundary_recall",
                "boundary_f1", "nmi", "edit_score"):
        assert 0.0 <= row[key] <= 1.0, key
        assert row[key] == pytest.approx(getattr(ev, key))
    assert row["n_tsc_clusters"] == n_kept
    assert row["annotated_segments_mean"] > 10  # the simulator annotates every gesture
    text = format_evaluation(ev)
    assert "TSC-Surgeme" in text and f"{100 * ev.tsc_surgeme:.0f}" in text


def test_evaluate_without_a_model_names_the_task(tmp_path: Path):
    s = sample_root_copy(tmp_path / "data")
    with pytest.raises(EvaluationError, match="'knot_tying' has no current model"):
        evaluate_task(s.data_root, "knot_tying", store=False)


def test_a_model_that_predicted_nothing_has_undefined_precision_never_one():
    procs = [_proc(f"p{i}", THREE, []) for i in range(2)]
    ev = _evaluate(procs, windows={})
    assert math.isnan(ev.boundary_precision)
    assert ev.boundary_recall == 0.0 and ev.boundary_f1 == 0.0
    assert ev.row()["boundary_precision"] is None  # NULL in `evaluations`
    text = format_evaluation(ev)
    assert "precision n/a" in text and "1.00" not in text.split("boundaries")[1].split(";")[0]


def test_intervals_span_the_procedures_and_are_stored_and_printed(tmp_path: Path):
    # Half the procedures are found exactly, half missed entirely: each figure is 1 or 0
    # per procedure, so its interval over procedures must be wide and hold the mean.
    good = [_proc(f"g{i}", THREE, [(10.0, 0), (20.0, 1)]) for i in range(6)]
    bad = [_proc(f"b{i}", THREE, [(4.0, 0), (15.0, 1)]) for i in range(6)]
    ev = _evaluate(good + bad)
    assert ev.tsc_surgeme == 0.5 and ev.surgeme_tsc == 0.5
    for name in ("tsc_surgeme", "surgeme_tsc", "boundary_f1"):
        lo, hi = getattr(ev, f"{name}_ci_lo"), getattr(ev, f"{name}_ci_hi")
        assert lo < getattr(ev, name) < hi, name
        assert 0.2 < lo and hi < 0.8, (name, lo, hi)
    same = _evaluate(good)  # every procedure alike: no spread at all
    assert (same.tsc_surgeme_ci_lo, same.tsc_surgeme_ci_hi) == (1.0, 1.0)
    assert (same.boundary_f1_ci_lo, same.boundary_f1_ci_hi) == (1.0, 1.0)
    row = ev.row()
    assert row["tsc_surgeme_ci_lo"] == ev.tsc_surgeme_ci_lo
    assert row["boundary_f1_ci_hi"] == ev.boundary_f1_ci_hi
    text = format_evaluation(ev)
    assert (f"TSC-Surgeme {100 * ev.tsc_surgeme_ci_lo:.0f}–{100 * ev.tsc_surgeme_ci_hi:.0f} %"
            in text)
    assert f"boundary F1 {ev.boundary_f1_ci_lo:.2f}–{ev.boundary_f1_ci_hi:.2f}" in text


def test_the_intervals_land_in_the_warehouse(tmp_path: Path):
    s = sample_root_copy(tmp_path / "data")
    ev = evaluate_task(s.data_root, s.task)
    with warehouse.reader(s.data_root) as con:
        row = reads.latest_evaluation(con, s.model_id)
    for name in ("tsc_surgeme", "surgeme_tsc", "boundary_f1"):
        lo, hi = row[f"{name}_ci_lo"], row[f"{name}_ci_hi"]
        assert lo == pytest.approx(getattr(ev, f"{name}_ci_lo"))
        assert lo <= row[name] <= hi, name


def test_the_switches_found_are_counted_by_gesture_pair_and_printed():
    # every procedure finds its G1 -> G2 switch and misses its G2 -> G3 one
    procs = [_proc(f"p{i}", THREE, [(10.0, 0)]) for i in range(3)]
    ev = _evaluate(procs)
    assert ev.switches == [PairRecall("G1", "G2", 3, 3), PairRecall("G2", "G3", 3, 0)]
    assert ev.switch_rows()[1] == {"before_gesture": "G2", "after_gesture": "G3",
                                   "n_switches": 3, "n_found": 0, "boundary_tolerance_s": 1.0}
    assert ("annotated switches found (±1 s), by gesture pair: G1 → G2 3 of 3 (100 %); "
            "G2 → G3 0 of 3 (0 %)") in format_evaluation(ev)


def test_the_switches_found_and_each_clusters_agreement_land_beside_their_evaluation(
        tmp_path: Path):
    s = sample_root_copy(tmp_path / "data")
    ev = evaluate_task(s.data_root, s.task)
    with warehouse.reader(s.data_root) as con:
        evaluation = reads.latest_evaluation(con, s.model_id)
        rows = reads.latest_evaluation_switches(con, s.model_id)
        by_cluster = reads.latest_evaluation_clusters(con, s.model_id)
        kept = {int(c["cluster_id"]) for c in reads.model_clusters(con, s.model_id)
                if not c["pruned"]}
    assert evaluation is not None and len(rows) == len(ev.switches) > 1
    assert {r["evaluated_at"] for r in rows + by_cluster} == {evaluation["evaluated_at"]}
    found = sum(r["n_found"] for r in rows)
    assert found / sum(r["n_switches"] for r in rows) == pytest.approx(ev.boundary_recall)
    assert [(r["before_gesture"], r["after_gesture"], r["n_switches"], r["n_found"])
            for r in rows] == [(p.before, p.after, p.n_switches, p.n_found) for p in ev.switches]
    assert len(by_cluster) == len(ev.clusters) > 1 and {r["cluster_id"] for r in by_cluster} <= kept
    assert [(r["cluster_id"], r["n_no_switch"], r["n_one_switch"], r["n_several_switches"])
            for r in by_cluster] == [(c.cluster_id, c.n_no_switch, c.n_one_switch,
                                      c.n_several_switches) for c in ev.clusters]
    assert all(r["n_procedures"] == r["n_no_switch"] + r["n_one_switch"]
               + r["n_several_switches"] <= evaluation["n_procedures"] for r in by_cluster)


def test_each_clusters_part_in_tsc_surgeme_is_counted_per_procedure_and_printed():
    # switches at 10 s and 20 s; cluster 0 at the first switch everywhere, cluster 1 at both
    # switches in p0 (several), at 20 s in p1 (one) and far from both in p2 (none); cluster 2,
    # only in p2, far from both
    procs = [_proc("p0", THREE, [(10.0, 0), (19.8, 1), (10.4, 1)]),
             _proc("p1", THREE, [(10.3, 0), (20.2, 1)]),
             _proc("p2", THREE, [(9.8, 0), (15.0, 1), (25.0, 2)])]
    ev = _evaluate(procs, windows={0: (9.0, 11.0), 1: (9.0, 21.0), 2: (24.0, 26.0)})
    assert ev.clusters == [ClusterAgreement(0, 0, 3, 0), ClusterAgreement(1, 1, 1, 1),
                           ClusterAgreement(2, 1, 0, 0)]
    # a procedure's TSC-Surgeme is the share of its clusters holding one switch
    per_procedure = [1 / 2, 2 / 2, 1 / 3]
    assert ev.tsc_surgeme == pytest.approx(np.mean(per_procedure))
    assert ev.cluster_rows()[1] == {"cluster_id": 1, "n_procedures": 3, "n_no_switch": 1,
                                    "n_one_switch": 1, "n_several_switches": 1,
                                    "boundary_tolerance_s": 1.0}
    assert ("kept clusters holding one switch (±1 s) in most of their procedures: 1 of 3; "
            "holding none in most: 1 (clusters 2)") in format_evaluation(ev)


def test_an_evaluation_with_a_bad_switch_row_stores_nothing(tmp_path: Path):
    s = sample_root_copy(tmp_path / "data")
    ev = evaluate_task(s.data_root, s.task, store=False)
    bad = [*ev.switch_rows(), {"before_gesture": "G1", "bogus": 1}]
    with warehouse.writer(s.data_root) as con:
        with pytest.raises(ValueError, match="evaluation of model .*bogus"):
            warehouse.record_evaluation(con, ev.row(), bad, ev.cluster_rows())
        with pytest.raises(ValueError, match="evaluation of model .*bogus"):
            warehouse.record_evaluation(con, ev.row(), ev.switch_rows(),
                                        [*ev.cluster_rows(), {"cluster_id": 9, "bogus": 1}])
    with warehouse.reader(s.data_root) as con:
        assert reads.latest_evaluation(con, s.model_id) is None
        assert reads.latest_evaluation_switches(con, s.model_id) == []
        assert reads.latest_evaluation_clusters(con, s.model_id) == []


def test_evaluate_reads_no_lake_file_of_a_procedure_ingested_without_annotation(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import reports.evaluate as ev_mod

    s = sample_root_copy(tmp_path / "data")
    with warehouse.writer(s.data_root) as con:
        pids = [p["procedure_id"] for p in reads.segmented_procedures(con, s.model_id)]
        con.execute("UPDATE procedure_details SET has_annotations = false "
                    "WHERE procedure_id = ?", [pids[0]])
    read: list[str] = []
    real = ev_mod.lake.read_kinematics

    def counting(root, task, pid, columns=None):
        read.append(pid)
        assert columns is not None  # the clock and the gesture, not every column
        return real(root, task, pid, columns)

    monkeypatch.setattr(ev_mod.lake, "read_kinematics", counting)
    ev = evaluate_task(s.data_root, s.task, store=False)
    assert sorted(read) == pids[1:] and ev.n_procedures == len(pids) - 1
    with warehouse.reader(s.data_root) as con:  # the other readers still see it
        assert [p["procedure_id"] for p in reads.segmented_procedures(con, s.model_id)] == pids


def _damage(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # the footer is gone: not a Parquet file any more


def test_a_damaged_lake_file_leaves_its_procedure_out_and_the_others_are_scored(tmp_path: Path):
    from ingest import lake

    s = sample_root_copy(tmp_path / "data")
    whole = evaluate_task(s.data_root, s.task, store=False)
    with warehouse.reader(s.data_root) as con:
        pids = sorted(p["procedure_id"] for p in reads.segmented_procedures(con, s.model_id))
    _damage(lake.kinematics_path(s.data_root, s.task, pids[0]))
    ev = evaluate_task(s.data_root, s.task, store=False)
    assert ev.n_procedures == whole.n_procedures - 1
    assert list(ev.unreadable) == [pids[0]]
    assert "kinematics.parquet" in ev.unreadable[pids[0]]
    assert f"not scored, lake file unreadable: {pids[0]}: ArrowInvalid" in format_evaluation(ev)


def test_an_evaluation_whose_every_lake_file_is_unreadable_says_so(tmp_path: Path):
    from ingest import lake

    s = sample_root_copy(tmp_path / "data")
    with warehouse.reader(s.data_root) as con:
        pids = [p["procedure_id"] for p in reads.segmented_procedures(con, s.model_id)]
    for pid in pids:
        _damage(lake.kinematics_path(s.data_root, s.task, pid))
    with pytest.raises(EvaluationError, match=rf"no lake file .* could be read \({len(pids)}; "):
        evaluate_task(s.data_root, s.task, store=False)


def test_a_scored_sample_takes_the_smallest_id_hashes_and_keeps_them_as_the_fleet_grows():
    import hashlib

    ids = [f"suturing_{i:04d}" for i in range(200)]
    assert scored_sample(ids, None) == set(ids) == scored_sample(ids, 200)
    chosen = scored_sample(ids, 20)
    reference = sorted(ids, key=lambda i: hashlib.sha256(i.encode()).hexdigest())[:20]
    assert chosen == set(reference)
    new = [f"suturing_{i:04d}" for i in range(200, 230)]
    grown = scored_sample(ids + new, 20)
    assert len(grown) == 20
    # an old procedure leaves the sample only for a new one that ranks before it
    assert len(chosen - grown) == len(grown - chosen) <= len(new)
    assert grown - chosen <= set(new)


def test_a_sampled_evaluation_scores_and_reads_only_the_sample_and_says_of_how_many(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    import reports.evaluate as ev_mod

    s = sample_root_copy(tmp_path / "data")
    with warehouse.reader(s.data_root) as con:
        pids = [p["procedure_id"] for p in reads.segmented_procedures(con, s.model_id)]
    assert len(pids) > 2
    read: list[str] = []
    real = ev_mod.lake.read_kinematics
    monkeypatch.setattr(ev_mod.lake, "read_kinematics",
                        lambda *a, **kw: read.append(a[2]) or real(*a, **kw))
    ev = evaluate_task(s.data_root, s.task, max_procedures=2)
    assert sorted(read) == sorted(scored_sample(pids, 2))  # the others' files are not read
    assert (ev.n_procedures, ev.n_annotated_procedures) == (2, len(pids))
    assert f"2 of {len(pids)} annotated procedures scored" in format_evaluation(ev)
    with warehouse.reader(s.data_root) as con:
        row = reads.latest_evaluation(con, s.model_id)
    assert (row["n_procedures"], row["n_annotated_procedures"]) == (2, len(pids))
    whole = evaluate_task(s.data_root, s.task, store=False)
    assert (whole.n_procedures, whole.n_annotated_procedures) == (len(pids), len(pids))
    assert f"model {s.model_id}: {len(pids)} annotated procedures\n" in format_evaluation(whole)
