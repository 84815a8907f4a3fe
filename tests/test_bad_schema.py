"""A contract channel whose ROS 2 message definition mcap_ros2 cannot use (a name that is not a
ROS name, wstring, a type containing itself) never escapes read_recording: the messages that
need that decoder are dropped with a note naming the schema, and a file left without a pose
is rejected ``bad_schema`` with a message naming the schema."""

from __future__ import annotations

import struct

import pytest
from mcap.writer import Writer
from mcap_ros2._dynamic import serialize_dynamic

from ingest.reader import read_recording, scan_recording
from ingest.types import RecordingRejected
from schemas.topics import JAW, MEASURED_CP, ROS2MSG_DEFINITIONS
from schemas.warehouse import REJECTION_REASONS

META = {"procedure_id": "schema", "task": "suturing"}
T0 = 1_700_000_000_000_000_000
CP1, JAW1 = MEASURED_CP.topic("PSM1"), JAW.topic("PSM1")
HEADER_SECTION = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id"

# how a recorder (or damage) can spoil the std_msgs/Header part of a definition
SPOILED = {
    "message name not a ROS name": ("MSG: std_msgs/Header", "MSG: std_msgs/Head-er"),
    "package name not a ROS name": ("MSG: std_msgs/Header", "MSG: Std-Msgs/Header"),
    "field type not a ROS name": ("builtin_interfaces/Time stamp", "builtin/interfaces/Time stamp"),
    "wstring field": ("string frame_id", "wstring frame_id"),
    "field name not a ROS name": ("string frame_id", "string Frame_id"),  # NameError
    "a type containing itself": (HEADER_SECTION, HEADER_SECTION + "\nstd_msgs/Header inner"),
}


def spoiled(ros_type: str, how: str) -> str:
    old, new = SPOILED[how]
    text = ROS2MSG_DEFINITIONS[ros_type]
    assert old in text
    return text.replace(old, new)


def _ser(ros_type, msg):
    return serialize_dynamic(ros_type, ROS2MSG_DEFINITIONS[ros_type])[ros_type](msg)


def pose_le(i: int) -> bytes:
    return _ser(MEASURED_CP.ros_type, {
        "header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "f"},
        "pose": {"position": {"x": 0.01 * i, "y": 0.0, "z": 0.0},
                 "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}})


def pose_be(i: int) -> bytes:
    """Big-endian CDR: valid, but only mcap_ros2's decoder reads it."""
    body = struct.pack(">iII", 1, 2, 2) + b"f\x00"
    body += b"\x00" * (-len(body) % 8)
    return b"\x00\x00\x00\x00" + body + struct.pack(">7d", 0.01 * i, 0, 0, 0, 0, 0, 1)


def two_joints(i: int) -> bytes:
    """A multi-joint JointState: only mcap_ros2's decoder reads it."""
    return _ser(JAW.ros_type, {
        "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "x"},
        "name": ["jaw", "wrist"], "position": [0.5, 0.1 * i], "velocity": [], "effort": []})


def write(path, channels):
    """channels: [(topic, ros_type, definition text, payload function)], 20 messages each."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        w.add_metadata("procedure", META)
        ids = []
        for topic, ros_type, text, _fn in channels:
            sid = w.register_schema(ros_type, "ros2msg", text.encode())
            ids.append(w.register_channel(topic, "cdr", sid))
        for i in range(20):
            for cid, (*_x, fn) in zip(ids, channels, strict=True):
                w.add_message(cid, T0 + i * 10**7, fn(i), T0 + i * 10**7)
        w.finish()
    return path


@pytest.mark.parametrize("how", sorted(SPOILED))
def test_unusable_jaw_schema_drops_its_messages_and_names_the_schema(tmp_path, how):
    p = write(tmp_path / "jaw.mcap", [
        (CP1, MEASURED_CP.ros_type, ROS2MSG_DEFINITIONS[MEASURED_CP.ros_type], pose_le),
        (JAW1, JAW.ros_type, spoiled(JAW.ros_type, how), two_joints),
    ])
    recording = read_recording(p)
    assert recording.status == "salvaged"
    assert len(recording.topics[CP1].log_time_ns) == 20  # the good channel is whole
    assert JAW1 not in recording.topics
    note = recording.salvage_note
    assert "20 contract messages undecodable" in note
    # a bad name fails when the decoder is built; wstring and a type containing itself
    # parse, then fail on every message: either way the note names the schema
    assert (f"{JAW1}: schema 'sensor_msgs/msg/JointState' unusable" in note
            or f"{JAW1} (cdr, schema 'sensor_msgs/msg/JointState'): messages undecodable" in note)


@pytest.mark.parametrize("how", ["message name not a ROS name", "package name not a ROS name",
                                 "field type not a ROS name"])
def test_pose_only_readable_with_an_unusable_schema_is_rejected_bad_schema(tmp_path, how):
    p = write(tmp_path / "pose.mcap", [
        (CP1, MEASURED_CP.ros_type, spoiled(MEASURED_CP.ros_type, how), pose_be),
    ])
    with pytest.raises(RecordingRejected) as ei:
        read_recording(p)
    e = ei.value
    assert e.reason == "bad_schema" and e.reason in REJECTION_REASONS
    assert e.source == str(p)
    assert f"{CP1} has schema 'geometry_msgs/msg/PoseStamped'" in e.message
    assert "InvalidResourceName" in e.message


def test_bulk_decodable_poses_survive_a_spoiled_schema(tmp_path):
    """The bulk decoder reads the contract layout itself: a spoiled definition costs only
    the rows that needed mcap_ros2 (here the big-endian half)."""
    p = write(tmp_path / "mixed.mcap", [
        (CP1, MEASURED_CP.ros_type, spoiled(MEASURED_CP.ros_type, "message name not a ROS name"),
         lambda i: pose_le(i) if i % 2 else pose_be(i)),
    ])
    recording = read_recording(p)
    assert recording.status == "salvaged"
    assert len(recording.topics[CP1].log_time_ns) == 10
    assert "schema 'geometry_msgs/msg/PoseStamped' unusable" in recording.salvage_note


def _poses_encoded_by(definition: str):
    """Pose payloads (x = 0.01 i, z = -0.5) laid out as ``definition`` says, as mcap_ros2
    encodes them."""
    encode = serialize_dynamic(MEASURED_CP.ros_type, definition)[MEASURED_CP.ros_type]

    def pose(i: int) -> bytes:
        return encode({"header": {"stamp": {"sec": 1, "nanosec": 2}, "frame_id": "f"},
                       "pose": {"position": {"x": 0.01 * i, "y": 0.0, "z": -0.5},
                                "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}})
    return pose


def test_a_schema_that_lays_the_pose_out_otherwise_is_decoded_by_its_text(tmp_path):
    # The type name is the contract's, the layout is not (Point declared as z, y, x): the
    # bulk decoder's fixed offsets would swap x and z and say ok.
    text = ROS2MSG_DEFINITIONS[MEASURED_CP.ros_type]
    point = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z"
    assert point in text
    permuted = text.replace(point, "MSG: geometry_msgs/Point\nfloat64 z\nfloat64 y\nfloat64 x")
    p = write(tmp_path / "permuted.mcap",
              [(CP1, MEASURED_CP.ros_type, permuted, _poses_encoded_by(permuted))])
    recording = read_recording(p)
    assert recording.status == "ok"
    values = recording.topics[CP1].values
    assert list(values["x"]) == [0.01 * i for i in range(20)] and set(values["z"]) == {-0.5}
    assert any("not in the standard layout (field 4 is float64 pose.position.z" in n
               for n in scan_recording(p).notes)


def test_a_type_defined_twice_is_laid_out_by_its_last_definition_as_mcap_ros2_decodes_it(
        tmp_path):
    text = ROS2MSG_DEFINITIONS[MEASURED_CP.ros_type]
    twice = (text + "\n" + "=" * 80 + "\nMSG: geometry_msgs/Point\nfloat64 z\nfloat64 y\n"
             "float64 x\n")
    p = write(tmp_path / "twice.mcap",
              [(CP1, MEASURED_CP.ros_type, twice, _poses_encoded_by(twice))])
    fast, general = read_recording(p), read_recording(p, decoder="general")
    for r in (fast, general):
        assert list(r.topics[CP1].values["x"]) == [0.01 * i for i in range(20)]
