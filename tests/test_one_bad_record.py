"""One bad message or record costs itself, not its chunk or its file: a JSON number no float
holds, a string no UTF-8 holds, a Channel record that does not parse inside a checksummed
chunk, a log time past int64 nanoseconds. And a damaged metadata record is named when it is
why a file has no task."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from ingest.reader import read_recording
from ingest.types import RecordingRejected
from schemas.topics import GESTURE, MEASURED_CP

META = {"procedure_id": "one_bad", "task": "suturing"}
T0 = 1_700_000_000_000_000_000
CP1, G = MEASURED_CP.topic("PSM1"), GESTURE.topic()
N = 50


def pose(i: int, x: object = None) -> bytes:
    t = T0 + i * 10**7
    x = 0.001 * i if x is None else x
    return (f'{{"header": {{"stamp": {{"sec": {t // 10**9}, "nanosec": {t % 10**9}}}, '
            f'"frame_id": ""}}, "pose": {{"position": {{"x": {x}, "y": 0.0, "z": 0.0}}, '
            '"orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}').encode()


def write(path, poses, gestures=(), *, t0: int = T0, meta=META, crcs: bool = True,
          camera_metadata: dict[str, str] | None = None, camera_times=()):
    """One chunk: the JSON pose channel, optional gesture messages, optional camera channel."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, enable_crcs=crcs,
                   enable_data_crcs=crcs)
        w.start("", "test")
        w.add_metadata("procedure", meta)
        sid = w.register_schema(MEASURED_CP.ros_type, "jsonschema", b"{}")
        cp = w.register_channel(CP1, "json", sid)
        gid = w.register_channel(G, "json", w.register_schema(GESTURE.ros_type, "jsonschema",
                                                              b"{}"))
        if camera_metadata is not None:
            cam = w.register_channel("/camera/left", "cdr", 0, camera_metadata)
            for t in camera_times:
                w.add_message(cam, t, b"frame", t)
        for i, payload in enumerate(poses):
            w.add_message(cp, t0 + i * 10**7, payload, t0 + i * 10**7)
        for i, payload in gestures:
            w.add_message(gid, t0 + i * 10**7, payload, t0 + i * 10**7)
        w.finish()
    return path


def test_a_json_number_no_float_holds_is_one_non_finite_sample(tmp_path):
    # float("9" * 400) raises OverflowError: it used to skip the whole chunk.
    p = write(tmp_path / "bigint.mcap", [pose(i, "9" * 400 if i == 20 else None)
                                         for i in range(N)])
    r = read_recording(p)
    assert len(r.topics[CP1].log_time_ns) == N
    assert sum(v != v for v in r.topics[CP1].values["x"]) == 1  # NaN: the aligner drops it


def test_a_gesture_string_no_utf8_holds_drops_that_message_only(tmp_path):
    gestures = [(0, json.dumps({"data": "G1"}).encode()), (10, b'{"data": "G\\ud800"}'),
                (20, json.dumps({"data": "G2"}).encode())]
    p = write(tmp_path / "surrogate.mcap", [pose(i) for i in range(N)], gestures)
    r = read_recording(p)
    assert list(r.topics[G].values["gesture"]) == ["G1", "G2"]
    assert len(r.topics[CP1].log_time_ns) == N
    assert "1 contract messages undecodable" in r.salvage_note


def test_a_channel_record_that_does_not_parse_inside_a_chunk_costs_itself_alone(tmp_path):
    p = write(tmp_path / "latin1.mcap", [pose(i) for i in range(N)], crcs=False,
              camera_metadata={"encoding": "\u00e9t\u00e9"})
    data = p.read_bytes()
    assert data.count("\u00e9t\u00e9".encode()) == 2  # in the chunk and the summary
    # the same length, no longer UTF-8 (CRCs off: the chunk is "checksummed" as the writer
    # left it, so only the record's own fields are wrong)
    p.write_bytes(data.replace("\u00e9t\u00e9".encode(), b"\xe9t\xe9\x20\x20"))
    r = read_recording(p)
    assert len(r.topics[CP1].log_time_ns) == N
    assert r.status == "salvaged"
    assert "Channel record in a chunk unreadable, skipped" in r.salvage_note


def test_log_times_past_int64_nanoseconds_are_dropped_never_wrapped_before_1970(tmp_path):
    late = 2**64 - 30 * 10**9  # read as int64, this is 30 s before 1970
    p = write(tmp_path / "late.mcap", [pose(i) for i in range(N)], t0=late)
    with pytest.raises(RecordingRejected) as e:
        read_recording(p)
    assert e.value.reason == "implausible_timestamps"
    assert f"{N} messages on channel" in e.value.message and "past 2262" in e.value.message


def test_a_late_log_time_on_a_channel_the_product_ignores_costs_nothing(tmp_path):
    p = write(tmp_path / "camera.mcap", [pose(i) for i in range(N)], camera_metadata={},
              camera_times=[2**64 - 30 * 10**9])
    r = read_recording(p)
    assert r.status == "ok" and len(r.topics[CP1].log_time_ns) == N


def test_a_damaged_metadata_record_is_named_when_it_is_why_there_is_no_task(tmp_path):
    p = write(tmp_path / "meta.mcap", [pose(i) for i in range(N)], crcs=False,
              meta={"procedure_id": "one_bad", "task": "suturing", "site": "caf\u00e9"})
    data = p.read_bytes()
    p.write_bytes(data.replace("caf\u00e9".encode(), b"caf\xff\xfe"))
    with pytest.raises(RecordingRejected) as e:
        read_recording(p)
    assert e.value.reason == "missing_task"
    assert "give one with --task (Metadata record at byte" in e.value.message


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _string(text: str) -> bytes:
    return struct.pack("<I", len(text.encode())) + text.encode()


def _channel(cid: int, topic: str) -> bytes:
    return struct.pack("<HH", cid, 1) + _string(topic) + _string("cdr") + struct.pack("<I", 0)


def test_the_summarys_copies_declare_only_the_channel_that_lost_its_record():
    # A message on a channel nothing declares (here a stray id 9) must not let the summary's
    # copies redeclare other channels: channel 2's own record, later in the file, says PSM2
    # (its summary copy says PSM3) and wins.
    from ingest import cdr
    from ingest.mcap_channels import ChannelDecoders
    from ingest.mcap_records import Opcode
    from ingest.mcap_scan_result import RecordingScan
    from schemas.topics import ROS2MSG_DEFINITIONS

    text = ROS2MSG_DEFINITIONS[MEASURED_CP.ros_type].encode()
    schema = (struct.pack("<H", 1) + _string(MEASURED_CP.ros_type) + _string("ros2msg")
              + struct.pack("<I", len(text)) + text)
    t = T0 + np.arange(N, dtype=np.int64) * 10**7
    one = {k: np.full(N, 0.01) for k in ("x", "y", "z", "qx", "qy", "qz")}
    poses = cdr.encode_pose_stamped(t, {**one, "qw": np.ones(N)})

    def messages(cid: int, n: int = N) -> bytes:
        return b"".join(_record(Opcode.MESSAGE, struct.pack("<HIQQ", cid, 0, int(t[i]), int(t[i]))
                                + poses.payload(i)) for i in range(n))

    scan = RecordingScan("mem://summary", "", 0)
    copies = ({1: schema}, {2: _channel(2, "/PSM3/measured_cp")})  # by schema / channel id
    decoders = ChannelDecoders(scan, "fast", {}, copies)
    decoders.read_records(_record(Opcode.SCHEMA, schema) + _record(Opcode.CHANNEL, _channel(
        1, CP1)) + messages(1) + messages(9, 1))
    decoders.read_records(_record(Opcode.CHANNEL, _channel(2, "/PSM2/measured_cp")) + messages(2))
    decoders.finish()
    assert sorted(scan.topics) == [CP1, "/PSM2/measured_cp"]
    assert len(scan.topics["/PSM2/measured_cp"].log_time_ns) == N
    assert "declared from the summary" not in "; ".join(scan.damage)
