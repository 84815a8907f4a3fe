"""Bulk CDR (ROS 2 serialisation) for the fixed-layout contract messages, with numpy.

Encoding (writer side): one call turns whole arrays into one contiguous buffer of equal-size
payloads (``EncodedBatch``), byte-identical to what ``mcap_ros2`` / rclpy serialise.

Decoding (reader side): the payloads of one channel inside one decompressed chunk are given as
``(starts, lengths)`` into the chunk buffer; every field offset is computed with vectorised
arithmetic and gathered with fancy indexing, so no Python object is made per message. Each
decoder returns the values and an ``ok`` mask: rows it could not prove well-formed (big-endian,
parameter-list CDR, multi-joint JointState, odd lengths) are left to the general decoder
(``mcap_ros2``) by the reader.

CDR layout reminder: a 4-byte encapsulation header (``00 01 00 00`` = plain CDR little endian),
then the body; primitives are aligned to their size *relative to the body start*; a string is a
uint32 length (including the NUL) followed by its bytes and the NUL.

Decoder precondition: every payload in ``buf`` is preceded by at least 31 bytes (its MCAP
message record header), so rows the decoder refuses can safely read from offset 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.topics import GESTURE, GRASP, JAW, MEASURED_CP, MEASURED_CV, PENETRATION

CDR_LE_HEADER = b"\x00\x01\x00\x00"
_HDR = 4  # encapsulation header bytes


def _align(n: int | np.ndarray, a: int) -> int | np.ndarray:
    return (n + (a - 1)) // a * a


@dataclass
class EncodedBatch:
    """``n`` payloads of ``size`` bytes each, back to back in ``buffer``."""

    buffer: bytes
    size: int
    n: int

    def payload(self, i: int) -> memoryview:
        return memoryview(self.buffer)[i * self.size:(i + 1) * self.size]

    def payloads(self) -> list[bytes]:
        s = self.size
        b = self.buffer
        return [b[i * s:(i + 1) * s] for i in range(self.n)]


def _stamp_parts(log_time_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(log_time_ns, dtype=np.int64)
    sec = t // 1_000_000_000
    if t.size and (sec.min() < -(2**31) or sec.max() >= 2**31):
        raise ValueError("log_time does not fit a builtin_interfaces/Time (int32 seconds)")
    return sec.astype("<i4"), (t - sec * 1_000_000_000).astype("<u4")


def _header_prefix(frame_id: str) -> tuple[bytes, int]:
    """Bytes of the string part of std_msgs/Header and the body offset after it."""
    fb = frame_id.encode() + b"\x00"
    return len(fb).to_bytes(4, "little") + fb, 8 + 4 + len(fb)


def _encode_stamped_floats(
    log_time_ns: np.ndarray, frame_id: str, cols: Sequence[np.ndarray], extra_align: int = 8,
) -> EncodedBatch:
    """Header + k float64 fields: PoseStamped (k=7) and TwistStamped (k=6)."""
    n = len(log_time_ns)
    sec, nsec = _stamp_parts(log_time_ns)
    strpart, body_end = _header_prefix(frame_id)
    foff = _HDR + int(_align(body_end, extra_align))
    k = len(cols)
    size = foff + 8 * k
    out = np.zeros((n, size), dtype=np.uint8)
    out[:, 0:4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    out[:, 4:8] = sec.reshape(n, 1).view(np.uint8)
    out[:, 8:12] = nsec.reshape(n, 1).view(np.uint8)
    out[:, 12:12 + len(strpart)] = np.frombuffer(strpart, dtype=np.uint8)
    vals = np.empty((n, k), dtype="<f8")
    for j, c in enumerate(cols):
        vals[:, j] = np.asarray(c, dtype=np.float64)
    out[:, foff:] = vals.view(np.uint8)
    return EncodedBatch(out.tobytes(), size, n)


def encode_pose_stamped(
    log_time_ns: np.ndarray, values: dict[str, np.ndarray], frame_id: str = "",
) -> EncodedBatch:
    """geometry_msgs/msg/PoseStamped, fields by ``MEASURED_CP`` suffix."""
    return _encode_stamped_floats(
        log_time_ns, frame_id, [values[f.suffix] for f in MEASURED_CP.fields]
    )


def encode_twist_stamped(
    log_time_ns: np.ndarray, values: dict[str, np.ndarray], frame_id: str = "",
) -> EncodedBatch:
    """geometry_msgs/msg/TwistStamped, fields by ``MEASURED_CV`` suffix."""
    return _encode_stamped_floats(
        log_time_ns, frame_id, [values[f.suffix] for f in MEASURED_CV.fields]
    )


def encode_joint_state1(
    log_time_ns: np.ndarray, values: dict[str, np.ndarray], frame_id: str = "",
    joint_name: str = "jaw",
) -> EncodedBatch:
    """sensor_msgs/msg/JointState with one joint: name=[joint_name], position=[jaw], no
    velocity or effort (the layout the fast decoder reads)."""
    n = len(log_time_ns)
    sec, nsec = _stamp_parts(log_time_ns)
    strpart, o = _header_prefix(frame_id)
    head = bytearray(strpart)
    pad = int(_align(o, 4)) - o
    head += b"\x00" * pad
    o += pad
    nb = joint_name.encode() + b"\x00"
    head += (1).to_bytes(4, "little") + len(nb).to_bytes(4, "little") + nb
    o += 8 + len(nb)
    pad = int(_align(o, 4)) - o
    head += b"\x00" * pad + (1).to_bytes(4, "little")
    o += pad + 4
    pad = int(_align(o, 8)) - o
    head += b"\x00" * pad
    o += pad
    foff = _HDR + o
    size = foff + 8 + 8  # position[0], then velocity and effort counts (0)
    out = np.zeros((n, size), dtype=np.uint8)
    out[:, 0:4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    out[:, 4:8] = sec.reshape(n, 1).view(np.uint8)
    out[:, 8:12] = nsec.reshape(n, 1).view(np.uint8)
    out[:, 12:12 + len(head)] = np.frombuffer(bytes(head), dtype=np.uint8)
    jaw = np.asarray(values[JAW.fields[0].suffix], dtype="<f8").reshape(n, 1)
    out[:, foff:foff + 8] = jaw.view(np.uint8)
    return EncodedBatch(out.tobytes(), size, n)


def encode_bool(log_time_ns: np.ndarray, values: dict[str, np.ndarray]) -> EncodedBatch:
    """std_msgs/msg/Bool."""
    v = np.asarray(values[GRASP.fields[0].suffix]).astype(bool)
    out = np.zeros((len(v), 5), dtype=np.uint8)
    out[:, 0:4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    out[:, 4] = v
    return EncodedBatch(out.tobytes(), 5, len(v))


def encode_float64(log_time_ns: np.ndarray, values: dict[str, np.ndarray]) -> EncodedBatch:
    """std_msgs/msg/Float64."""
    v = np.asarray(values[PENETRATION.fields[0].suffix], dtype="<f8").reshape(-1, 1)
    out = np.zeros((len(v), 12), dtype=np.uint8)
    out[:, 0:4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    out[:, 4:12] = v.view(np.uint8)
    return EncodedBatch(out.tobytes(), 12, len(v))


def encode_string(text: str) -> bytes:
    """std_msgs/msg/String (one message; annotations are rare events)."""
    b = text.encode() + b"\x00"
    return CDR_LE_HEADER + len(b).to_bytes(4, "little") + b


# --------------------------------------------------------------------------- decoding


def _gather(buf: np.ndarray, off: np.ndarray, width: int) -> np.ndarray:
    """(n, width) bytes starting at each offset (offsets already bounds-checked)."""
    return buf[off[:, None] + np.arange(width)]


def _u4(buf: np.ndarray, off: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(_gather(buf, off, 4)).view("<u4").ravel().astype(np.int64)


def _f8(buf: np.ndarray, off: np.ndarray, k: int) -> np.ndarray:
    return np.ascontiguousarray(_gather(buf, off, 8 * k)).view("<f8").reshape(-1, k)


def _le_plain(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray, need: int) -> np.ndarray:
    ok = lengths >= need
    s = np.where(ok, starts, 0)
    return ok & (buf[s] == 0) & (buf[s + 1] == 1)


def _checked(ok: np.ndarray, starts: np.ndarray, off: np.ndarray, ends: np.ndarray,
             width: int) -> tuple[np.ndarray, np.ndarray]:
    """Mark rows whose read [off, off+width) leaves the payload; park their offset safely."""
    ok = ok & (off >= starts) & (off + width <= ends)
    return ok, np.where(ok, off, starts)


def _decode_stamped_floats(
    buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray, k: int,
) -> tuple[np.ndarray, np.ndarray]:
    ends = starts + lengths
    ok = _le_plain(buf, starts, lengths, _HDR + 12 + 8 * k)
    s = np.where(ok, starts, 0)
    slen = _u4(buf, s + _HDR + 8)
    foff = s + _HDR + _align(12 + slen, 8)
    # trailing bytes beyond the floats are allowed only as alignment padding (< 8)
    ok = ok & (foff + 8 * k <= ends) & (ends - (foff + 8 * k) < 8)
    ok, foff = _checked(ok, s, foff, ends, 8 * k)
    return _f8(buf, foff, k), ok


def decode_pose_stamped(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray
                        ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    vals, ok = _decode_stamped_floats(buf, starts, lengths, len(MEASURED_CP.fields))
    return {f.suffix: vals[:, j].copy() for j, f in enumerate(MEASURED_CP.fields)}, ok


def decode_twist_stamped(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray
                         ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    vals, ok = _decode_stamped_floats(buf, starts, lengths, len(MEASURED_CV.fields))
    return {f.suffix: vals[:, j].copy() for j, f in enumerate(MEASURED_CV.fields)}, ok


def decode_joint_state1(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray
                        ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """position[0] of single-joint JointState messages; every length field is walked and
    bounds-checked so a malformed message is never read as a value."""
    ends = starts + lengths
    ok = _le_plain(buf, starts, lengths, _HDR + 12 + 4 * 5)
    b = np.where(ok, starts, 0) + _HDR  # body start
    o = b + 12 + _u4(buf, b + 8)  # after frame_id
    o = b + _align(o - b, 4)
    ok, o = _checked(ok, b, o, ends, 8)
    n_names = _u4(buf, o)
    ok = ok & (n_names == 1)
    o = o + 8 + _u4(buf, o + 4)  # skip the single name string
    o = b + _align(o - b, 4)
    ok, o = _checked(ok, b, o, ends, 4)
    n_pos = _u4(buf, o)
    ok = ok & (n_pos == 1)
    o = b + _align(o + 4 - b, 8)
    ok, o = _checked(ok, b, o, ends, 8)
    pos_off = o
    o = o + 8
    for _ in range(2):  # velocity[], effort[]
        o = b + _align(o - b, 4)
        ok, o = _checked(ok, b, o, ends, 4)
        cnt = _u4(buf, o)
        o = o + 4
        o = np.where(cnt > 0, b + _align(o - b, 8), o) + 8 * np.minimum(cnt, 2**31)
    ok = ok & (o <= ends) & (ends - o < 8)
    # refused rows read offset 0, always inside the buffer (their payload may be tiny)
    jaw = _f8(buf, np.where(ok, pos_off, 0), 1)[:, 0].copy()
    return {JAW.fields[0].suffix: jaw}, ok


def decode_bool(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray
                ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    ok = _le_plain(buf, starts, lengths, _HDR + 1) & (lengths < _HDR + 1 + 8)
    v = buf[np.where(ok, starts + _HDR, 0)] != 0
    return {GRASP.fields[0].suffix: v}, ok


def decode_float64(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray
                   ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    ok = _le_plain(buf, starts, lengths, _HDR + 8) & (lengths < _HDR + 8 + 8)
    v = _f8(buf, np.where(ok, starts + _HDR, 0), 1)[:, 0].copy()
    return {PENETRATION.fields[0].suffix: v}, ok


def decode_string(buf: np.ndarray, starts: np.ndarray, lengths: np.ndarray
                  ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """std_msgs/msg/String, per message (annotations are a handful per file)."""
    n = len(starts)
    out = np.empty(n, dtype=object)
    ok = _le_plain(buf, starts, lengths, _HDR + 4)
    raw = buf.data
    for i in range(n):
        out[i] = ""
        if not ok[i]:
            continue
        s, ln = int(starts[i]), int(lengths[i])
        slen = int.from_bytes(raw[s + 4:s + 8], "little")
        if slen < 1 or 8 + slen > ln or ln - (8 + slen) >= 4:
            ok[i] = False
            continue
        try:
            out[i] = bytes(raw[s + 8:s + 8 + slen - 1]).decode()
        except UnicodeDecodeError:
            ok[i] = False
    return {GESTURE.fields[0].suffix: out}, ok


FAST_ENCODERS = {
    MEASURED_CP.ros_type: encode_pose_stamped,
    MEASURED_CV.ros_type: encode_twist_stamped,
    JAW.ros_type: encode_joint_state1,
}

FAST_DECODERS = {
    MEASURED_CP.ros_type: decode_pose_stamped,
    MEASURED_CV.ros_type: decode_twist_stamped,
    JAW.ros_type: decode_joint_state1,
    GRASP.ros_type: decode_bool,
    PENETRATION.ros_type: decode_float64,
    GESTURE.ros_type: decode_string,
}
