"""Topics of a dVRK black-box recording (CONTRACT.md section 1), as data.

Each :class:`TopicSpec` names a topic pattern (``{arm}`` is replaced by the arm name), its ROS 2
type, and the fields the product reads from it: ``(column_suffix, field_path, unit)``. A field
path is a dotted attribute path into the decoded message; ``position[0]`` indexes a sequence.
"""

from __future__ import annotations

from dataclasses import dataclass

PATIENT_ARMS: tuple[str, ...] = ("PSM1", "PSM2", "PSM3")
MASTER_ARMS: tuple[str, ...] = ("MTML", "MTMR")
ARMS: tuple[str, ...] = PATIENT_ARMS + MASTER_ARMS

PROCEDURE_METADATA_NAME = "procedure"
METADATA_KEYS: tuple[str, ...] = (
    "procedure_id", "task", "operator", "skill", "site", "robot", "started_at",
)
SKILL_LEVELS: tuple[str, ...] = ("novice", "intermediate", "expert")
#: Task names are lower snake case (``suturing``, ``needle_passing``): a regular expression
#: a whole name matches.
TASK_NAME_PATTERN = r"[a-z][a-z0-9]*(?:_[a-z0-9]+)*"

# Profile and encodings written by the dVRK ROS 2 recorder.
PROFILE = "ros2"
CDR_ENCODING = "cdr"
ROS2MSG_SCHEMA_ENCODING = "ros2msg"
JSON_ENCODING = "json"
JSONSCHEMA_ENCODING = "jsonschema"


@dataclass(frozen=True)
class Field:
    suffix: str  # lake column suffix: the column is ``<arm lower>_<suffix>``
    path: str  # dotted path in the decoded message, e.g. ``pose.position.x``
    unit: str


@dataclass(frozen=True)
class TopicSpec:
    kind: str  # short stable name: "measured_cp", "measured_cv", "jaw", ...
    pattern: str  # topic with ``{arm}`` placeholder, or a literal topic
    ros_type: str
    fields: tuple[Field, ...]
    per_arm: bool = True
    rate_hz: float = 0.0  # the rate the dVRK recorder publishes at (0: event driven)

    def topic(self, arm: str | None = None) -> str:
        return self.pattern.format(arm=arm) if self.per_arm else self.pattern


MEASURED_CP = TopicSpec(
    "measured_cp", "/{arm}/measured_cp", "geometry_msgs/msg/PoseStamped",
    (
        Field("x", "pose.position.x", "m"),
        Field("y", "pose.position.y", "m"),
        Field("z", "pose.position.z", "m"),
        Field("qx", "pose.orientation.x", "1"),
        Field("qy", "pose.orientation.y", "1"),
        Field("qz", "pose.orientation.z", "1"),
        Field("qw", "pose.orientation.w", "1"),
    ),
    rate_hz=100.0,
)
MEASURED_CV = TopicSpec(
    "measured_cv", "/{arm}/measured_cv", "geometry_msgs/msg/TwistStamped",
    (
        Field("vx", "twist.linear.x", "m/s"),
        Field("vy", "twist.linear.y", "m/s"),
        Field("vz", "twist.linear.z", "m/s"),
        Field("wx", "twist.angular.x", "rad/s"),
        Field("wy", "twist.angular.y", "rad/s"),
        Field("wz", "twist.angular.z", "rad/s"),
    ),
    rate_hz=100.0,
)
JAW = TopicSpec(
    "jaw", "/{arm}/jaw/measured_js", "sensor_msgs/msg/JointState",
    (Field("jaw", "position[0]", "rad"),),
    rate_hz=50.0,
)
GRASP = TopicSpec(
    "grasp", "/{arm}/grasp", "std_msgs/msg/Bool", (Field("grasp", "data", "1"),), rate_hz=30.0,
)
PENETRATION = TopicSpec(
    "penetration_depth", "/{arm}/penetration_depth", "std_msgs/msg/Float64",
    (Field("penetration", "data", "m"),),
    rate_hz=30.0,
)
GESTURE = TopicSpec(
    "gesture", "/annotations/gesture", "std_msgs/msg/String",
    (Field("gesture", "data", ""),),
    per_arm=False,
)

#: The field suffixes of a pose's position and its xyzw orientation quaternion.
POSITION_SUFFIXES: tuple[str, ...] = tuple(f.suffix for f in MEASURED_CP.fields[:3])
QUATERNION_SUFFIXES: tuple[str, ...] = tuple(f.suffix for f in MEASURED_CP.fields[3:])

ARM_TOPICS: tuple[TopicSpec, ...] = (MEASURED_CP, MEASURED_CV, JAW, GRASP, PENETRATION)
ALL_TOPICS: tuple[TopicSpec, ...] = ARM_TOPICS + (GESTURE,)


def arm_column(arm: str, suffix: str) -> str:
    """Lake column name of one field of one arm, e.g. ``psm1_x``."""
    return f"{arm.lower()}_{suffix}"


def contract_topics() -> dict[str, tuple[TopicSpec, str | None]]:
    """Every concrete contract topic name -> (spec, arm or None)."""
    out: dict[str, tuple[TopicSpec, str | None]] = {}
    for spec in ARM_TOPICS:
        for arm in ARMS:
            out[spec.topic(arm)] = (spec, arm)
    out[GESTURE.topic()] = (GESTURE, None)
    return out


def parse_topic(topic: str) -> tuple[TopicSpec, str | None] | None:
    """The spec and arm of a contract topic, or None for a topic the product ignores."""
    return contract_topics().get(topic)


# --- ros2msg definitions, as the ROS 2 recorder stores them (dependencies after a separator).
_SEP = "=" * 80 + "\n"
_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_POINT = "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_VEC3 = "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
_POSE = "MSG: geometry_msgs/Pose\nPoint position\nQuaternion orientation\n"
_TWIST = "MSG: geometry_msgs/Twist\nVector3 linear\nVector3 angular\n"

ROS2MSG_DEFINITIONS: dict[str, str] = {
    "geometry_msgs/msg/PoseStamped": (
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n"
        + _SEP + _HEADER + _SEP + _TIME + _SEP + _POSE + _SEP + _POINT + _SEP + _QUAT
    ),
    "geometry_msgs/msg/TwistStamped": (
        "std_msgs/Header header\ngeometry_msgs/Twist twist\n"
        + _SEP + _HEADER + _SEP + _TIME + _SEP + _TWIST + _SEP + _VEC3
    ),
    "sensor_msgs/msg/JointState": (
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n" + _SEP + _HEADER + _SEP + _TIME
    ),
    "std_msgs/msg/Bool": "bool data\n",
    "std_msgs/msg/Float64": "float64 data\n",
    "std_msgs/msg/String": "string data\n",
}

# --- JSON schemas for json-encoded channels: same field names as the ROS message.
_JS_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nanosec": {"type": "integer"}},
}
_JS_HEADER = {
    "type": "object",
    "properties": {"stamp": _JS_TIME, "frame_id": {"type": "string"}},
}


def _js_xyz(names: str) -> dict:
    return {"type": "object", "properties": {n: {"type": "number"} for n in names}}


JSON_SCHEMAS: dict[str, dict] = {
    "geometry_msgs/msg/PoseStamped": {
        "type": "object",
        "properties": {
            "header": _JS_HEADER,
            "pose": {
                "type": "object",
                "properties": {"position": _js_xyz("xyz"), "orientation": _js_xyz("xyzw")},
            },
        },
    },
    "geometry_msgs/msg/TwistStamped": {
        "type": "object",
        "properties": {
            "header": _JS_HEADER,
            "twist": {
                "type": "object",
                "properties": {"linear": _js_xyz("xyz"), "angular": _js_xyz("xyz")},
            },
        },
    },
    "sensor_msgs/msg/JointState": {
        "type": "object",
        "properties": {
            "header": _JS_HEADER,
            "name": {"type": "array", "items": {"type": "string"}},
            "position": {"type": "array", "items": {"type": "number"}},
            "velocity": {"type": "array", "items": {"type": "number"}},
            "effort": {"type": "array", "items": {"type": "number"}},
        },
    },
    "std_msgs/msg/Bool": {"type": "object", "properties": {"data": {"type": "boolean"}}},
    "std_msgs/msg/Float64": {"type": "object", "properties": {"data": {"type": "number"}}},
    "std_msgs/msg/String": {"type": "object", "properties": {"data": {"type": "string"}}},
}
