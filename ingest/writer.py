"""Write contract MCAP recordings, as the dVRK ROS 2 recorder would (CONTRACT.md section 1).

``write_recording`` turns per-topic arrays into a ``ros2`` profile file: ``cdr`` messages with
``ros2msg`` schemas (optionally ``json`` channels with ``jsonschema`` schemas), header stamps
taken from ``log_time``, ``publish_time == log_time``, the ``procedure`` metadata record, all
messages interleaved in log-time order, chunked and compressed. CDR payloads are produced in
bulk by :mod:`ingest.cdr` (byte-identical to ``mcap_ros2``), the container by
``mcap.writer.Writer``. The file appears under its final name only once complete.

``write_demo`` turns a simulated :class:`tsc.synthetic.SurgicalDemo` into such a recording with
each topic on its own rate and clock.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.writer import CompressionType, IndexType, Writer

from ingest import cdr
from ingest.atomic import atomic_output
from ingest.types import TopicArrays
from schemas.topics import (
    ARMS,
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
    POSITION_SUFFIXES,
    PROCEDURE_METADATA_NAME,
    PROFILE,
    ROS2MSG_DEFINITIONS,
    ROS2MSG_SCHEMA_ENCODING,
    TopicSpec,
    parse_topic,
)

if TYPE_CHECKING:  # the simulator is another engineer's module; only its shape is needed
    from tsc.synthetic import SurgicalDemo

LIBRARY = "tsc-pipeline ingest.writer (dVRK ros2 recorder layout)"
DEFAULT_CHUNK_SIZE = 1024 * 1024
DEFAULT_START_NS = 1_735_689_600_000_000_000  # 2025-01-01T00:00:00Z
_COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


def _frame_id(spec: TopicSpec, arm: str | None) -> str:
    # dVRK publishes Cartesian quantities in the arm's base frame
    return f"{arm}_base" if arm and spec in (MEASURED_CP, MEASURED_CV) else ""


def _check_stream(topic: str, spec: TopicSpec, ta: TopicArrays) -> np.ndarray:
    t = np.asarray(ta.log_time_ns)
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.integer):
        raise ValueError(
            f"{topic}: log_time_ns must be a 1-D integer array, got {t.dtype}{t.shape}"
        )
    if t.size and t.min() < 0:
        raise ValueError(f"{topic}: log_time_ns must be >= 0 (ns since the epoch)")
    for f in spec.fields:
        if f.suffix not in ta.values:
            raise ValueError(f"{topic}: missing values[{f.suffix!r}] ({spec.ros_type} {f.path})")
        if len(ta.values[f.suffix]) != t.size:
            raise ValueError(
                f"{topic}: values[{f.suffix!r}] has {len(ta.values[f.suffix])} samples, "
                f"log_time_ns has {t.size}"
            )
    return t.astype(np.int64)


def _stamp(t: int) -> dict[str, int]:
    return {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}


def _set_path(msg: dict[str, Any], path: str, value: Any) -> None:
    """Set ``pose.position.x`` or ``position[0]`` in a nested dict message."""
    parts = path.split(".")
    d = msg
    for p in parts[:-1]:
        d = d.setdefault(p, {})
    last = parts[-1]
    if last.endswith("]"):
        name, idx = last[:-1].split("[")
        seq = d.setdefault(name, [])
        i = int(idx)
        while len(seq) <= i:
            seq.append(0.0)
        seq[i] = value
    else:
        d[last] = value


def _json_payloads(spec: TopicSpec, arm: str | None, t: np.ndarray,
                   values: Mapping[str, np.ndarray]) -> list[bytes]:
    cols = [(f.path, np.asarray(values[f.suffix]).tolist()) for f in spec.fields]
    stamped = spec.ros_type in (MEASURED_CP.ros_type, MEASURED_CV.ros_type, JAW.ros_type)
    out = []
    for i, ti in enumerate(t.tolist()):
        msg: dict[str, Any] = {}
        if stamped:
            msg["header"] = {"stamp": _stamp(ti), "frame_id": _frame_id(spec, arm)}
        if spec is JAW:
            msg.update(name=["jaw"], velocity=[], effort=[])
        for path, col in cols:
            v = col[i]
            # JSON has no NaN/inf; the recorder would write null
            if isinstance(v, float) and not np.isfinite(v):
                v = None
            _set_path(msg, path, v)
        out.append(json.dumps(msg, separators=(",", ":")).encode())
    return out


def _cdr_payloads(spec: TopicSpec, arm: str | None, t: np.ndarray,
                  values: Mapping[str, np.ndarray]) -> cdr.EncodedBatch | list[bytes]:
    vals = dict(values)
    if spec is MEASURED_CP:
        return cdr.encode_pose_stamped(t, vals, _frame_id(spec, arm))
    if spec is MEASURED_CV:
        return cdr.encode_twist_stamped(t, vals, _frame_id(spec, arm))
    if spec is JAW:
        return cdr.encode_joint_state1(t, vals, _frame_id(spec, arm))
    if spec is GRASP:
        return cdr.encode_bool(t, vals)
    if spec is PENETRATION:
        return cdr.encode_float64(t, vals)
    if spec is GESTURE:
        return [cdr.encode_string(str(s)) for s in vals[GESTURE.fields[0].suffix]]
    raise ValueError(f"no CDR encoder for {spec.ros_type}")


_Encoded = tuple[str, TopicSpec, bool, np.ndarray, Any]  # topic, spec, as JSON, times, payloads


def _encode_streams(streams: Mapping[str, TopicArrays], json_topics: frozenset[str]
                    ) -> list[_Encoded]:
    """Every stream's payloads (JSON for ``json_topics``, else CDR), checked."""
    encoded: list[_Encoded] = []
    for topic, ta in streams.items():
        parsed = parse_topic(topic)
        if parsed is None:
            raise ValueError(f"{topic!r} is not a contract topic (see schemas.topics)")
        spec, arm = parsed
        t = _check_stream(topic, spec, ta)
        as_json = topic in json_topics
        payloads = (_json_payloads if as_json else _cdr_payloads)(spec, arm, t, ta.values)
        encoded.append((topic, spec, as_json, t, payloads))
    return encoded


def _register_channels(writer: Writer, encoded: list[_Encoded]) -> list[int]:
    """One schema per message type and encoding, one channel per stream; the channel ids."""
    schema_ids: dict[tuple[str, bool], int] = {}
    channel_ids: list[int] = []
    for topic, spec, as_json, _t, _p in encoded:
        key = (spec.ros_type, as_json)
        if key not in schema_ids:
            if as_json:
                data = json.dumps(JSON_SCHEMAS[spec.ros_type]).encode()
                enc = JSONSCHEMA_ENCODING
            else:
                data = ROS2MSG_DEFINITIONS[spec.ros_type].encode()
                enc = ROS2MSG_SCHEMA_ENCODING
            schema_ids[key] = writer.register_schema(spec.ros_type, enc, data)
        channel_ids.append(writer.register_channel(
            topic, JSON_ENCODING if as_json else CDR_ENCODING, schema_ids[key],
        ))
    return channel_ids


def _write_messages(writer: Writer, encoded: list[_Encoded], channel_ids: list[int]) -> None:
    """Every stream's messages, interleaved in log-time order; ties keep the streams' order
    (stable sort)."""
    all_t = np.concatenate([e[3] for e in encoded]) if encoded else np.empty(0, np.int64)
    which = np.concatenate(
        [np.full(len(e[3]), i, dtype=np.int32) for i, e in enumerate(encoded)]
    ) if encoded else np.empty(0, np.int32)
    index = np.concatenate([np.arange(len(e[3])) for e in encoded]) if encoded else which
    order = np.argsort(all_t, kind="stable")
    sources = [
        e[4].payloads() if isinstance(e[4], cdr.EncodedBatch) else e[4] for e in encoded
    ]
    add = writer.add_message
    for w, i, t in zip(which[order].tolist(), index[order].tolist(),
                       all_t[order].tolist(), strict=True):
        add(channel_ids[w], t, sources[w][i], t, i)


def write_recording(
    path: str | os.PathLike[str],
    metadata: Mapping[str, str],
    streams: Mapping[str, TopicArrays],
    json_topics: Iterable[str] = frozenset(),
    compression: str = "zstd",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    with_summary: bool = True,
) -> Path:
    """Write one contract MCAP recording and return its path.

    ``streams`` maps concrete contract topic names (``/PSM1/measured_cp``...) to their samples;
    ``values`` are keyed by ``schemas.topics`` ``Field.suffix``. Topics in ``json_topics`` get
    ``json`` channels, the others ``cdr``. ``with_summary=False`` writes no summary or index
    (like a recorder that never closed its file cleanly, minus the truncation). The file is
    written under a temporary name and renamed, so a crash never leaves a whole-looking file.
    """
    path = Path(path)
    if compression not in _COMPRESSION:
        raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
    json_topics = frozenset(json_topics)
    unknown_json = json_topics - set(streams)
    if unknown_json:
        raise ValueError(f"json_topics not in streams: {sorted(unknown_json)}")
    for k, v in metadata.items():
        if not isinstance(k, str) or not isinstance(v, str):
            raise ValueError(f"metadata must map str to str, got {k!r}: {v!r}")
    # Encode every stream first: a bad stream fails before any file exists.
    encoded = _encode_streams(streams, json_topics)
    with atomic_output(path) as fh:
        if with_summary:
            writer = Writer(fh, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        else:
            writer = Writer(
                fh, chunk_size=chunk_size, compression=_COMPRESSION[compression],
                index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                use_statistics=False, use_summary_offsets=False,
            )
        writer.start(profile=PROFILE, library=LIBRARY)
        # Metadata first: a recorder that crashes mid-run still leaves the task behind.
        writer.add_metadata(PROCEDURE_METADATA_NAME, dict(metadata))
        _write_messages(writer, encoded, _register_channels(writer, encoded))
        writer.finish()
    return path


# --------------------------------------------------------------------------- simulator


def _topic_times(rng: np.random.Generator, t_end: float, rate_hz: float) -> np.ndarray:
    """Sample times (s) of one topic: its own clock offset, small jitter, monotonic."""
    period = 1.0 / rate_hz
    offset = rng.uniform(0.0, period)
    grid = offset + np.arange(0.0, max(t_end - offset, 0.0) + 1e-12, period)
    jitter = np.clip(rng.normal(0.0, period * 0.03, grid.size), -period / 4, period / 4)
    return grid + jitter


def _interp(t_src: np.ndarray, t: np.ndarray, y: np.ndarray) -> np.ndarray:
    if y.ndim == 1:
        return np.interp(t, t_src, y)
    return np.stack([np.interp(t, t_src, y[:, j]) for j in range(y.shape[1])], axis=1)


def _angular_velocity(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """World-frame angular velocity (rad/s) from xyzw quaternions: w = 2 * dq/dt * conj(q)."""
    dq = np.gradient(q, t, axis=0) if len(t) > 1 else np.zeros_like(q)
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    dx, dy, dz, dw = dq[:, 0], dq[:, 1], dq[:, 2], dq[:, 3]
    # vector part of (dq) * conj(q)
    wx = -dw * x + dx * w - dy * z + dz * y
    wy = -dw * y + dy * w - dz * x + dx * z
    wz = -dw * z + dz * w - dx * y + dy * x
    return 2.0 * np.stack([wx, wy, wz], axis=1)


def demo_streams(
    demo: SurgicalDemo, *, start_ns: int = DEFAULT_START_NS, seed: int = 0,
    with_velocity: bool = True,
) -> dict[str, TopicArrays]:
    """The contract streams of one simulated demo (poses 100 Hz, jaw 50 Hz, vision 30 Hz, each
    topic on its own clock offset and jitter; gestures at each label change)."""
    rng = np.random.default_rng(seed)
    t_src = np.asarray(demo.t_s, dtype=np.float64)
    if t_src.ndim != 1 or t_src.size == 0:
        raise ValueError(f"demo {demo.procedure_id}: t_s must be a non-empty 1-D array")
    t_end = float(t_src[-1])
    to_ns = lambda ts: start_ns + np.round(ts * 1e9).astype(np.int64)  # noqa: E731
    streams: dict[str, TopicArrays] = {}
    for arm, a in demo.arms.items():
        if arm not in ARMS:
            raise ValueError(f"demo {demo.procedure_id}: unknown arm {arm!r} (expected {ARMS})")
        pos = np.asarray(a["position"], dtype=np.float64)
        quat = np.asarray(a["orientation"], dtype=np.float64)

        ts = _topic_times(rng, t_end, MEASURED_CP.rate_hz)
        p = _interp(t_src, ts, pos)
        q = _interp(t_src, ts, quat)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        vals = dict(zip(POSITION_SUFFIXES, p.T, strict=True))
        vals.update(zip(("qx", "qy", "qz", "qw"), q.T, strict=True))
        streams[MEASURED_CP.topic(arm)] = TopicArrays(MEASURED_CP.topic(arm), to_ns(ts), vals)

        if with_velocity:
            ts = _topic_times(rng, t_end, MEASURED_CV.rate_hz)
            lin = np.gradient(pos, t_src, axis=0) if len(t_src) > 1 else np.zeros_like(pos)
            ang = _angular_velocity(t_src, quat)
            v = np.concatenate([_interp(t_src, ts, lin), _interp(t_src, ts, ang)], axis=1)
            vals = {f.suffix: v[:, j] for j, f in enumerate(MEASURED_CV.fields)}
            streams[MEASURED_CV.topic(arm)] = TopicArrays(MEASURED_CV.topic(arm), to_ns(ts), vals)

        ts = _topic_times(rng, t_end, JAW.rate_hz)
        jaw = _interp(t_src, ts, np.asarray(a["jaw"], dtype=np.float64))
        streams[JAW.topic(arm)] = TopicArrays(JAW.topic(arm), to_ns(ts), {"jaw": jaw})

        ts = _topic_times(rng, t_end, GRASP.rate_hz)
        # a boolean holds its last value: sample-and-hold, not interpolation
        idx = np.clip(np.searchsorted(t_src, ts, side="right") - 1, 0, len(t_src) - 1)
        grasp = np.asarray(a["grasp"]).astype(bool)[idx]
        streams[GRASP.topic(arm)] = TopicArrays(GRASP.topic(arm), to_ns(ts), {"grasp": grasp})

        ts = _topic_times(rng, t_end, PENETRATION.rate_hz)
        pen = _interp(t_src, ts, np.asarray(a["penetration"], dtype=np.float64))
        streams[PENETRATION.topic(arm)] = TopicArrays(
            PENETRATION.topic(arm), to_ns(ts), {"penetration": pen}
        )

    labels = np.asarray(demo.gesture, dtype=object)
    if labels.size:
        change = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
        streams[GESTURE.topic()] = TopicArrays(
            GESTURE.topic(), to_ns(t_src[change]),
            {GESTURE.fields[0].suffix: np.array([str(s) for s in labels[change]], dtype=object)},
        )
    return streams


def demo_metadata(demo: SurgicalDemo, start_ns: int = DEFAULT_START_NS) -> dict[str, str]:
    """The ``procedure`` metadata record of a simulated demo."""
    started = _dt.datetime.fromtimestamp(start_ns / 1e9, tz=_dt.UTC)
    return {
        "procedure_id": str(demo.procedure_id),
        "task": str(demo.task),
        "operator": str(demo.operator),
        "skill": str(demo.skill),
        "site": "simulation",
        "robot": "dVRK-sim",
        "started_at": started.isoformat().replace("+00:00", "Z"),
    }


def write_demo(
    path: str | os.PathLike[str],
    demo: SurgicalDemo,
    *,
    json_topics: Iterable[str] = frozenset(),
    start_ns: int = DEFAULT_START_NS,
    seed: int = 0,
    with_velocity: bool = True,
    compression: str = "zstd",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
    with_summary: bool = True,
) -> Path:
    """Write a simulated demo as a contract recording (see :func:`demo_streams`)."""
    streams = demo_streams(demo, start_ns=start_ns, seed=seed, with_velocity=with_velocity)
    json_topics = frozenset(json_topics) & set(streams)
    return write_recording(
        path, demo_metadata(demo, start_ns), streams, json_topics=json_topics,
        compression=compression, chunk_size=chunk_size, with_summary=with_summary,
    )


def example_streams(
    duration_s: float,
    *,
    arms: Iterable[str] = ("PSM1", "PSM2"),
    masters: Iterable[str] = (),
    start_ns: int = DEFAULT_START_NS,
    seed: int = 0,
    with_gestures: bool = True,
) -> dict[str, TopicArrays]:
    """Smooth synthetic contract streams of any length, without the simulator (tests and the
    benchmarks' hour-long files). Patient arms get all five topics at the contract rates,
    ``masters`` (MTML/MTMR) only ``measured_cp``; every topic has its own clock."""
    rng = np.random.default_rng(seed)
    to_ns = lambda ts: start_ns + np.round(ts * 1e9).astype(np.int64)  # noqa: E731
    streams: dict[str, TopicArrays] = {}

    def pose(arm: str) -> None:
        ts = _topic_times(rng, duration_s, MEASURED_CP.rate_hz)
        ph = rng.uniform(0, 2 * np.pi, 7)
        p = [0.05 * np.sin(0.3 * (j + 1) * ts + ph[j]) for j in range(3)]
        q = np.stack([np.sin(0.1 * ts + ph[3 + j]) for j in range(4)], axis=1)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        vals = dict(zip(POSITION_SUFFIXES, p, strict=True))
        vals.update(zip(("qx", "qy", "qz", "qw"), q.T, strict=True))
        streams[MEASURED_CP.topic(arm)] = TopicArrays(MEASURED_CP.topic(arm), to_ns(ts), vals)

    for arm in arms:
        pose(arm)
        ts = _topic_times(rng, duration_s, MEASURED_CV.rate_hz)
        vals = {f.suffix: 0.01 * np.cos(0.2 * (j + 1) * ts) for j, f in
                enumerate(MEASURED_CV.fields)}
        streams[MEASURED_CV.topic(arm)] = TopicArrays(MEASURED_CV.topic(arm), to_ns(ts), vals)
        ts = _topic_times(rng, duration_s, JAW.rate_hz)
        streams[JAW.topic(arm)] = TopicArrays(
            JAW.topic(arm), to_ns(ts), {"jaw": 0.5 + 0.4 * np.sin(0.5 * ts)}
        )
        ts = _topic_times(rng, duration_s, GRASP.rate_hz)
        streams[GRASP.topic(arm)] = TopicArrays(
            GRASP.topic(arm), to_ns(ts), {"grasp": np.sin(0.5 * ts) < 0}
        )
        ts = _topic_times(rng, duration_s, PENETRATION.rate_hz)
        streams[PENETRATION.topic(arm)] = TopicArrays(
            PENETRATION.topic(arm), to_ns(ts),
            {"penetration": np.clip(0.004 * np.sin(0.25 * ts), 0, None)},
        )
    for arm in masters:
        pose(arm)
    if with_gestures:
        ts = np.arange(0.0, duration_s, 7.0)
        labels = np.array([f"G{1 + i % 11}" for i in range(ts.size)], dtype=object)
        streams[GESTURE.topic()] = TopicArrays(GESTURE.topic(), to_ns(ts), {"gesture": labels})
    return streams
