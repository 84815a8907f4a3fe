"""A chunk's bytes: its records, decompressed and checked, and the message records among them.

:func:`chunk_records` decompresses a Chunk record bounded by its declared size (a compression
bomb or a lying header is caught, never allocated) and checks its CRC;
:func:`cut_chunk_records` recovers the whole records at the start of a chunk the file was cut
inside. :func:`message_positions` walks a run of records (a decompressed chunk, or the
messages found outside chunks) and :func:`message_columns` gathers the fixed fields of its
message records with numpy, grouped by channel. Every problem is raised as
:class:`~ingest.mcap_records.RecordDamage` (or one of the errors of
:data:`ingest.mcap_damage.DAMAGE_ERRORS`); what to do about it is the walk's.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ingest.inflate import inflate
from ingest.mcap_records import (
    CHUNK_COMPRESSION_AT,
    CHUNK_HEADER,
    MESSAGE_FIXED_BYTES,
    RECORD_HEADER,
    RECORD_HEADER_SIZE,
    Opcode,
    RecordCursor,
    RecordDamage,
    whole_records_end,
)


class ChunkTooLarge(RecordDamage):
    """A chunk declares more uncompressed bytes than the scan allows (the file is then
    ``too_large``, not only damaged)."""


def chunk_records(body: bytes, max_chunk_bytes: int) -> bytes:
    """The records of a Chunk record ``body``, decompressed, length- and CRC-checked."""
    _start, _end, usize, crc = CHUNK_HEADER.unpack_from(body, 0)
    c = RecordCursor(body, CHUNK_COMPRESSION_AT)
    comp = c.string()
    rlen = c.u8()
    if c.pos + rlen != len(body):
        raise RecordDamage(f"records length {rlen} does not match the chunk record")
    raw = memoryview(body)[c.pos:]
    if usize > max_chunk_bytes:
        raise ChunkTooLarge(
            f"declares {usize} uncompressed bytes, over the {max_chunk_bytes}-byte limit"
        )
    data = inflate(comp, raw, usize)
    if len(data) != usize:
        raise RecordDamage(f"decompressed to {len(data)} bytes, header says {usize}")
    if crc != 0:
        actual = zlib.crc32(data)
        if actual != crc:
            raise RecordDamage(f"crc mismatch (expected {crc:08x}, computed {actual:08x})")
    return data


def cut_chunk_records(body: bytes, max_chunk_bytes: int) -> tuple[bytes, int] | None:
    """The whole records that the compressed prefix ``body`` of a cut chunk decompresses to,
    and the chunk's declared uncompressed size; None if that size is over the limit. Not
    CRC-checked (the CRC covers bytes that are gone)."""
    _start, _end, usize, _crc = CHUNK_HEADER.unpack_from(body, 0)
    c = RecordCursor(body, CHUNK_COMPRESSION_AT)
    comp = c.string()
    c.u8()
    if usize > max_chunk_bytes:
        return None
    data = inflate(comp, memoryview(body)[c.pos:], usize, prefix=True)[:usize]
    return data[:whole_records_end(data)], usize


def message_positions(
    data: bytes,
    on_schema: Callable[[RecordCursor], None],
    on_channel: Callable[[RecordCursor], None],
) -> list[int]:
    """Offsets of the message records of a run of records (a decompressed chunk); its schema
    and channel records are handed to ``on_schema`` / ``on_channel`` on the way. The walk must
    land exactly on the end."""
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
                (on_schema if op == schema else on_channel)(RecordCursor(data, pos + 9, end))
            pos += 9 + length
    except struct.error as e:
        raise RecordDamage(f"record header cut at byte {pos} of {n}") from e
    if pos != n:
        raise RecordDamage(f"the last record runs past the chunk end ({pos} > {n})")
    return msg_pos


@dataclass
class MessageColumns:
    """The fixed fields of a run of message records, one entry per message (file order)."""

    buf: np.ndarray  # the records' bytes, uint8
    times: np.ndarray  # log time, u8
    starts: np.ndarray  # payload offsets into ``buf``
    lens: np.ndarray  # payload lengths
    # channel id -> indexes of its messages (file order kept), channels in ascending id
    by_channel: list[tuple[int, np.ndarray]]


def message_columns(data: bytes, msg_pos: list[int]) -> MessageColumns:
    """Gather the channel id, log time and payload of the message records at ``msg_pos``
    (from :func:`message_positions`) and group them by channel."""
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
    groups = [(int(sc[a]), order[a:b])
              for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True)]
    return MessageColumns(buf, times, starts, plen, groups)
