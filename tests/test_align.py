"""Alignment onto the common clock: known answers on hand-made recordings."""

from __future__ import annotations

import numpy as np
import pytest

from ingest.align import align_recording, angular_velocity, quat_to_rotvec, sign_continuous
from ingest.types import RecordingData, RecordingRejected, TopicArrays
from schemas.lake import FRAME, GESTURE_COLUMN, KINEMATICS_SCHEMA, T_NS, T_S
from schemas.topics import GESTURE, GRASP, JAW, MEASURED_CP, MEASURED_CV, arm_column

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def pose_topic(arm: str, t_ns, pos, quat=None) -> TopicArrays:
    t_ns = np.asarray(t_ns, dtype=np.int64)
    pos = np.asarray(pos, dtype=np.float64)
    if quat is None:
        quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(t_ns), 1))
    quat = np.asarray(quat, dtype=np.float64)
    vals = {s: pos[:, i] for i, s in enumerate("xyz")}
    vals.update({s: quat[:, i] for i, s in enumerate(("qx", "qy", "qz", "qw"))})
    return TopicArrays(MEASURED_CP.topic(arm), t_ns, vals)


def rec_of(*topics: TopicArrays) -> RecordingData:
    return RecordingData("mem://test", "0" * 64, {"task": "t"}, {ta.topic: ta for ta in topics})


def col(table, arm, suffix):
    return table.column(arm_column(arm, suffix)).to_numpy(zero_copy_only=False)


def test_clock_and_sample_and_hold_known_answer():
    # Poses every 10 ms with x = sample index; clock at 30 Hz (33.33 ms).
    n = 31
    t = T0 + np.arange(n) * 10 * MS
    pos = np.stack([np.arange(n), np.zeros(n), np.zeros(n)], axis=1).astype(float)
    al = align_recording(rec_of(pose_topic("PSM1", t, pos)), rate_hz=30.0)
    tab = al.table
    assert tab.schema == KINEMATICS_SCHEMA
    # 300 ms span at 30 Hz: frames at 0, 33.3, ..., 300 ms -> 10 frames (0..9 -> 300 ms).
    assert al.n_frames == 10 == tab.num_rows
    assert tab.column(FRAME).to_pylist() == list(range(10))
    t_ns = tab.column(T_NS).to_numpy()
    np.testing.assert_array_equal(t_ns, T0 + np.round(np.arange(10) * 1e9 / 30).astype(np.int64))
    np.testing.assert_allclose(tab.column(T_S).to_numpy(), np.arange(10) / 30, atol=1e-9)
    # as-of: the latest sample at or before each frame time -> floor(t / 10 ms).
    expected = np.floor((t_ns - T0) / (10 * MS) + 1e-9)
    np.testing.assert_array_equal(col(tab, "psm1", "x"), expected)
    assert al.start_ns == T0 and al.end_ns == T0 + 300 * MS


def test_absent_arm_all_null_and_present_arm_backfilled():
    t_pose = T0 + np.arange(0, 200, 10) * MS
    jaw_t = T0 + np.array([50, 100, 150]) * MS
    jaw = TopicArrays(JAW.topic("PSM1"), jaw_t, {"jaw": np.array([0.5, 0.6, 0.7])})
    al = align_recording(rec_of(pose_topic("PSM1", t_pose, np.zeros((20, 3))), jaw))
    j = col(al.table, "psm1", "jaw")
    t_s = al.table.column(T_S).to_numpy()
    # Before 50 ms: backfilled with the first jaw sample, not null.
    assert not np.isnan(j).any()
    np.testing.assert_array_equal(j[t_s < 0.05], 0.5)
    np.testing.assert_array_equal(j[(t_s >= 0.1) & (t_s < 0.15)], 0.6)
    assert any("filled backward" in n for n in al.notes)
    # PSM2 was never recorded: every column null.
    assert al.table.column(arm_column("PSM2", "x")).null_count == al.n_frames
    assert al.table.column(arm_column("PSM2", "grasp")).null_count == al.n_frames
    # Grasp topic absent for PSM1 too: null.
    assert al.table.column(arm_column("PSM1", "grasp")).null_count == al.n_frames
    assert al.arms == ["PSM1"]


def test_dedupe_sort_and_nonfinite_counters():
    t = T0 + np.array([0, 10, 10, 30, 20, 40, 50, 60]) * MS
    x = np.array([0.0, 1.0, 1.5, 3.0, 2.0, np.nan, 5.0, np.inf])
    pos = np.stack([x, np.zeros(8), np.zeros(8)], axis=1)
    grasp = TopicArrays(
        GRASP.topic("PSM1"), T0 + np.array([0, 0, 0]) * MS,
        {"grasp": np.array([False, True, True])},
    )
    al = align_recording(rec_of(pose_topic("PSM1", t, pos), grasp), rate_hz=100.0)
    assert al.n_dropped_nonfinite == 2  # nan at 40 ms and inf at 60 ms
    assert al.n_out_of_order == 1  # 30 -> 20
    assert al.n_duplicate_timestamps == 1 + 2  # pose at 10 ms, grasp twice at 0
    # Last sample of a duplicated time wins; after sorting, 20 ms holds 2.0.
    xs = col(al.table, "psm1", "x")
    np.testing.assert_array_equal(xs, [0.0, 1.5, 2.0, 3.0, 3.0, 5.0])
    assert al.end_ns == T0 + 50 * MS  # inf sample at 60 ms was dropped, not kept
    assert col(al.table, "psm1", "grasp").tolist() == [True] * 6


def test_flipped_quaternion_signs_are_made_continuous_restoring_the_original_rotation():
    n = 40
    ang = np.linspace(0, 1.0, n)
    q = np.stack([np.zeros(n), np.zeros(n), np.sin(ang / 2), np.cos(ang / 2)], axis=1)
    flip = np.zeros(n, dtype=bool)
    flip[5:12] = True
    flip[20] = True
    q_in = np.where(flip[:, None], -q, q)
    t = T0 + np.arange(n) * 10 * MS
    al = align_recording(rec_of(pose_topic("PSM2", t, np.zeros((n, 3)), q_in)), rate_hz=100.0)
    qo = np.stack([col(al.table, "psm2", s) for s in ("qx", "qy", "qz", "qw")], axis=1)
    dots = np.einsum("ij,ij->i", qo[1:], qo[:-1])
    assert (dots > 0).all()
    np.testing.assert_allclose(qo, q, atol=1e-12)


def test_sign_continuous_helper_and_rotvec():
    q = np.array([[0, 0, 0, 1.0], [0, 0, 0, -1.0], [0, 0, 0.1, -0.995]])
    out = sign_continuous(q)
    np.testing.assert_allclose(out[1], [0, 0, 0, 1.0])
    assert out[2, 3] > 0
    # 90 degrees about x
    h = np.sqrt(0.5)
    np.testing.assert_allclose(quat_to_rotvec(np.array([[h, 0, 0, h]])), [[np.pi / 2, 0, 0]])
    np.testing.assert_allclose(quat_to_rotvec(np.array([[0, 0, 0, 1.0]])), [[0, 0, 0]])


def test_derived_velocity_when_measured_cv_absent():
    # Uniform motion: x = 0.1 m/s * t, rotation about z at 0.5 rad/s.
    n = 301
    ts = np.arange(n) * 0.01
    t = T0 + np.round(ts * 1e9).astype(np.int64)
    pos = np.stack([0.1 * ts, np.zeros(n), -0.02 * ts], axis=1)
    th = 0.5 * ts
    q = np.stack([np.zeros(n), np.zeros(n), np.sin(th / 2), np.cos(th / 2)], axis=1)
    al = align_recording(rec_of(pose_topic("PSM1", t, pos, q)), rate_hz=25.0)
    assert al.derived_velocity_arms == ["PSM1"]
    # The 25 Hz clock divides the 100 Hz samples exactly: differences are exact.
    np.testing.assert_allclose(col(al.table, "psm1", "vx"), 0.1, atol=1e-9)
    np.testing.assert_allclose(col(al.table, "psm1", "vz"), -0.02, atol=1e-9)
    np.testing.assert_allclose(col(al.table, "psm1", "wz"), 0.5, atol=1e-9)
    np.testing.assert_allclose(col(al.table, "psm1", "wx"), 0.0, atol=1e-12)


def test_measured_cv_used_when_present():
    t = T0 + np.arange(10) * 10 * MS
    pos = np.stack([np.arange(10.0), np.zeros(10), np.zeros(10)], axis=1)
    cv = TopicArrays(
        MEASURED_CV.topic("PSM1"), t,
        {s: np.full(10, 7.0) for s in ("vx", "vy", "vz", "wx", "wy", "wz")},
    )
    al = align_recording(rec_of(pose_topic("PSM1", t, pos), cv), rate_hz=100.0)
    assert al.derived_velocity_arms == []
    np.testing.assert_array_equal(col(al.table, "psm1", "vx"), 7.0)


def test_angular_velocity_is_zero_for_one_frame_and_where_the_time_step_is_zero():
    # A quarter turn about z: any non-zero time step would give a non-zero velocity.
    quarter_turn = [0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    one = angular_velocity(np.array([quarter_turn]), np.array([0.0]))
    np.testing.assert_array_equal(one, np.zeros((1, 3)))
    two = np.array([[0.0, 0.0, 0.0, 1.0], quarter_turn])
    np.testing.assert_array_equal(angular_velocity(two, np.array([5.0, 5.0])), np.zeros((2, 3)))
    # ... while the same two frames a second apart turn at pi/2 rad/s about z.
    np.testing.assert_allclose(angular_velocity(two, np.array([5.0, 6.0])),
                               [[0.0, 0.0, np.pi / 2]] * 2, atol=1e-12)


def test_gesture_holds_until_next_and_null_before_first():
    t = T0 + np.arange(0, 110, 10) * MS
    g = TopicArrays(
        GESTURE.topic(), T0 + np.array([20, 50, 80]) * MS,
        {GESTURE_COLUMN: np.array(["G1", "", "G3"], dtype=object)},
    )
    al = align_recording(rec_of(pose_topic("PSM1", t, np.zeros((11, 3))), g), rate_hz=100.0)
    labels = al.table.column(GESTURE_COLUMN).to_pylist()
    assert labels == [None, None, "G1", "G1", "G1", "", "", "", "G3", "G3", "G3"]


def test_start_and_end_cover_all_kept_messages():
    t_pose = T0 + np.arange(10, 100, 10) * MS
    jaw = TopicArrays(JAW.topic("PSM1"), T0 + np.array([0, 130]) * MS, {"jaw": np.ones(2)})
    al = align_recording(rec_of(pose_topic("PSM1", t_pose, np.zeros((9, 3))), jaw), 100.0)
    assert al.start_ns == T0  # the jaw message before the first pose
    assert al.end_ns == T0 + 130 * MS
    # clock starts at the first pose sample, runs to the last message
    assert al.table.column(T_NS)[0].as_py() == T0 + 10 * MS
    assert al.table.column(T_NS)[-1].as_py() == T0 + 130 * MS


def test_annotations_outside_the_kinematics_never_move_the_procedures_span():
    # Annotations are no model input: one 3 s before the first pose and one 5 s after the
    # last must leave the span, the clock and every kinematic value as without them.
    t = T0 + np.arange(0, 2000, 10) * MS
    pose = pose_topic("PSM1", t, np.zeros((t.size, 3)))
    inside = TopicArrays(GESTURE.topic(), T0 + np.array([500]) * MS,
                         {GESTURE_COLUMN: np.array(["G2"], dtype=object)})
    outside = TopicArrays(GESTURE.topic(), T0 + np.array([-3000, 500, 7000]) * MS,
                          {GESTURE_COLUMN: np.array(["G1", "G2", "G9"], dtype=object)})
    ref = align_recording(rec_of(pose, inside), rate_hz=30.0)
    al = align_recording(rec_of(pose, outside), rate_hz=30.0)
    assert (al.start_ns, al.end_ns, al.n_frames) == (ref.start_ns, ref.end_ns, ref.n_frames)
    assert al.start_ns == T0 and al.end_ns == int(t[-1])
    assert al.table.drop_columns([GESTURE_COLUMN]).equals(ref.table.drop_columns([GESTURE_COLUMN]))
    labels = al.table.column(GESTURE_COLUMN).to_pylist()
    assert labels[0] == "G1" and labels[-1] == "G2"  # the early label holds from frame 0
    assert any("1 annotation(s) before the first and 1 after the last" in n for n in al.notes)


def test_no_usable_pose_is_rejected():
    t = T0 + np.arange(3) * MS
    bad = pose_topic("PSM1", t, np.full((3, 3), np.nan))
    with pytest.raises(RecordingRejected) as ei:
        align_recording(rec_of(bad))
    assert ei.value.reason == "no_pose_topics"
    jaw_only = TopicArrays(JAW.topic("PSM1"), t, {"jaw": np.ones(3)})
    with pytest.raises(RecordingRejected) as ei:
        align_recording(rec_of(jaw_only))
    assert ei.value.reason == "no_pose_topics"


def test_malformed_arrays_name_the_topic():
    ta = pose_topic("PSM1", T0 + np.arange(3) * MS, np.zeros((3, 3)))
    ta.values["x"] = np.zeros(2)
    with pytest.raises(ValueError, match="/PSM1/measured_cp"):
        align_recording(rec_of(ta))
    with pytest.raises(ValueError, match="rate_hz"):
        align_recording(rec_of(pose_topic("PSM1", [T0], np.zeros((1, 3)))), rate_hz=0)


def test_aligning_ignores_a_topic_outside_the_contract():
    ta = pose_topic("PSM1", T0 + np.arange(3) * MS, np.zeros((3, 3)))
    other = TopicArrays("/camera/left", T0 + np.arange(3) * MS, {})
    al = align_recording(rec_of(ta, other), rate_hz=1000.0)
    assert al.n_frames == 3


@pytest.mark.parametrize("n", [2, 1001, 4567])
def test_recording_at_the_clock_rate_keeps_every_sample(n):
    # Samples at exactly 30 Hz (rounded to whole ns) must give one frame per sample, the last
    # one included, each holding its own sample.
    t = T0 + np.round(np.arange(n) * 1e9 / 30).astype(np.int64)
    pos = np.stack([np.arange(n, dtype=float), np.zeros(n), np.zeros(n)], axis=1)
    al = align_recording(rec_of(pose_topic("PSM1", t, pos)), rate_hz=30.0)
    assert al.n_frames == n
    np.testing.assert_array_equal(col(al.table, "psm1", "x"), np.arange(n))
