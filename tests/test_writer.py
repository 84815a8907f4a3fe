"""The recording writer: files that mcap / mcap_ros2 (an independent reader) accept as a dVRK
ROS 2 recording, byte-identical CDR, atomic writes, clear errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from ingest import cdr
from ingest import writer as writer_mod
from ingest.types import TopicArrays
from ingest.writer import example_streams, write_demo, write_recording
from schemas.topics import (
    CDR_ENCODING,
    GESTURE,
    GRASP,
    JAW,
    JSON_ENCODING,
    JSON_SCHEMAS,
    JSONSCHEMA_ENCODING,
    MEASURED_CP,
    MEASURED_CV,
    PENETRATION,
    PROCEDURE_METADATA_NAME,
    PROFILE,
    ROS2MSG_DEFINITIONS,
    ROS2MSG_SCHEMA_ENCODING,
)

META = {"procedure_id": "p1", "task": "suturing", "operator": "B", "skill": "novice"}
CP1 = MEASURED_CP.topic("PSM1")


def _decoded(path):
    """(topic, log_time, publish_time, decoded) in file order, via mcap_ros2."""
    out = []
    with open(path, "rb") as f:
        rd = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, ch, m in rd.iter_messages(log_time_order=False):
            out.append((ch, m))
    return out


def test_roundtrip_through_mcap_ros2(tmp_path):
    streams = example_streams(3.0, seed=1)
    p = write_recording(tmp_path / "r.mcap", META, streams)
    assert p.exists()
    with open(p, "rb") as f:
        rd = make_reader(f, decoder_factories=[DecoderFactory()])
        assert rd.get_header().profile == PROFILE
        summary = rd.get_summary()
        for sch in summary.schemas.values():
            assert sch.encoding == ROS2MSG_SCHEMA_ENCODING
            assert sch.data.decode() == ROS2MSG_DEFINITIONS[sch.name]
        for ch in summary.channels.values():
            assert ch.message_encoding == CDR_ENCODING
        assert {ci.compression for ci in summary.chunk_indexes} == {"zstd"}
        metas = list(rd.iter_metadata())
        assert [m.name for m in metas] == [PROCEDURE_METADATA_NAME]
        assert metas[0].metadata == META
        got: dict[str, list] = {}
        last = -1
        for _s, ch, m, dm in rd.iter_decoded_messages(log_time_order=False):
            assert m.log_time >= last, "messages must be interleaved in log-time order"
            last = m.log_time
            assert m.publish_time == m.log_time
            if hasattr(dm, "header"):
                assert dm.header.stamp.sec * 10**9 + dm.header.stamp.nanosec == m.log_time
            got.setdefault(ch.topic, []).append((m.log_time, dm))
    assert set(got) == set(streams)
    cp = got[CP1]
    np.testing.assert_array_equal([t for t, _ in cp], streams[CP1].log_time_ns)
    np.testing.assert_array_equal([d.pose.orientation.w for _, d in cp],
                                  streams[CP1].values["qw"])
    jaw = got[JAW.topic("PSM1")]
    assert list(jaw[0][1].name) == ["jaw"]
    np.testing.assert_array_equal([d.position[0] for _, d in jaw],
                                  streams[JAW.topic("PSM1")].values["jaw"])
    assert [d.data for _, d in got[GRASP.topic("PSM2")]] == \
        streams[GRASP.topic("PSM2")].values["grasp"].tolist()
    assert [d.data for _, d in got[GESTURE.topic()]] == \
        streams[GESTURE.topic()].values["gesture"].tolist()


@pytest.mark.parametrize("compression", ["lz4", "none"])
def test_each_compression_is_used_for_every_chunk_and_keeps_every_message(tmp_path, compression):
    streams = example_streams(1.0)
    p = write_recording(tmp_path / "r.mcap", META, streams, compression=compression)
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    want = "" if compression == "none" else compression
    assert {ci.compression for ci in summary.chunk_indexes} == {want}
    assert summary.statistics.message_count == sum(len(s.log_time_ns) for s in streams.values())


def test_small_chunks_and_no_summary(tmp_path):
    streams = example_streams(2.0)
    p = write_recording(tmp_path / "a.mcap", META, streams, chunk_size=4096)
    with open(p, "rb") as f:
        assert len(make_reader(f).get_summary().chunk_indexes) > 10
    q = write_recording(tmp_path / "b.mcap", META, streams, with_summary=False)
    with open(q, "rb") as f:
        rd = make_reader(f)
        assert rd.get_summary() is None
    n = sum(len(s.log_time_ns) for s in streams.values())
    assert len(_decoded(q)) == n


def test_json_topics_get_json_schemas_and_messages_with_nan_as_null_the_rest_stay_cdr(tmp_path):
    streams = example_streams(1.0)
    streams[CP1].values["x"][3] = np.nan  # JSON has no NaN: written as null
    jt = {CP1, JAW.topic("PSM1"), GRASP.topic("PSM1")}
    p = write_recording(tmp_path / "j.mcap", META, streams, json_topics=jt)
    seen = set()
    for ch, _m in _decoded(p):
        if ch.topic in jt:
            assert ch.message_encoding == JSON_ENCODING
            seen.add(ch.topic)
        else:
            assert ch.message_encoding == CDR_ENCODING
    assert seen == jt
    with open(p, "rb") as f:
        summary = make_reader(f).get_summary()
    by_id = summary.schemas
    for ch in summary.channels.values():
        if ch.topic in jt:
            sch = by_id[ch.schema_id]
            assert sch.encoding == JSONSCHEMA_ENCODING
            assert json.loads(sch.data) == JSON_SCHEMAS[sch.name]
    msgs = [json.loads(m.data) for ch, m in _decoded(p) if ch.topic == CP1]
    times = [m.log_time for ch, m in _decoded(p) if ch.topic == CP1]
    assert msgs[0]["header"]["stamp"] == {"sec": times[0] // 10**9,
                                          "nanosec": times[0] % 10**9}
    assert msgs[3]["pose"]["position"]["x"] is None
    assert msgs[4]["pose"]["orientation"]["w"] == streams[CP1].values["qw"][4]


def test_bad_streams_are_refused_without_leaving_a_file(tmp_path):
    good = example_streams(0.5)
    target = tmp_path / "x.mcap"
    bad_topic = {"/PSM1/camera": good[CP1]}
    with pytest.raises(ValueError, match="/PSM1/camera.*not a contract topic"):
        write_recording(target, META, bad_topic)
    missing = {CP1: TopicArrays(CP1, good[CP1].log_time_ns, {"x": good[CP1].values["x"]})}
    with pytest.raises(ValueError, match=r"missing values\['y'\]"):
        write_recording(target, META, missing)
    short = dict(good[CP1].values, qw=good[CP1].values["qw"][:-1])
    with pytest.raises(ValueError, match="qw.*samples"):
        write_recording(target, META, {CP1: TopicArrays(CP1, good[CP1].log_time_ns, short)})
    with pytest.raises(ValueError, match="compression"):
        write_recording(target, META, good, compression="gzip")
    with pytest.raises(ValueError, match="json_topics not in streams"):
        write_recording(target, META, {CP1: good[CP1]}, json_topics={"/PSM2/measured_cp"})
    with pytest.raises(ValueError, match="metadata"):
        write_recording(target, {"task": 3}, good)
    assert list(tmp_path.iterdir()) == []


def test_crash_mid_write_leaves_no_whole_looking_file(tmp_path, monkeypatch):
    target = tmp_path / "x.mcap"
    target.write_bytes(b"previous version")

    def boom(self):
        raise RuntimeError("disk full")

    monkeypatch.setattr(writer_mod.Writer, "finish", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        write_recording(target, META, example_streams(0.5))
    assert target.read_bytes() == b"previous version"
    assert [p.name for p in tmp_path.iterdir()] == ["x.mcap"]


# ---------------------------------------------------------------- CDR encoders vs mcap_ros2


def _ref(ros_type):
    return serialize_dynamic(ros_type, ROS2MSG_DEFINITIONS[ros_type])[ros_type]


@settings(max_examples=40, deadline=None)
@given(
    frame=st.text(max_size=12),
    joint=st.text(max_size=9),
    t=st.integers(min_value=0, max_value=2**31 * 10**9 - 1),
    v=st.floats(allow_nan=False, width=64),
)
def test_cdr_encoders_are_byte_identical_to_mcap_ros2(frame, joint, t, v):
    ts = np.array([t], dtype=np.int64)
    stamp = {"sec": t // 10**9, "nanosec": t % 10**9}
    hdr = {"stamp": stamp, "frame_id": frame}
    pose = cdr.encode_pose_stamped(ts, {f.suffix: [v] for f in MEASURED_CP.fields}, frame)
    ref = _ref(MEASURED_CP.ros_type)({"header": hdr, "pose": {
        "position": {"x": v, "y": v, "z": v}, "orientation": {"x": v, "y": v, "z": v, "w": v}}})
    assert bytes(pose.payload(0)) == ref
    tw = cdr.encode_twist_stamped(ts, {f.suffix: [v] for f in MEASURED_CV.fields}, frame)
    ref = _ref(MEASURED_CV.ros_type)({"header": hdr, "twist": {
        "linear": {"x": v, "y": v, "z": v}, "angular": {"x": v, "y": v, "z": v}}})
    assert bytes(tw.payload(0)) == ref
    js = cdr.encode_joint_state1(ts, {"jaw": [v]}, frame, joint)
    ref = _ref(JAW.ros_type)({"header": hdr, "name": [joint], "position": [v],
                              "velocity": [], "effort": []})
    assert bytes(js.payload(0)) == ref
    assert bytes(cdr.encode_float64(ts, {"penetration": [v]}).payload(0)) == \
        _ref(PENETRATION.ros_type)({"data": v})
    assert bytes(cdr.encode_bool(ts, {"grasp": [v > 0]}).payload(0)) == \
        _ref(GRASP.ros_type)({"data": v > 0})
    assert cdr.encode_string(frame) == _ref(GESTURE.ros_type)({"data": frame})


def test_stamp_out_of_range_is_refused():
    with pytest.raises(ValueError, match="int32 seconds"):
        cdr.encode_pose_stamped(np.array([2**31 * 10**9]),
                                {f.suffix: [0.0] for f in MEASURED_CP.fields})


# ---------------------------------------------------------------- write_demo


@pytest.fixture(scope="module")
def demo():
    from tsc import synthetic
    return synthetic.simulate_task("suturing", 1, seed=4)[0]


def test_write_demo_gives_time_ordered_topics_at_their_rates_gesture_runs_and_metadata(
        tmp_path, demo):
    start = 1_700_000_000_000_000_000
    p = write_demo(tmp_path / "d.mcap", demo, start_ns=start, seed=2)
    by_topic: dict[str, list[int]] = {}
    gestures = []
    last = -1
    for ch, m in _decoded(p):
        assert m.log_time >= last
        last = m.log_time
        by_topic.setdefault(ch.topic, []).append(m.log_time)
        if ch.topic == GESTURE.topic():
            gestures.append(m)
    dur = demo.t_s[-1] - demo.t_s[0]
    arms = sorted(demo.arms)
    for arm in arms:
        for spec in (MEASURED_CP, MEASURED_CV, JAW, GRASP, PENETRATION):
            t = np.asarray(by_topic[spec.topic(arm)])
            assert abs(len(t) / dur - spec.rate_hz) < 0.02 * spec.rate_hz + 1 / dur
            assert start <= t[0] < start + 1e9 / spec.rate_hz
            assert np.all(np.diff(t) > 0)
    firsts = {by_topic[s.topic(a)][0] for a in arms for s in (MEASURED_CP, JAW, GRASP)}
    assert len(firsts) == 3 * len(arms), "every topic runs on its own clock"
    labels = [str(g) for g in demo.gesture]
    runs = [lab for i, lab in enumerate(labels) if i == 0 or lab != labels[i - 1]]
    with open(p, "rb") as f:
        rd = make_reader(f, decoder_factories=[DecoderFactory()])
        meta = next(iter(rd.iter_metadata())).metadata
        got = [dm.data for *_, dm in rd.iter_decoded_messages(topics=[GESTURE.topic()])]
        assert {ci.compression for ci in rd.get_summary().chunk_indexes} == {"zstd"}
    assert got == runs
    assert meta["procedure_id"] == demo.procedure_id and meta["task"] == demo.task
    assert meta["operator"] == demo.operator and meta["skill"] == demo.skill
    assert meta["started_at"].startswith("2023-11-14T22:13:20")
    assert set(meta) == {"procedure_id", "task", "operator", "skill", "site", "robot",
                         "started_at"}


def test_write_demo_can_leave_out_velocity_and_write_chosen_topics_as_json(tmp_path, demo):
    p = write_demo(tmp_path / "d.mcap", demo, with_velocity=False,
                   json_topics={MEASURED_CP.topic("PSM1")})
    chans = {ch.topic: ch.message_encoding for ch, _ in _decoded(p)}
    assert not any(t.endswith("measured_cv") for t in chans)
    assert chans[MEASURED_CP.topic("PSM1")] == JSON_ENCODING
    assert chans[MEASURED_CP.topic("PSM2")] == CDR_ENCODING
