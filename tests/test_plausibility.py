"""Physically implausible samples (positions outside the workspace, non-unit quaternions, jaw
angles outside +-pi, absurd velocities, timestamps an hour from the rest) are dropped and
counted, never reach the lake; a stream left mostly implausible rejects the recording; and
alignment's memory follows the messages kept, not the timestamps."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

import warehouse
from ingest import lake
from ingest.align import align_recording
from ingest.pipeline import ingest_file
from ingest.plausibility import DEFAULT_LIMITS, Limits, median_time
from ingest.types import RecordingData, RecordingRejected, TopicArrays
from ingest.writer import demo_metadata, demo_streams, write_recording
from schemas.topics import GESTURE, JAW, MEASURED_CP, MEASURED_CV, PENETRATION, arm_column
from schemas.warehouse import REJECTION_REASONS

CP1 = MEASURED_CP.topic("PSM1")
YEAR_NS = 365 * 24 * 3600 * 10**9
HOUR_NS = 3600 * 10**9


@pytest.fixture(scope="module")
def demo():
    from tsc.synthetic import simulate_task

    d = simulate_task("suturing", 1, seed=5)[0]
    return d, demo_metadata(d)


def streams_of(demo):
    d, _md = demo
    return demo_streams(d, seed=5)


def ingest(tmp_path, demo, streams, name="r", **kw):
    _d, md = demo
    src = write_recording(tmp_path / f"{name}.mcap", md, streams)
    return ingest_file(src, tmp_path / f"data_{name}", known_sha256s=set(),
                       known_procedures={}, **kw)


def lake_column(tmp_path, demo, out, suffix, arm="PSM1"):
    d, _md = demo
    tab = lake.read_kinematics(tmp_path / f"data_{out}", "suturing", d.procedure_id)
    return tab.column(arm_column(arm, suffix)).to_numpy(zero_copy_only=False)


def rejected(tmp_path, demo, streams, reason, **kw):
    out = ingest(tmp_path, demo, streams, **kw)
    assert out.status == "rejected", out
    assert out.reason == reason and reason in REJECTION_REASONS, out.message
    return out.message


# ------------------------------------------------------------------ values


def test_the_issues_two_position_mutants_are_dropped_and_never_reach_the_lake(tmp_path, demo):
    s = streams_of(demo)
    x = s[CP1].values["x"]
    y = s[CP1].values["y"]
    # 50 ms of each (5 samples at 100 Hz), so that 30 Hz frames would hold them
    x[100:105], y[2000:2005] = 5.8e272, -2.4e13
    out = ingest(tmp_path, demo, s)
    assert out.status == "ok"
    assert out.details_row["n_dropped_implausible"] == 10
    assert out.details_row["n_dropped_nonfinite"] == 0
    for suffix in ("x", "y", "z"):
        assert np.abs(lake_column(tmp_path, demo, "r", suffix)).max() < 1.0
    assert f"{CP1}: 10 sample(s) outside the physical limits" in out.details_row["salvage_note"]


def test_non_unit_quaternion_jaw_and_velocity_outside_their_limits_are_dropped(tmp_path, demo):
    s = streams_of(demo)
    cp = s[CP1].values
    for k, v in zip(("qx", "qy", "qz", "qw"), (0.0, 0.0, 0.0, 1.5), strict=True):
        cp[k][10] = v  # norm 1.5: dropped
    s[JAW.topic("PSM1")].values["jaw"][[5, 6]] = [4.0, -3.5]  # outside +-pi
    s[MEASURED_CV.topic("PSM1")].values["vx"][7] = 1e6
    s[PENETRATION.topic("PSM1")].values["penetration"][8] = 3e9
    out = ingest(tmp_path, demo, s)
    assert out.status == "ok"
    assert out.details_row["n_dropped_implausible"] == 1 + 2 + 1 + 1
    assert np.abs(lake_column(tmp_path, demo, "r", "jaw")).max() <= np.pi
    assert np.abs(lake_column(tmp_path, demo, "r", "vx")).max() < 10
    assert np.abs(lake_column(tmp_path, demo, "r", "penetration")).max() < 1


def test_quaternion_norm_within_the_tolerance_is_kept_and_normalised():
    t = 1_700_000_000 * 10**9 + np.arange(4) * 10**7
    q = np.array([[0, 0, 0, 1 + 5e-4], [0, 0, 0, 1 - 5e-4], [0, 0, 0, 1 + 2e-3], [0, 0, 0, 1]])
    vals = {"x": np.zeros(4), "y": np.zeros(4), "z": np.zeros(4)}
    vals.update({k: q[:, i] for i, k in enumerate(("qx", "qy", "qz", "qw"))})
    recording = RecordingData("mem://q", "0" * 64, {}, {CP1: TopicArrays(CP1, t, vals)})
    al = align_recording(recording, rate_hz=100.0, limits=DEFAULT_LIMITS)
    assert al.n_dropped_implausible == 1  # only the 1 + 2e-3 one
    np.testing.assert_allclose(al.table.column("psm1_qw").to_numpy(), 1.0)


def test_a_stream_mostly_outside_the_workspace_is_rejected_implausible_values(tmp_path, demo):
    s = streams_of(demo)
    for k in ("x", "y", "z"):  # millimetres written as metres: all of it > 2 m away
        s[CP1].values[k] = s[CP1].values[k] * 1000 + 5.0
    msg = rejected(tmp_path, demo, s, "implausible_values")
    assert CP1 in msg and "|x| <= 2" in msg


def test_the_workspace_is_a_parameter(tmp_path, demo):
    s = streams_of(demo)
    s[CP1].values["z"][50:60] = 3.0  # 100 ms at 100 Hz: some 30 Hz frames hold it
    assert ingest(tmp_path, demo, s, name="a").details_row["n_dropped_implausible"] == 10
    out = ingest(tmp_path, demo, s, name="b", limits=Limits(workspace_m=5.0))
    assert out.details_row["n_dropped_implausible"] == 0
    assert lake_column(tmp_path, demo, "b", "z").max() == pytest.approx(3.0)


def test_the_counters_reach_procedure_details(tmp_path, demo):
    s = streams_of(demo)
    s[CP1].values["x"][3] = 1e30
    s[CP1].log_time_ns[-1] += YEAR_NS
    out = ingest(tmp_path, demo, s)
    data = tmp_path / "data_r"
    with warehouse.writer(data) as con:
        warehouse.record_procedure(con, out.procedure_row, out.details_row)
    with warehouse.reader(data) as con:
        row = con.execute("SELECT n_dropped_implausible, n_dropped_time_outliers "
                          "FROM procedure_details").fetchall()
    assert row == [(1, 1)]


# ------------------------------------------------------------------ timestamps and memory


def _peak(fn):
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def first_seconds(streams, seconds):
    """The streams' samples of the recording's first ``seconds``."""
    t0 = min(int(ta.log_time_ns[0]) for ta in streams.values())
    out = {}
    for topic, ta in streams.items():
        keep = ta.log_time_ns < t0 + int(seconds * 1e9)
        out[topic] = TopicArrays(topic, ta.log_time_ns[keep],
                                 {k: v[keep] for k, v in ta.values.items()})
    return out


@pytest.fixture(scope="module")
def good_peak(tmp_path_factory, demo):
    """ingest_file of the first 20 s of the demo, and its peak traced memory."""
    tmp = tmp_path_factory.mktemp("good")
    ingest(tmp, demo, first_seconds(streams_of(demo), 20), name="warm")  # one-time costs
    return _peak(lambda: ingest(tmp, demo, first_seconds(streams_of(demo), 20), name="good"))


@pytest.mark.parametrize("shift_ns", [2 * HOUR_NS, 24 * HOUR_NS, YEAR_NS])
def test_one_message_moved_far_ahead_is_dropped_with_a_normal_files_memory(
    tmp_path, demo, good_peak, shift_ns
):
    good, p_good = good_peak
    s = first_seconds(streams_of(demo), 20)
    s[JAW.topic("PSM1")].log_time_ns[500] += shift_ns
    out, p_bad = _peak(lambda: ingest(tmp_path, demo, s, name="bad"))
    assert out.status == "ok", out.message
    assert out.details_row["n_dropped_time_outliers"] == 1
    assert out.procedure_row["end_ns"] == good.procedure_row["end_ns"]
    assert out.procedure_row["n_frames"] == good.procedure_row["n_frames"]
    assert p_bad < 1.25 * p_good + 4 * 2**20, (p_bad, p_good)


def test_a_pose_stream_mostly_hours_away_is_rejected_implausible_timestamps(tmp_path, demo):
    s = streams_of(demo)
    t = s[CP1].log_time_ns
    t[: 2 * len(t) // 3] += 3 * HOUR_NS  # two thirds of PSM1's poses on another clock
    msg = rejected(tmp_path, demo, s, "implausible_timestamps")
    assert CP1 in msg and "median message time" in msg


def test_mis_stamped_annotations_are_dropped_not_a_rejection(tmp_path, demo):
    s = streams_of(demo)
    g = s[GESTURE.topic()]
    g.log_time_ns = g.log_time_ns - g.log_time_ns[0] + 10**9  # seconds from 0, not epoch
    out = ingest(tmp_path, demo, s)
    assert out.status == "ok"
    assert out.details_row["n_dropped_time_outliers"] == len(g.log_time_ns)
    assert out.details_row["has_annotations"] is False


def test_a_gesture_label_of_megabytes_is_dropped_with_a_normal_files_memory(
    tmp_path, demo, good_peak
):
    # The aligner repeats the label at each frame: 5 MB of it would be 5 MB per frame.
    good, p_good = good_peak
    s = first_seconds(streams_of(demo), 20)
    g = s[GESTURE.topic()]
    labels = np.asarray(g.values["gesture"], dtype=object).copy()
    labels[1] = "G" * 5_000_000
    g.values["gesture"] = labels
    out, p_bad = _peak(lambda: ingest(tmp_path, demo, s, name="bad"))
    assert out.status == "ok", out.message
    assert out.details_row["n_dropped_implausible"] == 1
    assert "labels of at most 256 characters" in "; ".join(out.notes)
    assert out.procedure_row["n_frames"] == good.procedure_row["n_frames"]
    assert p_bad < 1.25 * p_good + 12 * 2**20, (p_bad, p_good)
    # Every label too long: the recording keeps its kinematics, without annotations.
    labels[:] = "G" * 300
    out = ingest(tmp_path, demo, s, name="all_bad")
    assert out.status == "ok" and out.details_row["has_annotations"] is False


def test_sparse_messages_over_a_long_span_are_rejected_before_allocating():
    """100 poses spread over 50 minutes would be 90,000 frames at 30 Hz; the cap is
    max(4 per message, 60 s of frames)."""
    n = 100
    t = 1_700_000_000 * 10**9 + np.arange(n) * 30 * 10**9
    vals = {k: np.zeros(n) for k in ("x", "y", "z", "qx", "qy", "qz")}
    vals["qw"] = np.ones(n)
    recording = RecordingData("mem://sparse", "0" * 64, {}, {CP1: TopicArrays(CP1, t, vals)})
    with pytest.raises(RecordingRejected) as ei:
        align_recording(recording, rate_hz=30.0)
    assert ei.value.reason == "implausible_timestamps"
    assert "over the cap of 1800" in ei.value.message
    # ten times as many poses, at 10 Hz, over 100 s: 2,998 frames, under 4 per message
    n = 1000
    t = 1_700_000_000 * 10**9 + np.arange(n) * 10**8
    vals = {k: np.zeros(n) for k in ("x", "y", "z", "qx", "qy", "qz")}
    vals["qw"] = np.ones(n)
    recording.topics[CP1] = TopicArrays(CP1, t, vals)
    assert align_recording(recording, rate_hz=30.0).n_frames == 2998


def test_median_time_of_several_sorted_arrays_is_the_median_of_their_union():
    rng = np.random.default_rng(0)
    for _ in range(50):
        arrays = [np.sort(rng.integers(-10**18, 10**18, rng.integers(0, 30)))
                  for _ in range(rng.integers(1, 5))]
        union = np.sort(np.concatenate(arrays))
        if union.size:
            assert median_time(arrays) == union[(union.size - 1) // 2]
