"""MCAP's framing, as the specification states it: the magic, the opcodes, the record header
and the fixed part of a Chunk record, and strict little-endian reads over one record's body.

Every record is ``opcode (u8) | length (u64) | body``; a reader needs nothing else to step over
a record it does not know. This module knows no policy (what to keep, what is damage): that
is the record walk's (:mod:`ingest.mcap_walk`, with the exceptions that count as damage in
:mod:`ingest.mcap_damage`).
"""

from __future__ import annotations

import enum
import struct

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER = struct.Struct("<BQ")  # opcode, body length
RECORD_HEADER_SIZE = RECORD_HEADER.size  # 9
# Chunk body: message start time, message end time, uncompressed size, uncompressed CRC;
# then the compression string and the records' length (at byte 28)
CHUNK_HEADER = struct.Struct("<QQQI")
CHUNK_COMPRESSION_AT = CHUNK_HEADER.size
# Footer body: summary start, summary offset start, summary CRC
FOOTER_BODY = struct.Struct("<QQI")
# A message record: channel id (u16), sequence (u32), log time (u64), publish time (u64),
# then the payload; these fixed fields are 22 bytes of its body
MESSAGE_FIXED_BYTES = 22


class Opcode(enum.IntEnum):
    """The record types of the MCAP specification."""

    HEADER = 0x01
    FOOTER = 0x02
    SCHEMA = 0x03
    CHANNEL = 0x04
    MESSAGE = 0x05
    CHUNK = 0x06
    MESSAGE_INDEX = 0x07
    CHUNK_INDEX = 0x08
    ATTACHMENT = 0x09
    ATTACHMENT_INDEX = 0x0A
    STATISTICS = 0x0B
    METADATA = 0x0C
    METADATA_INDEX = 0x0D
    SUMMARY_OFFSET = 0x0E
    DATA_END = 0x0F

    @property
    def record_name(self) -> str:
        """The specification's name of the record (``ChunkIndex``, ``DataEnd``…)."""
        return "".join(word.capitalize() for word in self.name.split("_"))


def record_name(op: int) -> str:
    """The record name of an opcode, or ``opcode 0x..`` for one the specification lacks."""
    try:
        return Opcode(op).record_name
    except ValueError:
        return f"opcode 0x{op:02x}"


class RecordDamage(ValueError):
    """A record that cannot be parsed (the reader's own framing and bounds checks)."""


class RecordCursor:
    """Strict little-endian reads over one record body: reading past the end is damage."""

    __slots__ = ("buf", "pos", "end")

    def __init__(self, buf: bytes | memoryview, pos: int = 0, end: int | None = None):
        self.buf = buf
        self.pos = pos
        self.end = len(buf) if end is None else end

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > self.end:
            raise RecordDamage(f"field of {n} bytes runs past the record end")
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
            raise RecordDamage("map runs past the record end")
        out: dict[str, str] = {}
        while self.pos < stop:
            k = self.string()
            out[k] = self.string()
        if self.pos != stop:
            raise RecordDamage("map length does not match its entries")
        return out


def parse_statistics(c: RecordCursor) -> tuple[int, dict[int, int]]:
    """A Statistics body: (message count, channel id -> message count)."""
    msgs = c.u8()
    # schema, channel, attachment, metadata and chunk counts; message start and end time
    c.take(2 + 4 + 4 + 4 + 4 + 8 + 8)
    n = c.u4()
    if n % 10:
        raise RecordDamage("channel message counts not a multiple of 10 bytes")
    counts = {}
    for _ in range(n // 10):
        cid = c.u2()
        counts[cid] = c.u8()
    return msgs, counts


def whole_records_end(data: bytes | memoryview) -> int:
    """Offset just past the last MCAP record that lies wholly in ``data`` (0 if none)."""
    pos, n = 0, len(data)
    while pos + RECORD_HEADER_SIZE <= n:
        end = pos + RECORD_HEADER_SIZE + RECORD_HEADER.unpack_from(data, pos)[1]
        if end > n:
            break
        pos = end
    return pos
