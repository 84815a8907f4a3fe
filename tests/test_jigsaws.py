"""JIGSAWS importer: round trip through the simulator-written layout, errors per trial."""

from __future__ import annotations

import numpy as np
import pytest

from ingest.align import align_recording
from ingest.features import procedure_features
from ingest.jigsaws import (
    ARM_BLOCKS,
    import_jigsaws,
    quaternion_to_rotation_matrix,
    read_kinematics_file,
    read_transcription_file,
    rotation_matrix_to_quaternion,
    task_dir_name,
    task_name,
    write_jigsaws_layout,
)
from ingest.pipeline import ingest_file
from ingest.reader import read_recording
from schemas.lake import GESTURE_COLUMN
from schemas.topics import GESTURE, JAW, MEASURED_CP, MEASURED_CV
from tsc.synthetic import simulate_task


@pytest.fixture(scope="module")
def demos():
    ops = [("B", "novice"), ("D", "expert")]
    return (simulate_task("suturing", 2, seed=11, operators=ops)
            + simulate_task("needle_passing", 1, seed=12, operators=[("Joe", "intermediate")]))


def test_jigsaws_folder_names_and_task_names_convert_both_ways():
    assert task_name("Suturing") == "suturing"
    assert task_name("Needle_Passing") == "needle_passing"
    assert task_name("Knot_Tying") == "knot_tying"
    assert task_dir_name("knot_tying") == "Knot_Tying"
    assert task_dir_name("circle_cutting") == "Circle_Cutting"
    assert task_name(task_dir_name("circle_cutting")) == "circle_cutting"


def test_rotation_matrix_quaternion_round_trip():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(500, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    # include the hard cases: identity and 180-degree turns about each axis
    q[:4] = [[0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]
    r = quaternion_to_rotation_matrix(q)
    np.testing.assert_allclose(r @ np.swapaxes(r, 1, 2), np.broadcast_to(np.eye(3), r.shape),
                               atol=1e-12)
    back = rotation_matrix_to_quaternion(r)
    # the same rotation: q or -q
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", back, q)), 1.0, atol=1e-12)
    # 90 degrees about z, written out by hand (row-major)
    rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    h = np.sqrt(0.5)
    np.testing.assert_allclose(rotation_matrix_to_quaternion(rz[None]), [[0, 0, h, h]])


def test_round_trip_positions_gestures_skill(tmp_path, demos):
    trials = write_jigsaws_layout(demos, tmp_path / "jig")
    assert trials[demos[0].procedure_id] == "Suturing_B001"
    assert trials[demos[1].procedure_id] == "Suturing_D001"
    assert trials[demos[2].procedure_id].startswith("Needle_Passing_")
    res = import_jigsaws(tmp_path / "jig", tmp_path / "mcap")
    assert res.skipped == []
    assert sorted(p.relative_to(tmp_path / "mcap").as_posix() for p in res.written) == sorted(
        [f"suturing/{trials[d.procedure_id]}.mcap" for d in demos[:2]]
        + [f"needle_passing/{trials[demos[2].procedure_id]}.mcap"])
    for d in demos:
        trial = trials[d.procedure_id]
        recording = read_recording(tmp_path / "mcap" / d.task / f"{trial}.mcap")
        md = recording.metadata
        assert md["procedure_id"] == trial and md["task"] == d.task
        assert md["skill"] == d.skill
        assert md["operator"] == trial.split("_")[-1][0]
        # 30 Hz poses equal the demo's positions at k/30 s (interpolated)
        t30 = np.arange(int(np.floor(d.t_s[-1] * 30 + 1e-9)) + 1) / 30
        for arm in ("PSM1", "PSM2"):
            cp = recording.topics[MEASURED_CP.topic(arm)]
            assert len(cp.log_time_ns) == len(t30)
            np.testing.assert_allclose(np.diff(cp.log_time_ns) / 1e9, 1 / 30, atol=1e-9)
            want = np.interp(t30, d.t_s, d.arms[arm]["position"][:, 0])
            np.testing.assert_allclose(cp.values["x"], want, rtol=1e-8, atol=1e-12)
            q = np.stack([cp.values[s] for s in ("qx", "qy", "qz", "qw")], 1)
            qd = np.stack([np.interp(t30, d.t_s, d.arms[arm]["orientation"][:, j])
                           for j in range(4)], 1)
            qd /= np.linalg.norm(qd, axis=1, keepdims=True)
            np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", q, qd)), 1, atol=1e-7)
            jaw = recording.topics[JAW.topic(arm)].values["jaw"]
            np.testing.assert_allclose(jaw, np.interp(t30, d.t_s, d.arms[arm]["jaw"]),
                                       rtol=1e-8, atol=1e-12)
            assert MEASURED_CV.topic(arm) in recording.topics
        # masters are there too (copies of their patient arm)
        mtmr = recording.topics[MEASURED_CP.topic("MTMR")].values["x"]
        np.testing.assert_array_equal(mtmr, recording.topics[MEASURED_CP.topic("PSM1")].values["x"])
        # gestures: aligned at 30 Hz, each frame carries the demo's label at that time
        assert GESTURE.topic() in recording.topics
        al = align_recording(recording, rate_hz=30.0)
        got = ["" if g is None else g for g in al.table.column(GESTURE_COLUMN).to_pylist()]
        hold = np.clip(np.searchsorted(d.t_s, t30 + 1e-9, side="right") - 1, 0, None)
        assert got == [str(g) for g in d.gesture[hold]]
        assert sum(1 for g in got if g) > 0.5 * len(got)


def test_imported_recording_ingests_and_yields_pose_features(tmp_path, demos):
    write_jigsaws_layout(demos[:1], tmp_path / "jig")
    res = import_jigsaws(tmp_path / "jig", tmp_path / "mcap")
    out = ingest_file(res.written[0], tmp_path / "data", known_sha256s=set(),
                      known_procedures={})
    assert out.status == "ok"
    assert out.procedure_row["procedure_id"] == "Suturing_B001"
    assert out.procedure_row["skill"] == "novice" and out.procedure_row["operator"] == "B"
    from ingest.lake import read_kinematics

    x, cols = procedure_features(read_kinematics(tmp_path / "data", "suturing", "Suturing_B001"))
    # JIGSAWS has no vision features: position, its velocity and jaw per arm
    assert cols == [f"{a}_{s}" for a in ("psm1", "psm2")
                    for s in ("x", "y", "z", "dx", "dy", "dz", "jaw")]
    assert np.isfinite(x).all()


def test_malformed_row_skips_that_trial_only(tmp_path, demos):
    trials = write_jigsaws_layout(demos[:2], tmp_path / "jig")
    bad = tmp_path / "jig" / "Suturing" / "kinematics" / "AllGestures" / (
        trials[demos[1].procedure_id] + ".txt")
    lines = bad.read_text().splitlines(keepends=True)
    lines[6] = " ".join(lines[6].split()[:40]) + "\n"
    bad.write_text("".join(lines))
    res = import_jigsaws(tmp_path / "jig", tmp_path / "mcap")
    assert [p.stem for p in res.written] == [trials[demos[0].procedure_id]]
    assert len(res.skipped) == 1
    where, why = res.skipped[0]
    assert where == str(bad)
    assert f"{bad}:7: expected 76 columns, found 40" in why


def test_parse_errors_name_file_and_line(tmp_path):
    k = tmp_path / "k.txt"
    row = " ".join(["0.5"] * 76)
    k.write_text(f"{row}\n{row.replace('0.5', 'abc', 1)}\n")
    with pytest.raises(ValueError, match=r"k\.txt:2: not a number"):
        read_kinematics_file(k)
    k.write_text("\n\n")
    with pytest.raises(ValueError, match="no kinematics rows"):
        read_kinematics_file(k)
    t = tmp_path / "t.txt"
    t.write_text("1 10 G1\n11 5 G2\n")
    with pytest.raises(ValueError, match=r"t\.txt:2: bad frame span 11\.\.5"):
        read_transcription_file(t)
    t.write_text("1 10 G1\n11 20 X9\n")
    with pytest.raises(ValueError, match=r"t\.txt:2: gesture label 'X9'"):
        read_transcription_file(t)
    t.write_text("1 10\n")
    with pytest.raises(ValueError, match=r"t\.txt:1: expected 'start end G#'"):
        read_transcription_file(t)
    t.write_text("11 20 G2\n1 10 G1\n")
    assert read_transcription_file(t) == [(1, 10, "G1"), (11, 20, "G2")]


def test_hand_made_trial_gaps_and_unknown_skill(tmp_path):
    # 10 frames; G1 on frames 2-4, a gap, G3 on 7-10; meta file has no entry for the trial.
    root = tmp_path / "jig" / "Knot_Tying"
    (root / "kinematics" / "AllGestures").mkdir(parents=True)
    (root / "transcriptions").mkdir()
    kin = np.zeros((10, 76))
    for c in ARM_BLOCKS.values():
        kin[:, c + 3:c + 12] = np.eye(3).reshape(9)
    kin[:, ARM_BLOCKS["PSM1"]] = np.arange(10) * 0.01  # slave right x
    kin[:, ARM_BLOCKS["PSM2"]] = -1.0  # slave left x
    np.savetxt(root / "kinematics" / "AllGestures" / "Knot_Tying_C002.txt", kin)
    (root / "transcriptions" / "Knot_Tying_C002.txt").write_text("2 4 G1\n7 10 G3\n")
    (root / "meta_file_Knot_Tying.txt").write_text("Knot_Tying_B001\t\tE\t20\n")
    res = import_jigsaws(tmp_path / "jig", tmp_path / "out")
    assert res.skipped == []
    recording = read_recording(res.written[0])
    assert recording.metadata["task"] == "knot_tying" and recording.metadata["operator"] == "C"
    assert "skill" not in recording.metadata
    np.testing.assert_allclose(recording.topics[MEASURED_CP.topic("PSM1")].values["x"],
                               np.arange(10) * 0.01)
    np.testing.assert_array_equal(recording.topics[MEASURED_CP.topic("PSM2")].values["x"], -1.0)
    al = align_recording(recording, rate_hz=30.0)
    assert al.table.column(GESTURE_COLUMN).to_pylist() == [
        None, "G1", "G1", "G1", "", "", "G3", "G3", "G3", "G3"]


def test_not_a_jigsaws_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="AllGestures"):
        import_jigsaws(tmp_path, tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        import_jigsaws(tmp_path / "nope", tmp_path / "out")
