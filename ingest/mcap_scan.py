"""One pass over an MCAP file, record by record: everything readable, plus what was damaged.

The record walk and the salvage policy. One linear pass in file order (at most one chunk is
held decompressed at a time, and the file's sha256 is computed from the same bytes). A sound
summary (:mod:`ingest.mcap_summary`) is used but never required: its chunk index repairs a
damaged chunk header or says where to resume after a damaged record, its statistics size the
output arrays up front and count the messages lost to damage. Files without a summary,
truncated files and files with a damaged summary read the same way.

Inside a chunk, message records are located with a tight loop and their channel ids, log times
and payload offsets gathered with numpy; the contract's fixed-layout CDR messages are then
decoded in bulk by :mod:`ingest.cdr`, anything the bulk decoder cannot prove well-formed
(big-endian, multi-joint JointState, other layouts) by ``mcap_ros2``'s general decoder (a fresh
``DecoderFactory`` per file: a shared one caches by schema id and mis-decodes across files),
JSON channels with :mod:`json` (:mod:`ingest.message_decoding`).

Damage is handled per record: chunk CRCs are checked, decompression is bounded by the chunk's
declared size (a compression bomb or a lying header is caught, never allocated), record lengths
are checked against the bytes left in the file and against ``max_record_bytes``. A damaged
chunk is skipped and reported; a truncated file keeps everything before the cut. Which
exceptions count as damage (and not as a bug) is stated once, as data: :data:`DAMAGE_ERRORS`.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import IO

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.records import Schema as McapSchema
from mcap_ros2._vendor.rosidl_adapter.parser import InvalidSpecification, InvalidValue
from mcap_ros2.decoder import DecoderFactory

from ingest.cdr import FAST_DECODERS
from ingest.inflate import inflate
from ingest.mcap_records import (
    CHUNK_COMPRESSION_AT,
    CHUNK_HEADER,
    MAGIC,
    MESSAGE_FIXED_BYTES,
    RECORD_HEADER,
    RECORD_HEADER_SIZE,
    Opcode,
    RecordCursor,
    RecordDamage,
    parse_statistics,
    record_name,
    whole_records_end,
)
from ingest.mcap_summary import Summary, read_summary
from ingest.message_decoding import (
    TopicAccumulator,
    decode_cdr_messages,
    decode_json_messages,
    empty_values,
)
from ingest.types import RecordingRejected, TopicArrays
from schemas.topics import (
    CDR_ENCODING,
    JSON_ENCODING,
    PROCEDURE_METADATA_NAME,
    ROS2MSG_SCHEMA_ENCODING,
    TopicSpec,
    parse_topic,
)

DEFAULT_MAX_CHUNK_BYTES = 256 * 1024 * 1024
DEFAULT_MAX_RECORD_BYTES = 512 * 1024 * 1024
_LOOSE_BATCH_BYTES = 4 * 1024 * 1024  # messages outside chunks are decoded in batches this big

# The records the walk reads; every other one (indexes, attachments, unknown) is stepped over.
_NEEDED = frozenset({Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL,
                     Opcode.MESSAGE, Opcode.CHUNK, Opcode.METADATA, Opcode.STATISTICS})

# Damage surfaces as these; anything else is a bug and propagates.
DAMAGE_ERRORS: tuple[type[BaseException], ...] = (
    struct.error, McapError, ValueError, KeyError, IndexError, zstandard.ZstdError,
    UnicodeDecodeError, OverflowError,
)
# A message definition mcap_ros2 cannot turn into a decoder (a name that is not a ROS name,
# a malformed field or constant, wstring, a type that contains itself): the channel's messages
# that need that decoder are dropped and the file says which schema (never an uncaught error).
SCHEMA_ERRORS: tuple[type[BaseException], ...] = (
    *DAMAGE_ERRORS, InvalidSpecification, InvalidValue, TypeError, NotImplementedError,
    RecursionError,
)
# ... and what decoding one message payload can raise (with such a schema, or JSON nested
# deeper than the parser's recursion limit): that message is dropped and counted.
MESSAGE_ERRORS: tuple[type[BaseException], ...] = (
    *DAMAGE_ERRORS, TypeError, AttributeError, json.JSONDecodeError, NotImplementedError,
    RecursionError,
)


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


def _decoding_mode(
    topic: str, encoding: str, schema_id: int, schema: McapSchema | None, spec: TopicSpec,
    decoder: str,
) -> tuple[str, str]:
    """How a contract channel's messages are decoded (``ChannelInfo.mode``), and if they are
    ignored, why."""
    if encoding == JSON_ENCODING:
        return "json", ""
    if encoding != CDR_ENCODING:
        return "ignore", f"{topic}: unsupported message encoding {encoding!r}"
    if schema_id and schema is None:
        return "ignore", f"{topic}: channel refers to schema {schema_id}, never defined"
    if schema is None:
        return "ignore", f"{topic}: cdr channel without a schema"
    if schema.encoding != ROS2MSG_SCHEMA_ENCODING:
        return "ignore", f"{topic}: cdr channel with {schema.encoding!r} schema"
    if _type_name(schema.name) != _type_name(spec.ros_type):
        return "ignore", f"{topic}: type {schema.name!r}, the contract says {spec.ros_type!r}"
    return ("fast" if decoder == "fast" else "general"), ""


class _Scanner:
    def __init__(self, source: str, size: int, *, decoder: str, max_chunk_bytes: int,
                 max_record_bytes: int):
        self.scan = RecordingScan(source_uri=source, sha256="", size=size)
        self.decoder = decoder
        self.max_chunk_bytes = max_chunk_bytes
        self.max_record_bytes = max_record_bytes
        self.schemas: dict[int, McapSchema] = {}
        self.accs: dict[str, TopicAccumulator] = {}
        self.chan_spec: dict[int, tuple[TopicSpec, str | None]] = {}
        self.fast: dict[int, Callable] = {}
        self.general: dict[int, Callable | None] = {}
        self.factory = DecoderFactory()  # fresh per file, on purpose
        self.decode_errors: dict[int, BaseException] = {}  # channel id -> first message error
        self.loose = bytearray()
        self.chunk_index = 0
        self.summary = Summary()

    def use_summary(self, fh: IO[bytes]) -> None:
        """Load the chunk index and the statistics' counts from a sound summary, so a damaged
        record header does not end the pass. A missing or damaged summary just means none."""
        self.summary = read_summary(fh, self.scan.size, self.max_record_bytes)
        self.scan.notes.extend(self.summary.notes)

    # ------------------------------------------------------------------ top level
    def run(self, fh: IO[bytes]) -> RecordingScan:
        scan = self.scan
        rd = _HashingReader(fh)
        rd.read(len(MAGIC))  # checked by the caller
        try:
            while self._step(rd):
                pass
        finally:
            scan.sha256 = rd.hexdigest()
        self._flush_loose()
        for topic in list(self.accs):
            scan.topics[topic] = self.accs.pop(topic).result()
        self._account_losses()
        return scan

    def _step(self, rd: _HashingReader) -> bool:
        """Read one top-level record; False when the walk ends (footer, cut, lost sync)."""
        scan = self.scan
        at = rd.pos
        hdr = rd.read(RECORD_HEADER_SIZE)
        if len(hdr) < RECORD_HEADER_SIZE:
            scan.truncated = True
            scan.damage.append(
                f"truncated at byte {at} of {scan.size} (no footer; "
                f"{scan.n_read + self._loose_count()} messages before the cut)"
            )
            return False
        op, length = RECORD_HEADER.unpack(hdr)
        left = scan.size - rd.pos
        name = record_name(op)
        if at == len(MAGIC) and op != Opcode.HEADER:
            # the spec puts the Header first; anything else is garbage after a magic
            scan.damage.append(f"first record is {name}, not a Header")
        op, length, name = self._repair_chunk_header(at, op, length, left, name)
        if length > left:
            return self._overrun(rd, at, op, length, left, name)
        if op not in _NEEDED:
            # indexes, attachments (a video can be gigabytes), unknown records: hashed
            # on the way past, never held
            rd.skip(length)
            return True
        if length > self.max_record_bytes:
            self._skip_oversized(rd, at, op, length, name)
            return True
        body = rd.read(length)
        if op == Opcode.FOOTER:
            scan.footer = True
            if rd.read(len(MAGIC)) != MAGIC:
                scan.truncated = True
                scan.damage.append(f"trailing magic missing or damaged after byte {rd.pos}")
            return False
        try:
            self._top_record(op, body, at)
        except DAMAGE_ERRORS as e:
            scan.damage.append(f"{name} record at byte {at} unreadable: {e}")
        return True

    def _repair_chunk_header(
        self, at: int, op: int, length: int, left: int, name: str
    ) -> tuple[int, int, str]:
        """The summary's chunk index knows a chunk at ``at``: its length beats a damaged
        record header."""
        known = self.summary.chunk_lengths.get(at)
        header = RECORD_HEADER_SIZE
        if known is None or (op == Opcode.CHUNK and length == known - header) \
                or known - header > left:
            return op, length, name
        self.scan.damage.append(
            f"{name} record at byte {at} (length {length}) is a Chunk of "
            f"{known} bytes per the summary's chunk index: header repaired"
        )
        return Opcode.CHUNK, known - header, "Chunk"

    def _overrun(
        self, rd: _HashingReader, at: int, op: int, length: int, left: int, name: str
    ) -> bool:
        """A record claims more bytes than the file has left: resume at the next indexed
        chunk, or (a whole file) stop, or (a cut file) keep what the cut chunk holds."""
        scan = self.scan
        if self.summary.chunk_lengths:
            nxt = self.summary.next_chunk(at)
            scan.damage.append(
                f"{name} record at byte {at} claims {length} bytes, {left} left: damaged; "
                + (f"resumed at the chunk at byte {nxt} (summary's chunk index)"
                   if nxt is not None else "nothing readable after it")
            )
            if nxt is None:
                return False
            rd.skip(nxt - rd.pos)
            return True
        if self.summary.footer_ok:
            # a whole file (footer and magic at the end) without a usable chunk index
            scan.damage.append(
                f"{name} record at byte {at} claims {length} bytes, {left} left: damaged "
                f"(the file ends with a footer, so it is not a truncation); messages "
                f"after byte {at} lost"
            )
            return False
        scan.truncated = True
        kept = self._cut_chunk(rd, left, at) if op == Opcode.CHUNK else ""
        scan.damage.append(
            f"truncated at byte {scan.size}: {name} record at byte {at} claims {length} "
            f"bytes, {left} left ({kept or f'messages after byte {at} lost'})"
        )
        return False

    def _skip_oversized(
        self, rd: _HashingReader, at: int, op: int, length: int, name: str
    ) -> None:
        rd.skip(length)
        self.scan.too_large = True
        if op == Opcode.CHUNK:
            self.scan.damaged_chunks += 1
            self.chunk_index += 1
        self.scan.damage.append(
            f"{name} record at byte {at} is {length} bytes, over the "
            f"{self.max_record_bytes}-byte limit: skipped"
        )

    def _top_record(self, op: int, body: bytes, at: int) -> None:
        if op == Opcode.MESSAGE:
            self.loose += RECORD_HEADER.pack(op, len(body)) + body
            if len(self.loose) >= _LOOSE_BATCH_BYTES:
                self._flush_loose()
            return
        if op == Opcode.CHUNK:
            self._flush_loose()
            self._chunk(body, at)
            return
        c = RecordCursor(body)
        if op == Opcode.HEADER:
            self.scan.profile = c.string()
            self.scan.library = c.string()
        elif op == Opcode.SCHEMA:
            self._schema(c)
        elif op == Opcode.CHANNEL:
            self._channel(c)
        elif op == Opcode.METADATA:
            name = c.string()
            data = c.string_map()
            self.scan.metadata_names.append(name)
            if name == PROCEDURE_METADATA_NAME:
                self.scan.metadata.update(data)
        elif op == Opcode.STATISTICS:
            self.scan.expected_messages, self.scan.expected_counts = parse_statistics(c)
        # everything else (indexes, attachments, data end, unknown opcodes) is not needed

    # ------------------------------------------------------------------ schemas/channels
    def _schema(self, c: RecordCursor) -> None:
        sid = c.u2()
        name = c.string()
        enc = c.string()
        data = c.take(c.u4())
        if sid == 0:
            raise RecordDamage("schema id 0 is reserved")
        # the summary repeats schemas; the first definition wins
        self.schemas.setdefault(sid, McapSchema(id=sid, name=name, encoding=enc, data=data))

    def _channel(self, c: RecordCursor) -> None:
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
        ch.mode, ch.note = _decoding_mode(topic, enc, sid, schema, spec, self.decoder)
        if ch.mode == "fast":
            self.fast[cid] = FAST_DECODERS[spec.ros_type]
        if ch.note:
            self.scan.notes.append(f"ignored {ch.note}")
        if ch.mode != "ignore":
            self.chan_spec[cid] = (spec, arm)
            if topic not in self.accs:
                self.accs[topic] = TopicAccumulator(
                    topic, spec, self.summary.expected_counts.get(cid, 0))

    # ------------------------------------------------------------------ chunks
    def _chunk(self, body: bytes, at: int) -> None:
        self.chunk_index += 1
        self.scan.n_chunks += 1
        k = self.chunk_index
        try:
            data = self._decompress(body)
            self._records_in(data)
        except DAMAGE_ERRORS as e:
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
            _start, _end, usize, _crc = CHUNK_HEADER.unpack_from(body, 0)
            c = RecordCursor(body, CHUNK_COMPRESSION_AT)
            comp = c.string()
            c.u8()
            if usize > self.max_chunk_bytes:
                return ""
            data = inflate(comp, memoryview(body)[c.pos:], usize, prefix=True)[:usize]
            end = whole_records_end(data)
            self._flush_loose()
            before = sum(self.scan.partial_counts.values())
            self._records_in(data[:end], self.scan.partial_counts)
        except DAMAGE_ERRORS as e:
            return f"nothing recovered from the cut chunk ({e}); messages after byte {at} lost"
        k = sum(self.scan.partial_counts.values()) - before
        return (f"{k} messages recovered from the first {end} of the cut chunk's {usize} "
                "uncompressed bytes, not CRC-checked; the rest lost")

    def _decompress(self, body: bytes) -> bytes:
        _start, _end, usize, crc = CHUNK_HEADER.unpack_from(body, 0)
        c = RecordCursor(body, CHUNK_COMPRESSION_AT)
        comp = c.string()
        rlen = c.u8()
        if c.pos + rlen != len(body):
            raise RecordDamage(f"records length {rlen} does not match the chunk record")
        raw = memoryview(body)[c.pos:]
        if usize > self.max_chunk_bytes:
            self.scan.too_large = True
            raise RecordDamage(
                f"declares {usize} uncompressed bytes, over the {self.max_chunk_bytes}-byte limit"
            )
        data = inflate(comp, raw, usize)
        if len(data) != usize:
            raise RecordDamage(f"decompressed to {len(data)} bytes, header says {usize}")
        if crc != 0:
            actual = zlib.crc32(data)
            if actual != crc:
                raise RecordDamage(f"crc mismatch (expected {crc:08x}, computed {actual:08x})")
        return data

    def _flush_loose(self) -> None:
        if self.loose:
            data = bytes(self.loose)
            self.loose = bytearray()
            try:
                self._records_in(data)
            except DAMAGE_ERRORS as e:
                self.scan.damage.append(f"messages outside chunks unreadable: {e}")

    def _loose_count(self) -> int:
        # only used for the truncation note; cheap enough on a <= 4 MiB buffer
        n, pos, data = 0, 0, self.loose
        while pos + RECORD_HEADER_SIZE <= len(data):
            n += 1
            pos += RECORD_HEADER_SIZE + RECORD_HEADER.unpack_from(data, pos)[1]
        return n

    def _message_positions(self, data: bytes) -> list[int]:
        """Offsets of the message records of a decompressed chunk; its schema and channel
        records are read on the way. The walk must land exactly on the end."""
        n = len(data)
        unpack = RECORD_HEADER.unpack_from
        msg_pos: list[int] = []
        append = msg_pos.append
        message, schema, channel = int(Opcode.MESSAGE), int(Opcode.SCHEMA), int(Opcode.CHANNEL)
        pos = 0
        # The hot loop: only locate message records; every field is gathered with numpy and
        # every bound is checked after the walk.
        try:
            while pos < n:
                op, length = unpack(data, pos)
                if op == message:
                    append(pos)
                elif op == schema or op == channel:
                    end = pos + 9 + length
                    if end > n:
                        raise RecordDamage(f"record at byte {pos} runs past the chunk end")
                    (self._schema if op == schema else self._channel)(
                        RecordCursor(data, pos + 9, end))
                pos += 9 + length
        except struct.error as e:
            raise RecordDamage(f"record header cut at byte {pos} of {n}") from e
        if pos != n:
            raise RecordDamage(f"the last record runs past the chunk end ({pos} > {n})")
        return msg_pos

    def _records_in(self, data: bytes, counts: dict[int, int] | None = None) -> None:
        """Walk the records of a decompressed chunk; decode its messages per channel.
        ``counts`` (channel id -> messages) defaults to ``scan.message_counts``."""
        msg_pos = self._message_positions(data)
        if not msg_pos:
            return
        buf = np.frombuffer(data, dtype=np.uint8)
        p = np.asarray(msg_pos, dtype=np.int64)
        # a message record: opcode, length (u64), channel id (u16), sequence (u32),
        # log time (u64), publish time (u64), payload
        lengths = np.ascontiguousarray(buf[(p + 1)[:, None] + np.arange(8)]).view("<u8").ravel()
        cids = np.ascontiguousarray(buf[(p + 9)[:, None] + np.arange(2)]).view("<u2").ravel()
        times = np.ascontiguousarray(buf[(p + 15)[:, None] + np.arange(8)]).view("<u8").ravel()
        starts = p + RECORD_HEADER_SIZE + MESSAGE_FIXED_BYTES
        if (lengths < MESSAGE_FIXED_BYTES).any():
            raise RecordDamage("a message record is shorter than its fixed fields")
        plen = lengths.astype(np.int64) - MESSAGE_FIXED_BYTES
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
        if self.scan.channels[cid].mode == "fast":
            self._decode_bulk(cid, buf, data, t, starts, lens)
        else:
            self._decode_one_by_one(cid, data, t, starts, lens)

    def _decode_bulk(self, cid: int, buf: np.ndarray, data: bytes, t: np.ndarray,
                     starts: np.ndarray, lens: np.ndarray) -> None:
        """The bulk CDR decoder; the rows it refuses go to the general decoder, in place."""
        scan = self.scan
        acc = self.accs[scan.channels[cid].topic]
        vals, ok = self.fast[cid](buf, starts, lens)
        n_ok = int(ok.sum())
        scan.n_fast += n_ok
        if n_ok == len(ok):
            acc.add(t, vals)
            scan.n_messages += n_ok
            return
        rest = np.flatnonzero(~ok)
        gvals, gok = self._decode_general(cid, data, starts[rest], lens[rest])
        scan.n_general += int(gok.sum())
        for k in vals:
            vals[k][rest] = gvals[k]
        keep = ok.copy()
        keep[rest] = gok
        acc.add(t[keep], {k: v[keep] for k, v in vals.items()})
        scan.n_messages += int(keep.sum())
        scan.n_undecodable += int((~keep).sum())

    def _decode_one_by_one(self, cid: int, data: bytes, t: np.ndarray, starts: np.ndarray,
                           lens: np.ndarray) -> None:
        """A JSON channel, or a CDR channel read with the general decoder only."""
        scan = self.scan
        ch = scan.channels[cid]
        if ch.mode == "json":
            spec = self.chan_spec[cid][0]
            gvals, gok, err = decode_json_messages(spec, data, starts, lens, MESSAGE_ERRORS)
            self._note_message_error(cid, err)
            scan.n_json += int(gok.sum())
        else:
            gvals, gok = self._decode_general(cid, data, starts, lens)
            scan.n_general += int(gok.sum())
        self.accs[ch.topic].add(t[gok], {k: v[gok] for k, v in gvals.items()})
        scan.n_messages += int(gok.sum())
        scan.n_undecodable += int((~gok).sum())

    def _decode_general(self, cid: int, data: bytes, starts: np.ndarray,
                        lens: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """CDR messages one by one with mcap_ros2; none usable when its schema is not."""
        spec = self.chan_spec[cid][0]
        fn = self._general_decoder(cid)
        if fn is None:
            return empty_values(spec, len(starts)), np.zeros(len(starts), dtype=bool)
        vals, ok, err = decode_cdr_messages(fn, spec, data, starts, lens, MESSAGE_ERRORS)
        self._note_message_error(cid, err)
        return vals, ok

    def _note_message_error(self, cid: int, err: BaseException | None) -> None:
        if err is not None:
            self.decode_errors.setdefault(cid, err)  # the first one, for the note

    def _general_decoder(self, cid: int) -> Callable | None:
        if cid not in self.general:
            ch = self.scan.channels[cid]
            schema = self.schemas.get(ch.schema_id)
            fn = None
            try:
                fn = self.factory.decoder_for(CDR_ENCODING, schema)
            except SCHEMA_ERRORS as e:
                self.scan.bad_schemas[ch.topic] = ch.schema_name
                self.scan.damage.append(
                    f"{ch.topic}: schema {ch.schema_name!r} unusable "
                    f"({type(e).__name__}: {e}): its messages the bulk decoder cannot read "
                    "are dropped"
                )
            self.general[cid] = fn
        return self.general[cid]

    # ------------------------------------------------------------------ accounting
    def _account_losses(self) -> None:
        scan = self.scan
        for cid, e in self.decode_errors.items():
            ch = scan.channels[cid]
            scan.damage.append(f"{ch.topic} ({ch.message_encoding}, schema {ch.schema_name!r}): "
                               f"messages undecodable, first {type(e).__name__}: {e}")
        if scan.n_undecodable:
            scan.damage.append(f"{scan.n_undecodable} contract messages undecodable, dropped")
        if scan.expected_messages is None or scan.truncated or not self.summary.sound:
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
