"""Read one contract MCAP recording into per-topic numpy arrays, fast and defensively.

One linear pass over the file, record by record, in file order (the lean path: at most one
chunk is held decompressed at a time, and the file's sha256 is computed from the same bytes).
A sound summary (footer, magic and summary CRC check) is used but never required: its chunk
index repairs a damaged chunk header or says where to resume after a damaged record, its
statistics size the output arrays up front and count the messages lost to damage. Files
without a summary, truncated files and files with a damaged summary read the same way.

Inside a chunk, message records are located with a tight loop and their channel ids, log times
and payload offsets gathered with numpy; the contract's fixed-layout CDR messages are then
decoded in bulk by :mod:`ingest.cdr`. Anything the bulk decoder cannot prove well-formed
(big-endian, multi-joint JointState, other layouts) goes through ``mcap_ros2``'s general
decoder (a fresh ``DecoderFactory`` per file: a shared one caches by schema id and mis-decodes
across files). JSON channels are decoded with :mod:`json`.

Damage is handled per record: chunk CRCs are checked, decompression is bounded by the chunk's
declared size (a compression bomb or a lying header is caught, never allocated), record lengths
are checked against the bytes left in the file and against ``max_record_bytes``. A damaged
chunk is skipped and reported; a truncated file keeps everything before the cut.
"""

from __future__ import annotations

import bisect
import hashlib
import json
import os
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import orjson
import zstandard
from mcap.exceptions import McapError
from mcap.records import Schema as McapSchema
from mcap_ros2._vendor.rosidl_adapter.parser import InvalidSpecification, InvalidValue
from mcap_ros2.decoder import DecoderFactory

from ingest.cdr import FAST_DECODERS
from ingest.inflate import inflate, whole_records_end
from ingest.types import RecordingData, RecordingRejected, TopicArrays
from schemas.topics import (
    CDR_ENCODING,
    GESTURE,
    GRASP,
    JSON_ENCODING,
    MEASURED_CP,
    PROCEDURE_METADATA_NAME,
    ROS2MSG_SCHEMA_ENCODING,
    TopicSpec,
    parse_topic,
)

MAGIC = b"\x89MCAP0\r\n"
DEFAULT_MAX_CHUNK_BYTES = 256 * 1024 * 1024
DEFAULT_MAX_RECORD_BYTES = 512 * 1024 * 1024
_LOOSE_BATCH_BYTES = 4 * 1024 * 1024  # messages outside chunks are decoded in batches this big

# opcodes (MCAP spec)
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
OP_CHUNK, OP_STATISTICS, OP_METADATA = 0x06, 0x0B, 0x0C
_OPNAMES = {
    0x01: "Header", 0x02: "Footer", 0x03: "Schema", 0x04: "Channel", 0x05: "Message",
    0x06: "Chunk", 0x07: "MessageIndex", 0x08: "ChunkIndex", 0x09: "Attachment",
    0x0A: "AttachmentIndex", 0x0B: "Statistics", 0x0C: "Metadata", 0x0D: "MetadataIndex",
    0x0E: "SummaryOffset", 0x0F: "DataEnd",
}

_NEEDED = frozenset({OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK,
                     OP_METADATA, OP_STATISTICS})
_REC_HDR = struct.Struct("<BQ")
_CHUNK_HDR = struct.Struct("<QQQI")

# Damage surfaces as these; anything else is a bug and propagates.
_DAMAGE_ERRORS = (
    struct.error, McapError, ValueError, KeyError, IndexError, zstandard.ZstdError,
    UnicodeDecodeError, OverflowError,
)
# A message definition mcap_ros2 cannot turn into a decoder (a name that is not a ROS name,
# a malformed field or constant, wstring, a type that contains itself): the channel's messages
# that need that decoder are dropped and the file says which schema (never an uncaught error).
_SCHEMA_ERRORS = (
    *_DAMAGE_ERRORS, InvalidSpecification, InvalidValue, TypeError, NotImplementedError,
    RecursionError,
)
# ... and what decoding one message payload can raise (with such a schema, or JSON nested
# deeper than the parser's recursion limit): that message is dropped and counted.
_MESSAGE_ERRORS = (
    *_DAMAGE_ERRORS, TypeError, AttributeError, json.JSONDecodeError, NotImplementedError,
    RecursionError,
)


class _Damage(ValueError):
    """A record that cannot be parsed (the reader's own framing/bounds checks)."""


class _Cursor:
    """Strict little-endian reads over one record body: reading past the end is damage."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: bytes | memoryview, pos: int = 0, end: int | None = None):
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise _Damage(f"field of {n} bytes runs past the record end")
        out = bytes(self.buf[self.pos:self.pos + n])
        self.pos += n
        return out

    def u2(self) -> int:
        return int.from_bytes(self.take(2), "little")

    def u4(self) -> int:
        return int.from_bytes(self.take(4), "little")

    def u8(self) -> int:
        return int.from_bytes(self.take(8), "little")

    def string(self) -> str:
        return self.take(self.u4()).decode("utf-8")

    def string_map(self) -> dict[str, str]:
        n = self.u4()
        stop = self.pos + n
        if stop > self.end:
            raise _Damage("map runs past the record end")
        out: dict[str, str] = {}
        while self.pos < stop:
            k = self.string()
            out[k] = self.string()
        if self.pos != stop:
            raise _Damage("map length does not match its entries")
        return out


@dataclass
class ChannelInfo:
    """One channel as declared in the file."""

    id: int
    topic: str
    message_encoding: str
    schema_id: int
    schema_name: str = ""
    schema_encoding: str = ""
    # how its messages are decoded: fast | general | json | ignore
    mode: str = "ignore"
    note: str = ""


@dataclass
class RecordingScan:
    """Everything one pass over a file recovered, before any accept/reject decision."""

    source_uri: str
    sha256: str
    size: int
    profile: str = ""
    library: str = ""
    metadata: dict[str, str] = field(default_factory=dict)  # the `procedure` record
    metadata_names: list[str] = field(default_factory=list)
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    message_counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages read
    # ... from the prefix of a chunk the file was cut inside (not in message_counts: those
    # come from whole records, as any MCAP reader would count them)
    partial_counts: dict[int, int] = field(default_factory=dict)
    topics: dict[str, TopicArrays] = field(default_factory=dict)
    n_messages: int = 0  # contract-topic messages decoded
    n_fast: int = 0  # ... of which by the bulk decoder
    n_general: int = 0  # ... by mcap_ros2's decoder
    n_json: int = 0
    n_undecodable: int = 0  # contract messages dropped: no decoder could read them
    n_chunks: int = 0
    footer: bool = False
    truncated: bool = False
    too_large: bool = False
    damage: list[str] = field(default_factory=list)  # what was lost: makes it "salvaged"
    notes: list[str] = field(default_factory=list)  # contract channels ignored, and why
    bad_schemas: dict[str, str] = field(default_factory=dict)  # topic -> unusable schema name
    damaged_chunks: int = 0
    expected_messages: int | None = None  # from the Statistics record, if present
    expected_counts: dict[int, int] = field(default_factory=dict)

    @property
    def n_read(self) -> int:
        """Messages of every channel read (contract or not)."""
        return sum(self.message_counts.values())

    @property
    def topic_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for cid, n in self.message_counts.items():
            ch = self.channels.get(cid)
            key = ch.topic if ch else f"<undeclared channel {cid}>"
            out[key] = out.get(key, 0) + n
        return out


class _HashingReader:
    """File reads that feed sha256 on the way (the file is read exactly once)."""

    def __init__(self, fh: IO[bytes]):
        self.fh = fh
        self.h = hashlib.sha256()
        self.pos = 0

    def read(self, n: int) -> bytes:
        data = self.fh.read(n)
        self.h.update(data)
        self.pos += len(data)
        return data

    def skip(self, n: int) -> None:
        while n > 0:
            got = self.read(min(n, 1 << 20))
            if not got:
                return
            n -= len(got)

    def hexdigest(self) -> str:
        self.skip(1 << 62)
        return self.h.hexdigest()


def _type_name(name: str) -> str:
    """``pkg/msg/Type`` and ROS 1 style ``pkg/Type`` name the same message."""
    return name.replace("/msg/", "/")


def _json_loads(payload: memoryview) -> Any:
    """One JSON message: orjson (5x faster than json here), or the standard library for what
    orjson refuses but Python writers emit (``NaN``/``Infinity`` for missing numbers)."""
    try:
        return orjson.loads(payload)
    except orjson.JSONDecodeError:
        return json.loads(bytes(payload))


def _path_parts(path: str) -> list[tuple[str, int | None]]:
    out: list[tuple[str, int | None]] = []
    for part in path.split("."):
        if part.endswith("]"):
            name, idx = part[:-1].split("[")
            out.append((name, int(idx)))
        else:
            out.append((part, None))
    return out


def _extract(obj: Any, parts: list[tuple[str, int | None]], from_dict: bool) -> Any:
    for name, idx in parts:
        obj = obj[name] if from_dict else getattr(obj, name)
        if idx is not None:
            obj = obj[idx]
    return obj


class _TopicAcc:
    """Per-topic arrays filled chunk by chunk into preallocated buffers.

    The capacity comes from the summary's statistics when the file has them (exact, no
    regrowth), else it doubles as needed. Few large buffers rather than one small array per
    chunk: freed small arrays stay in the heap and would double the process's peak RSS.
    """

    def __init__(self, topic: str, spec: TopicSpec, capacity: int = 0):
        self.topic = topic
        self.spec = spec
        self.n = 0
        cap = max(int(capacity), 0)
        self.t = np.empty(cap, np.int64)
        self.v = {f.suffix: np.empty(cap, _dtype(spec)) for f in spec.fields}

    def _grow(self, need: int) -> None:
        cap = max(need, 2 * len(self.t), 1024)
        for name in ("t", *self.v):
            old = self.t if name == "t" else self.v[name]
            new = np.empty(cap, old.dtype)
            new[:self.n] = old[:self.n]
            if name == "t":
                self.t = new
            else:
                self.v[name] = new

    def add(self, t: np.ndarray, vals: dict[str, np.ndarray]) -> None:
        k = len(t)
        if k == 0:
            return
        if self.n + k > len(self.t):
            self._grow(self.n + k)
        self.t[self.n:self.n + k] = t
        for name, arr in self.v.items():
            arr[self.n:self.n + k] = vals[name]
        self.n += k

    def result(self) -> TopicArrays:
        """Trim to the samples read, field by field (one spare field at a time)."""
        n = self.n

        def trim(a: np.ndarray) -> np.ndarray:
            return a if len(a) == n else a[:n].copy()

        t = trim(self.t)
        self.t = t
        vals = {}
        for name in list(self.v):
            vals[name] = trim(self.v.pop(name))
        return TopicArrays(self.topic, t, vals)


def _dtype(spec: TopicSpec) -> Any:
    if spec is GRASP:
        return bool
    if spec is GESTURE:
        return object
    return np.float64


class _Scanner:
    def __init__(self, source: str, size: int, *, decoder: str, max_chunk_bytes: int,
                 max_record_bytes: int):
        self.scan = RecordingScan(source_uri=source, sha256="", size=size)
        self.decoder = decoder
        self.max_chunk_bytes = max_chunk_bytes
        self.max_record_bytes = max_record_bytes
        self.schemas: dict[int, McapSchema] = {}
        self.accs: dict[str, _TopicAcc] = {}
        self.chan_spec: dict[int, tuple[TopicSpec, str | None]] = {}
        self.fast: dict[int, Callable] = {}
        self.general: dict[int, Callable | None] = {}
        self.factory = DecoderFactory()  # fresh per file, on purpose
        self.decode_errors: dict[int, BaseException] = {}  # channel id -> first message error
        self.loose = bytearray()
        self.chunk_index = 0
        self.index: dict[int, int] = {}  # chunk offset -> record length, from the summary
        self.expected_counts: dict[int, int] = {}  # channel id -> messages, from the summary
        self._offsets: list[int] = []
        self.summary_ok = True
        self.footer_ok = False  # the file ends with a footer record and the magic

    def use_summary(self, fh: IO[bytes]) -> None:
        """Load the chunk index from a sound summary (footer, magic and summary CRC check),
        so a damaged record header does not end the pass: the index says where the next chunk
        starts. A missing or damaged summary just means no index."""
        size = self.scan.size
        tail_len = 9 + 20 + len(MAGIC)
        if size < len(MAGIC) + tail_len:
            return
        fh.seek(size - tail_len)
        tail = fh.read(tail_len)
        fh.seek(0)
        if tail[-8:] != MAGIC or tail[0] != OP_FOOTER or _REC_HDR.unpack_from(tail)[1] != 20:
            return
        self.footer_ok = True
        start, _offsets_start, crc = struct.unpack_from("<QQI", tail, 9)
        end = size - tail_len
        if not (len(MAGIC) < start < end) or end - start > self.max_record_bytes:
            return
        fh.seek(start)
        section = fh.read(end - start)
        fh.seek(0)
        if crc != 0 and zlib.crc32(tail[:9 + 16], zlib.crc32(section)) != crc:
            self.summary_ok = False
            self.scan.notes.append("summary CRC mismatch: summary and statistics not used")
            return
        pos, out = 0, {}
        try:
            while pos + 9 <= len(section):
                op, length = _REC_HDR.unpack_from(section, pos)
                if op == 0x08:  # ChunkIndex: start, end time, then offset and length
                    off, ln = struct.unpack_from("<QQ", section, pos + 9 + 16)
                    if len(MAGIC) <= off < start and 9 < ln <= start - off:
                        out[off] = ln
                elif op == OP_STATISTICS:
                    counts = self._statistics(_Cursor(section, pos + 9, pos + 9 + length))[1]
                    # only a capacity hint, and only if the file could hold that many
                    # messages (31 bytes is the smallest message record)
                    if sum(counts.values()) <= size // 31:
                        self.expected_counts = counts
                pos += 9 + length
        except (struct.error, _Damage):
            return
        self.index = out
        self._offsets = sorted(out)

    def _next_chunk(self, at: int) -> int | None:
        i = bisect.bisect_right(self._offsets, at)
        return self._offsets[i] if i < len(self._offsets) else None

    # ------------------------------------------------------------------ top level
    def run(self, fh: IO[bytes]) -> RecordingScan:
        scan = self.scan
        rd = _HashingReader(fh)
        rd.read(len(MAGIC))  # checked by the caller
        try:
            self._records(rd)
        finally:
            scan.sha256 = rd.hexdigest()
        self._flush_loose()
        for topic in list(self.accs):
            scan.topics[topic] = self.accs.pop(topic).result()
        self._account_losses()
        return scan

    def _records(self, rd: _HashingReader) -> None:
        scan = self.scan
        size = scan.size
        while True:
            at = rd.pos
            hdr = rd.read(9)
            if len(hdr) < 9:
                scan.truncated = True
                scan.damage.append(
                    f"truncated at byte {at} of {size} (no footer; "
                    f"{scan.n_read + self._loose_count()} messages before the cut)"
                )
                return
            op, length = _REC_HDR.unpack(hdr)
            left = size - rd.pos
            name = _OPNAMES.get(op, f"opcode 0x{op:02x}")
            if at == len(MAGIC) and op != OP_HEADER:
                # the spec puts the Header first; anything else is garbage after a magic
                scan.damage.append(f"first record is {name}, not a Header")
            known = self.index.get(at)
            if known is not None and (op != OP_CHUNK or length != known - 9) and known - 9 <= left:
                # the summary's chunk index knows this chunk: its length beats a damaged prefix
                scan.damage.append(
                    f"{name} record at byte {at} (length {length}) is a Chunk of "
                    f"{known} bytes per the summary's chunk index: header repaired"
                )
                op, length, name = OP_CHUNK, known - 9, "Chunk"
            if length > left and self.index:
                nxt = self._next_chunk(at)
                scan.damage.append(
                    f"{name} record at byte {at} claims {length} bytes, {left} left: damaged; "
                    + (f"resumed at the chunk at byte {nxt} (summary's chunk index)"
                       if nxt is not None else "nothing readable after it")
                )
                if nxt is None:
                    return
                rd.skip(nxt - rd.pos)
                continue
            if length > left and self.footer_ok:
                # a whole file (footer and magic at the end) without a usable chunk index
                scan.damage.append(
                    f"{name} record at byte {at} claims {length} bytes, {left} left: damaged "
                    f"(the file ends with a footer, so it is not a truncation); messages "
                    f"after byte {at} lost"
                )
                return
            if length > left:
                scan.truncated = True
                kept = self._cut_chunk(rd, left, at) if op == OP_CHUNK else ""
                scan.damage.append(
                    f"truncated at byte {size}: {name} record at byte {at} claims {length} "
                    f"bytes, {left} left ({kept or f'messages after byte {at} lost'})"
                )
                return
            if op not in _NEEDED:
                # indexes, attachments (a video can be gigabytes), unknown records: hashed
                # on the way past, never held
                rd.skip(length)
                continue
            if length > self.max_record_bytes:
                rd.skip(length)
                scan.too_large = True
                if op == OP_CHUNK:
                    scan.damaged_chunks += 1
                    self.chunk_index += 1
                scan.damage.append(
                    f"{name} record at byte {at} is {length} bytes, over the "
                    f"{self.max_record_bytes}-byte limit: skipped"
                )
                continue
            body = rd.read(length)
            if op == OP_FOOTER:
                scan.footer = True
                tail = rd.read(len(MAGIC))
                if tail != MAGIC:
                    scan.truncated = True
                    scan.damage.append(f"trailing magic missing or damaged after byte {rd.pos}")
                return
            try:
                self._top_record(op, body, at)
            except _DAMAGE_ERRORS as e:
                scan.damage.append(f"{name} record at byte {at} unreadable: {e}")

    def _top_record(self, op: int, body: bytes, at: int) -> None:
        if op == OP_MESSAGE:
            self.loose += _REC_HDR.pack(op, len(body)) + body
            if len(self.loose) >= _LOOSE_BATCH_BYTES:
                self._flush_loose()
            return
        if op == OP_CHUNK:
            self._flush_loose()
            self._chunk(body, at)
            return
        c = _Cursor(body)
        if op == OP_HEADER:
            self.scan.profile = c.string()
            self.scan.library = c.string()
        elif op == OP_SCHEMA:
            self._schema(c)
        elif op == OP_CHANNEL:
            self._channel(c)
        elif op == OP_METADATA:
            name = c.string()
            data = c.string_map()
            self.scan.metadata_names.append(name)
            if name == PROCEDURE_METADATA_NAME:
                self.scan.metadata.update(data)
        elif op == OP_STATISTICS:
            self.scan.expected_messages, self.scan.expected_counts = self._statistics(c)
        # everything else (indexes, attachments, data end, unknown opcodes) is not needed

    @staticmethod
    def _statistics(c: _Cursor) -> tuple[int, dict[int, int]]:
        msgs = c.u8()
        c.take(2 + 4 + 4 + 4 + 4 + 8 + 8)
        n = c.u4()
        if n % 10:
            raise _Damage("channel message counts not a multiple of 10 bytes")
        counts = {}
        for _ in range(n // 10):
            cid = c.u2()
            counts[cid] = c.u8()
        return msgs, counts

    # ------------------------------------------------------------------ schemas/channels
    def _schema(self, c: _Cursor) -> None:
        sid = c.u2()
        name = c.string()
        enc = c.string()
        data = c.take(c.u4())
        if sid == 0:
            raise _Damage("schema id 0 is reserved")
        # the summary repeats schemas; the first definition wins
        self.schemas.setdefault(sid, McapSchema(id=sid, name=name, encoding=enc, data=data))

    def _channel(self, c: _Cursor) -> None:
        cid = c.u2()
        sid = c.u2()
        topic = c.string()
        enc = c.string()
        c.string_map()
        if cid in self.scan.channels:
            return
        ch = ChannelInfo(cid, topic, enc, sid)
        self.scan.channels[cid] = ch
        schema = self.schemas.get(sid) if sid else None
        if schema is not None:
            ch.schema_name, ch.schema_encoding = schema.name, schema.encoding
        parsed = parse_topic(topic)
        if parsed is None:
            return
        spec, arm = parsed
        if enc == JSON_ENCODING:
            ch.mode = "json"
        elif enc == CDR_ENCODING:
            if sid and schema is None:
                ch.note = f"{topic}: channel refers to schema {sid}, never defined"
            elif schema is None:
                ch.note = f"{topic}: cdr channel without a schema"
            elif schema.encoding != ROS2MSG_SCHEMA_ENCODING:
                ch.note = f"{topic}: cdr channel with {schema.encoding!r} schema"
            elif _type_name(schema.name) != _type_name(spec.ros_type):
                ch.note = f"{topic}: type {schema.name!r}, the contract says {spec.ros_type!r}"
            elif self.decoder == "fast":
                ch.mode = "fast"
                self.fast[cid] = FAST_DECODERS[spec.ros_type]
            else:
                ch.mode = "general"
        else:
            ch.note = f"{topic}: unsupported message encoding {enc!r}"
        if ch.note:
            self.scan.notes.append(f"ignored {ch.note}")
        if ch.mode != "ignore":
            self.chan_spec[cid] = (spec, arm)
            if topic not in self.accs:
                self.accs[topic] = _TopicAcc(topic, spec, self.expected_counts.get(cid, 0))

    # ------------------------------------------------------------------ chunks
    def _chunk(self, body: bytes, at: int) -> None:
        self.chunk_index += 1
        self.scan.n_chunks += 1
        k = self.chunk_index
        try:
            data = self._decompress(body)
            self._records_in(data)
        except _DAMAGE_ERRORS as e:
            self.scan.damaged_chunks += 1
            self.scan.damage.append(f"chunk #{k} at byte {at} skipped: {e}")

    def _cut_chunk(self, rd: _HashingReader, left: int, at: int) -> str:
        """The messages of the chunk the file was cut inside: what its compressed prefix
        decompresses to, record by record up to the first incomplete one. Not CRC-checked
        (the CRC covers bytes that are gone). Returns words for the truncation note."""
        if left > self.max_record_bytes:
            return ""
        body = rd.read(left)
        try:
            _start, _end, usize, _crc = _CHUNK_HDR.unpack_from(body, 0)
            c = _Cursor(body, 28)
            comp = c.string()
            c.u8()
            if usize > self.max_chunk_bytes:
                return ""
            data = inflate(comp, memoryview(body)[c.pos:], usize, prefix=True)[:usize]
            end = whole_records_end(data)
            self._flush_loose()
            before = sum(self.scan.partial_counts.values())
            self._records_in(data[:end], self.scan.partial_counts)
        except _DAMAGE_ERRORS as e:
            return f"nothing recovered from the cut chunk ({e}); messages after byte {at} lost"
        k = sum(self.scan.partial_counts.values()) - before
        return (f"{k} messages recovered from the first {end} of the cut chunk's {usize} "
                "uncompressed bytes, not CRC-checked; the rest lost")

    def _decompress(self, body: bytes) -> bytes:
        _start, _end, usize, crc = _CHUNK_HDR.unpack_from(body, 0)
        c = _Cursor(body, 28)
        comp = c.string()
        rlen = c.u8()
        if c.pos + rlen != len(body):
            raise _Damage(f"records length {rlen} does not match the chunk record")
        raw = memoryview(body)[c.pos:]
        if usize > self.max_chunk_bytes:
            self.scan.too_large = True
            raise _Damage(
                f"declares {usize} uncompressed bytes, over the {self.max_chunk_bytes}-byte limit"
            )
        data = inflate(comp, raw, usize)
        if len(data) != usize:
            raise _Damage(f"decompressed to {len(data)} bytes, header says {usize}")
        if crc != 0:
            actual = zlib.crc32(data)
            if actual != crc:
                raise _Damage(f"crc mismatch (expected {crc:08x}, computed {actual:08x})")
        return data

    def _flush_loose(self) -> None:
        if self.loose:
            data = bytes(self.loose)
            self.loose = bytearray()
            try:
                self._records_in(data)
            except _DAMAGE_ERRORS as e:
                self.scan.damage.append(f"messages outside chunks unreadable: {e}")

    def _loose_count(self) -> int:
        # only used for the truncation note; cheap enough on a <= 4 MiB buffer
        n, pos, data = 0, 0, self.loose
        while pos + 9 <= len(data):
            n += 1
            pos += 9 + _REC_HDR.unpack_from(data, pos)[1]
        return n

    def _records_in(self, data: bytes, counts: dict[int, int] | None = None) -> None:
        """Walk the records of a decompressed chunk; decode its messages per channel.
        ``counts`` (channel id -> messages) defaults to ``scan.message_counts``."""
        n = len(data)
        unpack = _REC_HDR.unpack_from
        msg_pos: list[int] = []
        append = msg_pos.append
        pos = 0
        # The hot loop: only locate message records; every field is gathered with numpy and
        # every bound is checked after the walk (the walk must land exactly on the end).
        try:
            while pos < n:
                op, length = unpack(data, pos)
                if op == OP_MESSAGE:
                    append(pos)
                elif op == OP_SCHEMA or op == OP_CHANNEL:
                    end = pos + 9 + length
                    if end > n:
                        raise _Damage(f"record at byte {pos} runs past the chunk end")
                    (self._schema if op == OP_SCHEMA else self._channel)(
                        _Cursor(data, pos + 9, end))
                pos += 9 + length
        except struct.error as e:
            raise _Damage(f"record header cut at byte {pos} of {n}") from e
        if pos != n:
            raise _Damage(f"the last record runs past the chunk end ({pos} > {n})")
        if not msg_pos:
            return
        buf = np.frombuffer(data, dtype=np.uint8)
        p = np.asarray(msg_pos, dtype=np.int64)
        lengths = np.ascontiguousarray(buf[(p + 1)[:, None] + np.arange(8)]).view("<u8").ravel()
        cids = np.ascontiguousarray(buf[(p + 9)[:, None] + np.arange(2)]).view("<u2").ravel()
        times = np.ascontiguousarray(buf[(p + 15)[:, None] + np.arange(8)]).view("<u8").ravel()
        starts = p + 31
        if (lengths < 22).any():
            raise _Damage("a message record is shorter than its fixed fields")
        plen = lengths.astype(np.int64) - 22
        order = np.argsort(cids, kind="stable")  # group by channel, file order kept inside
        sc = cids[order]
        bounds = np.flatnonzero(np.r_[True, sc[1:] != sc[:-1], True])
        if counts is None:
            counts = self.scan.message_counts
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True):
            cid = int(sc[a])
            counts[cid] = counts.get(cid, 0) + (b - a)
            if cid not in self.chan_spec:
                if cid not in self.scan.channels:
                    self.scan.damage.append(
                        f"{b - a} messages on undeclared channel {cid} ignored"
                    )
                continue
            idx = order[a:b]
            self._decode(cid, buf, data, times[idx].astype(np.int64), starts[idx], plen[idx])

    # ------------------------------------------------------------------ decoding
    def _decode(self, cid: int, buf: np.ndarray, data: bytes, t: np.ndarray,
                starts: np.ndarray, lens: np.ndarray) -> None:
        spec, _arm = self.chan_spec[cid]
        ch = self.scan.channels[cid]
        acc = self.accs[ch.topic]
        scan = self.scan
        if ch.mode == "fast":
            vals, ok = self.fast[cid](buf, starts, lens)
            n_ok = int(ok.sum())
            scan.n_fast += n_ok
            if n_ok == len(ok):
                acc.add(t, vals)
                scan.n_messages += n_ok
                return
            # the rows the bulk decoder refused go to the general decoder, in place
            rest = np.flatnonzero(~ok)
            gvals, gok = self._slow(cid, spec, data, starts[rest], lens[rest], json_=False)
            scan.n_general += int(gok.sum())
            for k in vals:
                vals[k][rest] = gvals[k]
            keep = ok.copy()
            keep[rest] = gok
            acc.add(t[keep], {k: v[keep] for k, v in vals.items()})
            scan.n_messages += int(keep.sum())
            scan.n_undecodable += int((~keep).sum())
            return
        gvals, gok = self._slow(cid, spec, data, starts, lens, json_=ch.mode == "json")
        if ch.mode == "json":
            scan.n_json += int(gok.sum())
        else:
            scan.n_general += int(gok.sum())
        acc.add(t[gok], {k: v[gok] for k, v in gvals.items()})
        scan.n_messages += int(gok.sum())
        scan.n_undecodable += int((~gok).sum())

    def _general_decoder(self, cid: int) -> Callable | None:
        if cid not in self.general:
            ch = self.scan.channels[cid]
            schema = self.schemas.get(ch.schema_id)
            fn = None
            try:
                fn = self.factory.decoder_for(CDR_ENCODING, schema)
            except _SCHEMA_ERRORS as e:
                self.scan.bad_schemas[ch.topic] = ch.schema_name
                self.scan.damage.append(
                    f"{ch.topic}: schema {ch.schema_name!r} unusable "
                    f"({type(e).__name__}: {e}): its messages the bulk decoder cannot read "
                    "are dropped"
                )
            self.general[cid] = fn
        return self.general[cid]

    def _slow(self, cid: int, spec: TopicSpec, data: bytes, starts: np.ndarray,
              lens: np.ndarray, json_: bool) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Message-by-message decoding (mcap_ros2 for CDR, json for JSON)."""
        n = len(starts)
        ok = np.zeros(n, dtype=bool)
        dt = _dtype(spec)
        out = {f.suffix: np.zeros(n, dtype=dt) if dt is not object else np.full(n, "", object)
               for f in spec.fields}
        getters = [(f.suffix, _path_parts(f.path)) for f in spec.fields]
        fn = None if json_ else self._general_decoder(cid)
        if fn is None and not json_:
            return out, ok
        mv = memoryview(data)
        for i, (s, ln) in enumerate(zip(starts.tolist(), lens.tolist(), strict=True)):
            payload = mv[s:s + ln]
            try:
                msg = _json_loads(payload) if json_ else fn(bytes(payload))
            except _MESSAGE_ERRORS as e:
                self.decode_errors.setdefault(cid, e)  # the first one, for the note
                continue
            good = True
            for suffix, parts in getters:
                try:
                    v = _extract(msg, parts, json_)
                except IndexError:  # an empty sequence (JointState without position)
                    v = None
                except (KeyError, TypeError, AttributeError):  # the field does not exist
                    good = False
                    break
                if dt is np.float64:
                    # a missing or null number is a non-finite sample: kept, the aligner drops it
                    try:
                        out[suffix][i] = np.nan if v is None else float(v)
                    except (TypeError, ValueError):
                        out[suffix][i] = np.nan
                elif dt is bool:
                    if not isinstance(v, bool | int):
                        good = False
                    else:
                        out[suffix][i] = bool(v)
                else:
                    if not isinstance(v, str):
                        good = False
                    else:
                        out[suffix][i] = v
            ok[i] = good
        return out, ok

    # ------------------------------------------------------------------ accounting
    def _account_losses(self) -> None:
        scan = self.scan
        for cid, e in self.decode_errors.items():
            ch = scan.channels[cid]
            scan.damage.append(f"{ch.topic} ({ch.message_encoding}, schema {ch.schema_name!r}): "
                               f"messages undecodable, first {type(e).__name__}: {e}")
        if scan.n_undecodable:
            scan.damage.append(f"{scan.n_undecodable} contract messages undecodable, dropped")
        if scan.expected_messages is None or scan.truncated or not self.summary_ok:
            return
        lost = scan.expected_messages - scan.n_read
        if lost and scan.damaged_chunks:
            scan.damage.append(f"{lost} messages lost in damaged chunks (per the statistics)")
        elif lost:
            # e.g. a damaged opcode made a chunk look like a record to skip
            scan.damage.append(
                f"the file's statistics count {scan.expected_messages} messages, "
                f"{scan.n_read} were found"
            )


def scan_recording(
    path: str | os.PathLike[str],
    *,
    decoder: str = "fast",
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES,
    max_record_bytes: int = DEFAULT_MAX_RECORD_BYTES,
) -> RecordingScan:
    """One pass over an MCAP file: everything readable, plus what was damaged.

    Raises :class:`RecordingRejected` only for files that are not MCAP at all (``empty``,
    ``not_mcap``, ``unreadable``); every other judgement is :func:`read_recording`'s.
    ``decoder="general"`` decodes every CDR message with mcap_ros2 (the reference the bulk
    decoder is tested against).
    """
    if decoder not in ("fast", "general"):
        raise ValueError(f"decoder must be 'fast' or 'general', got {decoder!r}")
    source = str(path)
    try:
        fh = open(path, "rb")
    except OSError as e:
        raise RecordingRejected(source, "unreadable", f"cannot open: {e}") from e
    with fh:
        try:
            size = os.fstat(fh.fileno()).st_size
            head = fh.read(len(MAGIC))
        except OSError as e:
            raise RecordingRejected(source, "unreadable", f"cannot read: {e}") from e
        if size == 0:
            raise RecordingRejected(source, "empty", "the file is empty (0 bytes)")
        if head != MAGIC:
            if MAGIC.startswith(head):
                raise RecordingRejected(
                    source, "corrupt", f"file ends inside the MCAP magic ({size} bytes)"
                )
            raise RecordingRejected(
                source, "not_mcap", f"not an MCAP file: starts with {head[:8]!r}"
            )
        scanner = _Scanner(source, size, decoder=decoder, max_chunk_bytes=max_chunk_bytes,
                           max_record_bytes=max_record_bytes)
        try:
            scanner.use_summary(fh)
            fh.seek(0)
            return scanner.run(fh)
        except OSError as e:
            raise RecordingRejected(source, "unreadable", f"read failed: {e}") from e


def read_recording(
    path: str | os.PathLike[str],
    *,
    max_chunk_bytes: int = DEFAULT_MAX_CHUNK_BYTES,
    max_record_bytes: int = DEFAULT_MAX_RECORD_BYTES,
    require_task: bool = True,
    decoder: str = "fast",
) -> RecordingData:
    """Read one recording, or raise :class:`RecordingRejected` with a reason from
    ``schemas.warehouse.REJECTION_REASONS``.

    Status ``salvaged`` (with ``salvage_note``) when the file was truncated or some of it was
    damaged and skipped; NaN samples and out-of-order or duplicate times are kept as read.
    """
    scan = scan_recording(path, decoder=decoder, max_chunk_bytes=max_chunk_bytes,
                          max_record_bytes=max_record_bytes)
    source = scan.source_uri
    note = "; ".join(scan.damage + scan.notes)
    has_pose = any(
        parse_topic(t)[0] is MEASURED_CP and len(ta.log_time_ns) > 0
        for t, ta in scan.topics.items()
    )
    # damage other than a clean cut at the end (a truncated file is only "salvaged")
    damaged = bool(scan.damaged_chunks or scan.n_undecodable or
                   len(scan.damage) > int(scan.truncated))
    if not has_pose:
        if scan.too_large:
            raise RecordingRejected(source, "too_large", note)
        bad_pose = {t: n for t, n in scan.bad_schemas.items()
                    if parse_topic(t) and parse_topic(t)[0] is MEASURED_CP}
        if bad_pose:
            topic, name = next(iter(bad_pose.items()))
            raise RecordingRejected(
                source, "bad_schema",
                f"no pose message decodable: {topic} has schema {name!r}, whose message "
                f"definition is not valid ROS 2 (fix the recorder's .msg text); {note}",
            )
        if damaged:
            raise RecordingRejected(source, "corrupt", note)
        if scan.n_read + sum(scan.partial_counts.values()) == 0:
            why = "no messages" + (f" ({note})" if note else "")
            raise RecordingRejected(source, "no_messages", why)
        seen = sorted(scan.topic_counts)
        raise RecordingRejected(
            source, "no_pose_topics",
            f"no {MEASURED_CP.pattern.format(arm='<ARM>')} messages; topics: {seen}"
            + (f" ({note})" if note else ""),
        )
    if require_task and not scan.metadata.get("task"):
        where = (
            f"the {PROCEDURE_METADATA_NAME!r} metadata record has no 'task'"
            if PROCEDURE_METADATA_NAME in scan.metadata_names
            else f"no {PROCEDURE_METADATA_NAME!r} metadata record"
        )
        raise RecordingRejected(source, "missing_task", f"{where}; give one with --task")
    ignored = sorted({ch.topic for ch in scan.channels.values() if ch.mode == "ignore"})
    return RecordingData(
        source_uri=source,
        sha256=scan.sha256,
        metadata=dict(scan.metadata),
        topics={t: ta for t, ta in scan.topics.items() if len(ta.log_time_ns)},
        status="salvaged" if scan.damage else "ok",
        salvage_note="; ".join(scan.damage),
        n_messages=scan.n_messages,
        ignored_topics=ignored,
    )


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Lowercase hex sha256 of a file, streamed."""
    with open(Path(path), "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()
