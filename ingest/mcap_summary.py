"""The summary section at the end of an MCAP file: used when sound, never required.

:func:`read_summary` checks the footer, the trailing magic and the summary CRC, then keeps the
three things the record walk (:mod:`ingest.mcap_walk`) uses: the chunk index (where every
chunk starts and how long it is: repairs a damaged chunk header, says where to resume after a
damaged record), the statistics' message counts per channel (size the output arrays up
front), and the copies of the Schema and Channel records (declare the channels whose own
records were lost with a damaged chunk). A file without a summary, or with a damaged one,
has none of them. A chunk index only overrides a chunk's own record header when the summary
CRC was checked (a CRC of 0 means "not computed": such an index can lie).
"""

from __future__ import annotations

import bisect
import struct
import zlib
from dataclasses import dataclass, field
from typing import IO

from ingest.mcap_records import (
    FOOTER_BODY,
    MAGIC,
    RECORD_HEADER,
    RECORD_HEADER_SIZE,
    Opcode,
    RecordCursor,
    RecordDamage,
    parse_statistics,
)

_FOOTER_BODY_SIZE = FOOTER_BODY.size  # 20
_TAIL_SIZE = RECORD_HEADER_SIZE + _FOOTER_BODY_SIZE + len(MAGIC)
_CHUNK_INDEX_OFFSET = struct.Struct("<QQ")  # after the message start and end times
_SMALLEST_MESSAGE_RECORD = 31


@dataclass
class Summary:
    """What a file's summary says, as far as it can be trusted."""

    footer_ok: bool = False  # the file ends with a footer record and the magic
    sound: bool = True  # False: the summary CRC does not match (statistics not used)
    verified: bool = False  # the summary CRC was computed and matches
    chunk_lengths: dict[int, int] = field(default_factory=dict)  # chunk offset -> record length
    expected_counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages
    # the summary's copies of the Schema and Channel records, by schema / channel id (the
    # first of each id): what declares a channel whose own record was lost with a chunk
    schema_copies: dict[int, bytes] = field(default_factory=dict)
    channel_copies: dict[int, bytes] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    _offsets: list[int] = field(default_factory=list, repr=False)

    def next_chunk(self, at: int) -> int | None:
        """The offset of the first indexed chunk after byte ``at``, or None."""
        i = bisect.bisect_right(self._offsets, at)
        return self._offsets[i] if i < len(self._offsets) else None


def read_summary(fh: IO[bytes], size: int, max_record_bytes: int) -> Summary:
    """The summary of the file ``fh`` (``size`` bytes); ``fh`` is left at byte 0."""
    out = Summary()
    if size < len(MAGIC) + _TAIL_SIZE:
        return out
    fh.seek(size - _TAIL_SIZE)
    tail = fh.read(_TAIL_SIZE)
    fh.seek(0)
    if (tail[-len(MAGIC):] != MAGIC or tail[0] != Opcode.FOOTER
            or RECORD_HEADER.unpack_from(tail)[1] != _FOOTER_BODY_SIZE):
        return out
    out.footer_ok = True
    start, _offsets_start, crc = FOOTER_BODY.unpack_from(tail, RECORD_HEADER_SIZE)
    end = size - _TAIL_SIZE
    if not (len(MAGIC) < start < end) or end - start > max_record_bytes:
        return out
    fh.seek(start)
    section = fh.read(end - start)
    fh.seek(0)
    # the CRC covers the summary section and the footer up to the CRC field itself
    if crc != 0 and zlib.crc32(tail[:RECORD_HEADER_SIZE + 16], zlib.crc32(section)) != crc:
        out.sound = False
        out.notes.append("summary CRC mismatch: summary and statistics not used")
        return out
    out.verified = crc != 0
    _index_section(out, section, start, size)
    return out


def _index_section(out: Summary, section: bytes, start: int, size: int) -> None:
    """Fill ``out`` from the summary section's ChunkIndex and Statistics records; a record
    that does not parse ends the section and leaves no chunk index."""
    pos, index = 0, {}
    copies: dict[int, dict[int, bytes]] = {Opcode.SCHEMA: {}, Opcode.CHANNEL: {}}
    try:
        while pos + RECORD_HEADER_SIZE <= len(section):
            op, length = RECORD_HEADER.unpack_from(section, pos)
            body = pos + RECORD_HEADER_SIZE
            if op == Opcode.CHUNK_INDEX:  # start and end time, then offset and length
                off, ln = _CHUNK_INDEX_OFFSET.unpack_from(section, body + 16)
                if len(MAGIC) <= off < start and RECORD_HEADER_SIZE < ln <= start - off:
                    index[off] = ln
            elif op in copies and 2 <= length and body + length <= len(section):
                # both records start with their u16 id
                record_id = int.from_bytes(section[body:body + 2], "little")
                copies[op].setdefault(record_id, section[body:body + length])
            elif op == Opcode.STATISTICS:
                counts = parse_statistics(RecordCursor(section, body, body + length))[1]
                # only a capacity hint, and only if the file could hold that many messages
                if sum(counts.values()) <= size // _SMALLEST_MESSAGE_RECORD:
                    out.expected_counts = counts
            pos = body + length
    except (struct.error, RecordDamage):
        return
    out.chunk_lengths = index
    out._offsets = sorted(index)
    out.schema_copies, out.channel_copies = copies[Opcode.SCHEMA], copies[Opcode.CHANNEL]
