"""The reader on well-formed files: values, order, sha256, the bulk decoder against the general
one, and the unusual layouts that must fall back to mcap_ros2."""

from __future__ import annotations

import hashlib
import struct

import numpy as np
import pytest
from mcap.writer import Writer
from mcap_ros2._dynamic import serialize_dynamic

from ingest.reader import read_recording, scan_recording
from ingest.types import TopicArrays
from ingest.writer import example_streams, write_demo, write_recording
from schemas.topics import (
    GESTURE,
    GRASP,
    JAW,
    MEASURED_CP,
    MEASURED_CV,
    PENETRATION,
    ROS2MSG_DEFINITIONS,
)

META = {"procedure_id": "p1", "task": "suturing"}
CP1 = MEASURED_CP.topic("PSM1")


def assert_same_topics(a, b):
    assert set(a) == set(b)
    for topic in a:
        np.testing.assert_array_equal(a[topic].log_time_ns, b[topic].log_time_ns, err_msg=topic)
        assert set(a[topic].values) == set(b[topic].values)
        for k in a[topic].values:
            x, y = a[topic].values[k], b[topic].values[k]
            assert x.dtype == y.dtype, (topic, k)
            np.testing.assert_array_equal(x, y, err_msg=f"{topic} {k}")


def raw_file(path, channels, metadata=META, chunked=True, compression="zstd"):
    """A file written message by message: channels = [(topic, ros_type, encoding, [(t, payload)])]
    in file order (times may be out of order)."""
    from mcap.writer import CompressionType

    comp = {"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[compression]
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=chunked, compression=comp)
        w.start(profile="ros2", library="test")
        if metadata is not None:
            w.add_metadata("procedure", metadata)
        ids = []
        for topic, ros_type, enc, _msgs in channels:
            sid = w.register_schema(ros_type, "ros2msg", ROS2MSG_DEFINITIONS[ros_type].encode())
            ids.append(w.register_channel(topic, enc, sid))
        for cid, (_t, _r, _e, msgs) in zip(ids, channels, strict=True):
            for t, payload in msgs:
                w.add_message(cid, t, payload, t)
        w.finish()
    return path


def test_values_times_and_sha256(tmp_path):
    streams = example_streams(4.0, masters=("MTML",), seed=3)
    p = write_recording(tmp_path / "r.mcap", META, streams)
    recording = read_recording(p)
    assert recording.status == "ok" and recording.salvage_note == ""
    assert recording.sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
    assert recording.metadata == META
    assert recording.source_uri == str(p)
    assert recording.n_messages == sum(len(s.log_time_ns) for s in streams.values())
    assert_same_topics(recording.topics, streams)
    assert recording.topics[GRASP.topic("PSM1")].values["grasp"].dtype == bool
    assert recording.topics[GESTURE.topic()].values["gesture"].dtype == object


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_fast_decoder_equals_general_decoder(tmp_path, compression):
    streams = example_streams(3.0, masters=("MTMR",), seed=5)
    streams[CP1].values["x"][[2, 5]] = [np.nan, np.inf]
    jt = {MEASURED_CP.topic("PSM2"), JAW.topic("PSM2")}
    p = write_recording(tmp_path / "r.mcap", META, streams, json_topics=jt,
                        compression=compression, chunk_size=8192)
    fast = scan_recording(p, decoder="fast")
    general = scan_recording(p, decoder="general")
    assert fast.n_general == 0 and fast.n_fast > 0
    assert general.n_fast == 0 and general.n_general == fast.n_fast
    assert fast.n_json == general.n_json > 0
    assert_same_topics(fast.topics, general.topics)
    assert_same_topics(fast.topics, streams)


def test_fast_equals_general_on_simulated_demo(tmp_path):
    from tsc import synthetic
    demo = synthetic.simulate_task("needle_passing", 1, seed=2)[0]
    p = write_demo(tmp_path / "d.mcap", demo, json_topics={PENETRATION.topic("PSM1")})
    fast = read_recording(p)
    general = read_recording(p, decoder="general")
    assert fast.status == general.status == "ok"
    assert_same_topics(fast.topics, general.topics)
    assert fast.metadata["task"] == "needle_passing"


def _pose_be(t, vals, frame=b"base"):
    """PoseStamped in big-endian CDR (a valid encoding the bulk decoder does not take)."""
    fb = frame + b"\x00"
    body = struct.pack(">iII", t // 10**9, t % 10**9, len(fb)) + fb
    body += b"\x00" * (-len(body) % 8)
    return b"\x00\x00\x00\x00" + body + struct.pack(">7d", *vals)


def _ser(ros_type, msg):
    return serialize_dynamic(ros_type, ROS2MSG_DEFINITIONS[ros_type])[ros_type](msg)


def test_unusual_layouts_fall_back_to_general_decoder(tmp_path):
    t0 = 1_700_000_000_000_000_000
    le = [
        (t0 + i, _ser(MEASURED_CP.ros_type, {
            "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "f"},
            "pose": {"position": {"x": float(i), "y": 0.0, "z": 0.0},
                     "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}))
        for i in range(4)
    ]
    be = [(t0 + 10 + i, _pose_be(t0, [10.0 + i, 1, 2, 0, 0, 0, 1])) for i in range(3)]
    # interleave so one chunk holds both layouts on the same channel
    poses = [le[0], be[0], le[1], be[1], le[2], be[2], le[3]]

    def js(names, pos, vel=(), eff=()):
        return _ser(JAW.ros_type, {
            "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "x"},
            "name": list(names), "position": list(pos), "velocity": list(vel),
            "effort": list(eff)})

    jaws = [
        (t0 + 1, js(["jaw"], [0.25])),
        (t0 + 2, js(["jaw"], [0.5], [0.1], [0.2])),  # dVRK style: velocity and effort too
        (t0 + 3, js(["jaw", "wrist"], [0.75, 9.0])),  # multi-joint: general decoder
        (t0 + 4, js(["jaw"], [])),  # no position: a NaN sample, kept
    ]
    p = raw_file(tmp_path / "u.mcap", [
        (CP1, MEASURED_CP.ros_type, "cdr", poses),
        (JAW.topic("PSM1"), JAW.ros_type, "cdr", jaws),
    ])
    scan = scan_recording(p)
    assert scan.n_general == 3 + 2
    assert scan.n_fast == 4 + 2
    x = scan.topics[CP1].values["x"]
    np.testing.assert_array_equal(x, [0, 10, 1, 11, 2, 12, 3])
    np.testing.assert_array_equal(scan.topics[CP1].values["qw"], np.ones(7))
    np.testing.assert_array_equal(scan.topics[JAW.topic("PSM1")].values["jaw"],
                                  [0.25, 0.5, 0.75, np.nan])
    assert_same_topics(scan.topics, scan_recording(p, decoder="general").topics)


def test_bad_samples_and_times_are_kept_as_read(tmp_path):
    t = [5, 3, 3, 9, 1]  # out of order and duplicated
    vals = [1.0, np.nan, np.inf, -np.inf, 2.0]
    pen = [(ti, struct.pack("<4sd", b"\x00\x01\x00\x00", v)) for ti, v in zip(t, vals,
                                                                              strict=True)]
    cp = [(ti, _ser(MEASURED_CP.ros_type, {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": ""},
        "pose": {"position": {"x": v, "y": 0.0, "z": 0.0},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}))
        for ti, v in zip(t, vals, strict=True)]
    p = raw_file(tmp_path / "n.mcap", [
        (PENETRATION.topic("PSM2"), PENETRATION.ros_type, "cdr", pen),
        (MEASURED_CP.topic("PSM2"), MEASURED_CP.ros_type, "cdr", cp),
    ])
    recording = read_recording(p)
    assert recording.status == "ok"
    for topic in (PENETRATION.topic("PSM2"), MEASURED_CP.topic("PSM2")):
        ta = recording.topics[topic]
        np.testing.assert_array_equal(ta.log_time_ns, t)
        key = "penetration" if topic.endswith("depth") else "x"
        np.testing.assert_array_equal(ta.values[key], vals)


def test_messages_written_outside_chunks_are_read_like_chunked_ones(tmp_path):
    streams = example_streams(1.0)
    msgs = {}
    for topic in (CP1, MEASURED_CV.topic("PSM1"), GRASP.topic("PSM1")):
        full = read_recording(write_recording(tmp_path / "ref.mcap", META, streams))
        msgs[topic] = full.topics[topic]
    chans = []
    from ingest import cdr

    enc = {CP1: cdr.encode_pose_stamped, MEASURED_CV.topic("PSM1"): cdr.encode_twist_stamped,
           GRASP.topic("PSM1"): cdr.encode_bool}
    for topic, fn in enc.items():
        spec = {CP1: MEASURED_CP, MEASURED_CV.topic("PSM1"): MEASURED_CV,
                GRASP.topic("PSM1"): GRASP}[topic]
        s = streams[topic]
        batch = fn(s.log_time_ns, s.values)
        chans.append((topic, spec.ros_type, "cdr",
                      list(zip(s.log_time_ns.tolist(), batch.payloads(), strict=True))))
    p = raw_file(tmp_path / "u.mcap", chans, chunked=False)
    recording = read_recording(p)
    assert recording.status == "ok"
    assert_same_topics(recording.topics, {t: streams[t] for t in enc})


def test_ignored_topics_and_counts(tmp_path):
    streams = example_streams(1.0, arms=("PSM1",), with_gestures=False)
    chans = [("/camera/left/image_raw", "std_msgs/msg/String", "cdr",
              [(10**18 + i, _ser("std_msgs/msg/String", {"data": "img"})) for i in range(7)]),
             ("/PSM3/measured_cp", "std_msgs/msg/Float64", "cdr",  # wrong type on a contract
              [(10**18, struct.pack("<4sd", b"\x00\x01\x00\x00", 1.0))])]
    s = streams[CP1]
    from ingest import cdr

    b = cdr.encode_pose_stamped(s.log_time_ns, s.values)
    chans.append((CP1, MEASURED_CP.ros_type, "cdr",
                  list(zip(s.log_time_ns.tolist(), b.payloads(), strict=True))))
    p = raw_file(tmp_path / "i.mcap", chans)
    recording = read_recording(p)
    assert "/camera/left/image_raw" in recording.ignored_topics
    assert set(recording.topics) == {CP1}
    scan = scan_recording(p)
    assert scan.topic_counts["/camera/left/image_raw"] == 7
    assert scan.topic_counts[CP1] == len(s.log_time_ns)
    # a contract topic with the wrong type is ignored, never misread as a pose
    assert "/PSM3/measured_cp" in recording.ignored_topics
    assert recording.status == "ok"
    assert any("the contract says" in n for n in scan.notes)


def test_fresh_decoder_per_file(tmp_path):
    """Schema id 1 is a PoseStamped in one file and a Float64 in the other."""
    s = example_streams(0.5, arms=("PSM1",), with_gestures=False)
    pen = PENETRATION.topic("PSM1")
    a = write_recording(tmp_path / "a.mcap", META, {CP1: s[CP1], pen: s[pen]})
    b = write_recording(tmp_path / "b.mcap", META, {pen: s[pen], CP1: s[CP1]})
    for _ in range(2):
        for p in (a, b):
            recording = read_recording(p, decoder="general")
            assert_same_topics(recording.topics, {CP1: s[CP1], pen: s[pen]})


def test_an_unknown_decoder_name_is_refused(tmp_path):
    p = write_recording(tmp_path / "a.mcap", META, example_streams(0.2))
    with pytest.raises(ValueError, match="decoder"):
        read_recording(p, decoder="turbo")


def test_empty_streams_are_absent_not_empty(tmp_path):
    s = example_streams(0.5, arms=("PSM1",), with_gestures=False)
    s[GRASP.topic("PSM1")] = TopicArrays(GRASP.topic("PSM1"), np.empty(0, np.int64),
                                         {"grasp": np.empty(0, bool)})
    recording = read_recording(write_recording(tmp_path / "a.mcap", META, s))
    assert GRASP.topic("PSM1") not in recording.topics
    assert CP1 in recording.topics


def test_json_nulls_and_missing_fields(tmp_path):
    import json as _json

    t0 = 1_700_000_000_000_000_000

    def pose(x, drop=None):
        m = {"header": {"stamp": {"sec": 1, "nanosec": 0}, "frame_id": ""},
             "pose": {"position": {"x": x, "y": 0.0, "z": 0.0},
                      "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}
        if drop:
            del m["pose"][drop]
        return _json.dumps(m).encode()

    msgs = [(t0, pose(1.0)), (t0 + 1, pose(None)), (t0 + 2, pose(2.0, drop="orientation")),
            (t0 + 3, b"{not json"), (t0 + 4, pose(3.0)), (t0 + 5, pose(float("nan"))),
            (t0 + 6, b"\xff\xfe{}")]
    assert b"NaN" in msgs[5][1]  # Python's json writes a non-standard NaN literal
    p = raw_file(tmp_path / "j.mcap", [(CP1, MEASURED_CP.ros_type, "json", msgs)])
    recording = read_recording(p)
    # null and NaN are NaN samples (kept, the aligner drops them); a message without the
    # field, not JSON or not UTF-8 cannot be read: dropped and reported
    np.testing.assert_array_equal(recording.topics[CP1].values["x"], [1.0, np.nan, 3.0, np.nan])
    np.testing.assert_array_equal(recording.topics[CP1].log_time_ns, [t0, t0 + 1, t0 + 4, t0 + 5])
    assert recording.status == "salvaged"
    assert "3 contract messages undecodable" in recording.salvage_note


def test_padded_payloads_take_the_fast_path(tmp_path):
    """Some middlewares pad serialised messages to 4 or 8 bytes."""
    t0 = 10**18
    grasp = [(t0 + i, b"\x00\x01\x00\x00" + bytes([i % 2]) + b"\x00\x00\x00") for i in range(5)]
    s = example_streams(0.2, arms=("PSM1",), with_gestures=False)[CP1]
    from ingest import cdr

    b = cdr.encode_pose_stamped(s.log_time_ns, s.values)
    p = raw_file(tmp_path / "p.mcap", [
        (GRASP.topic("PSM1"), GRASP.ros_type, "cdr", grasp),
        (CP1, MEASURED_CP.ros_type, "cdr",
         [(t, pl + b"\x00" * 4) for t, pl in zip(s.log_time_ns.tolist(), b.payloads(),
                                                  strict=True)]),
    ])
    scan = scan_recording(p)
    assert scan.n_general == 0
    np.testing.assert_array_equal(scan.topics[GRASP.topic("PSM1")].values["grasp"],
                                  [False, True, False, True, False])
    assert_same_topics(scan.topics, scan_recording(p, decoder="general").topics)
    np.testing.assert_array_equal(scan.topics[CP1].values["qw"], s.values["qw"])


# ------------------------------------------------------------------ fast vs general, fuzzed

_TYPES = [MEASURED_CP.ros_type, MEASURED_CV.ros_type, JAW.ros_type, GRASP.ros_type,
          PENETRATION.ros_type, GESTURE.ros_type]


def _valid_payload(ros_type, draw):
    from hypothesis import strategies as st

    f = st.floats(allow_nan=False, width=64)
    txt = st.text(max_size=10)
    hdr = {"stamp": {"sec": draw(st.integers(0, 2**31 - 1)),
                     "nanosec": draw(st.integers(0, 10**9 - 1))}, "frame_id": draw(txt)}
    if ros_type == MEASURED_CP.ros_type:
        m = {"header": hdr, "pose": {"position": {k: draw(f) for k in "xyz"},
                                     "orientation": {k: draw(f) for k in "xyzw"}}}
    elif ros_type == MEASURED_CV.ros_type:
        m = {"header": hdr, "twist": {"linear": {k: draw(f) for k in "xyz"},
                                      "angular": {k: draw(f) for k in "xyz"}}}
    elif ros_type == JAW.ros_type:
        n = draw(st.integers(0, 3))
        m = {"header": hdr, "name": [draw(txt) for _ in range(n)],
             "position": [draw(f) for _ in range(draw(st.integers(0, 3)))],
             "velocity": [draw(f) for _ in range(draw(st.integers(0, 2)))],
             "effort": [draw(f) for _ in range(draw(st.integers(0, 2)))]}
    elif ros_type == GRASP.ros_type:
        m = {"data": draw(st.booleans())}
    elif ros_type == PENETRATION.ros_type:
        m = {"data": draw(f)}
    else:
        m = {"data": draw(txt)}
    return _ser(ros_type, m)


# Under pytest-xdist a worker may host a Prefect test server, whose background threads draw
# from the global ``random`` (``prefect.utilities.math`` jittered intervals, the observation
# delivery's backoff); hypothesis sees that state move during a draw and warns, though this
# test's strategies never use ``random``.
@pytest.mark.filterwarnings(
    "ignore:Do not use the `random` module inside strategies"
    ":hypothesis.errors.HypothesisDeprecationWarning")
def test_bulk_decoders_agree_with_mcap_ros2_on_arbitrary_payloads():
    """Valid, truncated, extended and bit-flipped payloads: the bulk decoder never raises,
    and every row it accepts decodes to exactly what mcap_ros2 gives."""
    from hypothesis import given, settings
    from hypothesis import strategies as st
    from mcap_ros2._dynamic import generate_dynamic

    from ingest.cdr import FAST_DECODERS
    from ingest.message_decoding import extract as _extract
    from ingest.message_decoding import path_parts as _path_parts
    from schemas.topics import parse_topic

    specs = {MEASURED_CP.ros_type: MEASURED_CP, MEASURED_CV.ros_type: MEASURED_CV,
             JAW.ros_type: JAW, GRASP.ros_type: GRASP, PENETRATION.ros_type: PENETRATION,
             GESTURE.ros_type: GESTURE}
    assert parse_topic(GESTURE.topic()) is not None

    @settings(max_examples=120, deadline=None)
    @given(data=st.data())
    def check(data):
        ros_type = data.draw(st.sampled_from(_TYPES))
        general = generate_dynamic(ros_type, ROS2MSG_DEFINITIONS[ros_type])[ros_type]
        payloads, kinds = [], []
        for _ in range(data.draw(st.integers(1, 6))):
            p = bytearray(_valid_payload(ros_type, data.draw))
            how = data.draw(st.sampled_from(["valid", "valid", "cut", "extend", "flip", "be"]))
            if how == "cut":
                p = p[:data.draw(st.integers(0, len(p)))]
            elif how == "extend":
                p += bytes(data.draw(st.integers(1, 12)))
            elif how == "flip" and p:
                i = data.draw(st.integers(0, len(p) - 1))
                p[i] ^= data.draw(st.integers(1, 255))
            elif how == "be" and len(p) > 1:
                p[1] = 0
            payloads.append(bytes(p))
            kinds.append(how)
        # in a chunk every payload follows its 31-byte message record header
        lead = data.draw(st.integers(31, 60))
        buf = bytearray(bytes(lead))
        starts = []
        for p in payloads:
            starts.append(len(buf))
            buf += p + bytes(31)
        arr = np.frombuffer(bytes(buf), np.uint8)
        vals, ok = FAST_DECODERS[ros_type](arr, np.array(starts, np.int64),
                                           np.array([len(p) for p in payloads], np.int64))
        spec = specs[ros_type]
        for i, how in enumerate(kinds):
            if how == "valid" and ros_type != JAW.ros_type:
                assert ok[i], ("a valid fixed-layout message was refused", payloads[i])
        for i in np.flatnonzero(ok):
            try:
                msg = general(payloads[i])
            except UnicodeDecodeError:
                # documented leniency: the bulk decoder never reads header.frame_id, so a
                # damaged frame name does not cost the sample
                assert ros_type != GESTURE.ros_type
                continue
            for f in spec.fields:
                want = _extract(msg, _path_parts(f.path), False)
                got = vals[f.suffix][i]
                assert got == want or (got != got and want != want), (ros_type, payloads[i])

    check()
