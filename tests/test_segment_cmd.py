"""``tsc-pipeline segment``: a new recording segmented by the current model, stored, printed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from sample_root import sample_root_copy

import warehouse
from flows.artifacts import load_model, model_path, slot_ranks
from flows.cli import main
from ingest import lake, pipeline
from ingest.features import TaskStandardizer
from ingest.writer import demo_streams, write_recording
from reports.segment_one import (
    SegmentError,
    SegmentResult,
    format_segmentation,
    segment_recording,
)
from schemas.lake import T_NS
from tsc.synthetic import simulate_task
from warehouse import reads


@pytest.fixture
def sample(tmp_path: Path):
    return sample_root_copy(tmp_path / "data")


def test_segment_ingests_applies_the_model_and_stores_its_segments(sample):
    path = sample.held_out[0]
    result = segment_recording(path, sample.data_root)
    assert result.ingest_status == "ok" and result.model_id == sample.model_id
    with warehouse.reader(sample.data_root) as con:
        proc = reads.procedure_row(con, result.procedure_id)
        segs = reads.model_segments(con, sample.model_id, result.procedure_id)
        trans = reads.model_transitions(con, sample.model_id, result.procedure_id)
        current = warehouse.current_model(con, sample.task)
        retrain = warehouse.tasks_with_new_procedures(con)
    assert current["model_id"] == sample.model_id  # no retraining, no new model
    assert sample.task in retrain  # ... but the next run retrains on it
    assert proc is not None and proc["source_sha256"]
    # segments tile the procedure; inner boundaries are exactly the kept transitions
    assert segs[0]["start_ns"] == proc["start_ns"] and segs[-1]["end_ns"] == proc["end_ns"]
    assert segs[0]["start_frame"] == 0 and segs[-1]["end_frame"] == proc["n_frames"]
    assert all(a["end_ns"] == b["start_ns"] for a, b in zip(segs, segs[1:], strict=False))
    kept = sorted(t["t_ns"] for t in trans if t["status"] == "kept")
    assert [s["start_ns"] for s in segs[1:]] == kept
    assert len(segs) == len(result.segments) and len(trans) == len(result.transitions)

    # the stored result is the model's own .segment() on features put on the model's scale
    art = load_model(model_path(sample.data_root, sample.task, sample.model_id))
    scaler = TaskStandardizer.from_dict(art["standardizer"])
    kin = lake.read_kinematics(sample.data_root, sample.task, result.procedure_id)
    t_s = (kin.column(T_NS).to_numpy() - proc["start_ns"]) / 1e9
    direct = art["model"].segment(scaler.features(kin), times=t_s)
    assert [t["status"] for t in trans] == [ts.status for ts in direct.transition_states]
    assert [t["cluster_id"] for t in trans] == [ts.cluster for ts in direct.transition_states]
    assert np.array_equal([t["frame"] for t in trans],
                          [ts.frame for ts in direct.transition_states])
    assert result.slots == slot_ranks(art["model"].clusters_)


def test_the_printed_transitions_name_a_slots_visit_and_region():
    kept = {"t_s": 2.5, "frame": 75, "status": "kept", "cluster_id": 7}
    plain = {"t_s": 4.0, "frame": 120, "status": "kept", "cluster_id": 3}
    result = SegmentResult("r.mcap", "p1", "knot_tying", "m1", "ok", [kept, plain], [],
                           slots={7: (6, 2)})
    rows = [line.rstrip() for line in format_segmentation(result).splitlines()
            if "  kept  " in line]
    assert rows == ["      2.50      75  kept       7 (visit 2 of region 6)",
                    "      4.00     120  kept       3"]


def test_the_printed_transitions_say_how_often_their_cluster_holds_an_annotated_switch():
    kept = {"t_s": 2.5, "frame": 75, "status": "kept", "cluster_id": 7}
    plain = {"t_s": 4.0, "frame": 120, "status": "kept", "cluster_id": 3}
    result = SegmentResult("r.mcap", "p1", "knot_tying", "m1", "ok", [kept, plain], [],
                           slots={7: (6, 2)}, agreement={7: (13, 23)})
    text = format_segmentation(result)
    rows = [line.rstrip() for line in text.splitlines() if "  kept  " in line]
    assert rows == ["      2.50      75  kept       7 (visit 2 of region 6) [13 of 23]",
                    "      4.00     120  kept       3"]  # cluster 3 was never scored
    assert "those where it holds one gesture switch" in text


def test_the_printed_transitions_give_their_clusters_stability_once_assessed():
    kept = {"t_s": 2.5, "frame": 75, "status": "kept", "cluster_id": 7}
    plain = {"t_s": 4.0, "frame": 120, "status": "kept", "cluster_id": 3}
    result = SegmentResult("r.mcap", "p1", "knot_tying", "m1", "ok", [kept, plain], [],
                           agreement={7: (13, 23)}, stability={7: 0.914, 3: 0.25})
    text = format_segmentation(result)
    rows = [line.rstrip() for line in text.splitlines() if "  kept  " in line]
    assert rows == ["      2.50      75  kept       7 [13 of 23] stability 0.91",
                    "      4.00     120  kept       3 stability 0.25"]
    assert "the share refits of the model with other random states keep again" in text
    result.stability = {}
    assert "stability" not in format_segmentation(result)


def test_segment_reads_each_clusters_stability_from_the_models_latest_assessment(sample):
    from reports.stability import assess_stability

    assert segment_recording(sample.held_out[0], sample.data_root).stability == {}
    a = assess_stability(sample.data_root, sample.task, refits=1)
    after = segment_recording(sample.held_out[0], sample.data_root)
    assert after.stability == {c.cluster_id: pytest.approx(c.stability) for c in a.clusters}
    assert after.stability


def test_segment_reads_each_clusters_agreement_from_the_models_latest_evaluation(sample):
    from reports.evaluate import evaluate_task

    before = segment_recording(sample.held_out[0], sample.data_root)
    assert before.agreement == {}  # never evaluated: nothing said
    ev = evaluate_task(sample.data_root, sample.task)
    after = segment_recording(sample.held_out[0], sample.data_root)
    assert after.agreement == {c.cluster_id: (c.n_one_switch, c.n_procedures)
                               for c in ev.clusters}
    assert after.agreement


def test_segmenting_again_replaces_instead_of_duplicating(sample):
    first = segment_recording(sample.held_out[0], sample.data_root)
    again = segment_recording(sample.held_out[0], sample.data_root)
    assert again.ingest_status == "already ingested"
    with warehouse.reader(sample.data_root) as con:
        segs = reads.model_segments(con, sample.model_id, first.procedure_id)
        n_procs = len(warehouse.procedures_for_task(con, sample.task))
    assert len(segs) == len(first.segments)
    assert n_procs == len(sample.recordings) + 1


def test_a_training_recording_is_shown_as_fitted_and_its_rows_are_never_rewritten(sample):
    with warehouse.reader(sample.data_root) as con:
        pid = reads.procedure_by_sha256(con, pipeline.file_sha256(sample.recordings[0]))[
            "procedure_id"]
        before = (reads.model_transitions(con, sample.model_id, pid),
                  reads.model_segments(con, sample.model_id, pid))
    result = segment_recording(sample.recordings[0], sample.data_root)
    assert result.ingest_status == "already ingested" and result.fitted
    with warehouse.reader(sample.data_root) as con:
        after = (reads.model_transitions(con, sample.model_id, pid),
                 reads.model_segments(con, sample.model_id, pid))
        assert len(warehouse.procedures_for_task(con, sample.task)) == len(sample.recordings)
        assert sample.task not in warehouse.tasks_with_new_procedures(con)
    assert after == before
    assert (result.transitions, result.segments) == before  # what it prints is the fit's
    assert "fitted by current model" in format_segmentation(result)


def test_a_bad_recording_is_rejected_with_its_name(sample, tmp_path: Path):
    bad = tmp_path / "garbage.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 50)
    with pytest.raises(SegmentError, match=r"garbage\.mcap: rejected"):
        segment_recording(bad, sample.data_root)
    with warehouse.reader(sample.data_root) as con:
        rows = con.execute("SELECT source_uri FROM rejected_recordings").fetchall()
    assert any(r[0].endswith("garbage.mcap") for r in rows)
    with pytest.raises(SegmentError, match="no such recording"):
        segment_recording(tmp_path / "absent.mcap", sample.data_root)


def test_a_task_without_a_model_is_a_clear_error(sample, tmp_path: Path):
    # A recording that names no task, given one on the command line that has no model.
    (demo,) = simulate_task("suturing", 1, seed=5)
    path = write_recording(tmp_path / "untasked.mcap", {"procedure_id": "untasked"},
                           demo_streams(demo))
    with pytest.raises(SegmentError, match="task 'knot_tying' has no current model yet "
                                           r"\(the recording is ingested"):
        segment_recording(path, sample.data_root, task="knot_tying")


def test_a_data_root_without_a_warehouse_is_refused_before_anything_is_written(sample,
                                                                               tmp_path: Path):
    typo = tmp_path / "no_such_root"
    with pytest.raises(SegmentError, match=f"no warehouse at {typo}"):
        segment_recording(sample.held_out[0], typo)
    assert not typo.exists()


def test_cli_segment_prints_the_segments(sample, capsys):
    assert main(["segment", str(sample.held_out[0]), "--data", str(sample.data_root)]) == 0
    out = capsys.readouterr().out
    assert f"current model {sample.model_id}" in out
    assert "segments:" in out and "start ->" in out and "-> end" in out
    assert main(["segment", "/nonexistent.mcap", "--data", str(sample.data_root)]) == 2
    assert "no such recording" in capsys.readouterr().err


def test_segment_takes_the_model_rate_rows_of_the_lake(tmp_path: Path):
    """A model trained at 10 Hz on a 30 Hz lake (params["model_rate_hz"]): segment applies
    the same stride (every 3rd lake row) and stores lake frames and times."""
    from sample_root import build_sample_root

    from ingest.features import model_rows

    params = {"rho": 0.8, "delta": 1.0, "random_state": 0, "model_rate_hz": 10.0}
    sample = build_sample_root(tmp_path / "data", params=params)
    result = segment_recording(sample.held_out[0], sample.data_root)
    art = load_model(model_path(sample.data_root, sample.task, sample.model_id))
    assert art["params"]["model_rate_hz"] == 10.0
    scaler = TaskStandardizer.from_dict(art["standardizer"])
    kin = lake.read_kinematics(sample.data_root, sample.task, result.procedure_id)
    sub = model_rows(kin, 10.0)
    assert sub.num_rows == -(-kin.num_rows // 3)
    with warehouse.reader(sample.data_root) as con:
        proc = reads.procedure_row(con, result.procedure_id)
        trans = reads.model_transitions(con, sample.model_id, result.procedure_id)
    t_ns = sub.column(T_NS).to_numpy()
    direct = art["model"].segment(scaler.features(sub), times=(t_ns - proc["start_ns"]) / 1e9)
    assert len(trans) == len(direct.transition_states) > 0
    assert [t["frame"] for t in trans] == [3 * ts.frame for ts in direct.transition_states]
    assert [t["t_ns"] for t in trans] == [int(t_ns[ts.frame]) for ts in direct.transition_states]
    # the training features were stored at the same stride, with their lake frames
    ff = _read_features(sample, art["procedure_ids"][0])
    assert (ff.frame % 3 == 0).all() and ff.frame[1] == 3


def _read_features(sample, pid):
    from ingest.features import read_features

    return read_features(sample.data_root, sample.task, pid)
