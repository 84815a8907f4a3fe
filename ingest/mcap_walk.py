"""The record walk: one linear pass over an MCAP file's top-level records, and what it does
about each kind of damage.

One pass in file order: at most one chunk is held decompressed at a time, and the file's
sha256 is computed from the same bytes. A sound summary (:mod:`ingest.mcap_summary`) is used
but never required: its chunk index repairs a damaged chunk header or says where to resume
after a damaged record. Files without a summary, truncated files and files with a damaged
summary read the same way.

Damage is handled per record: record lengths are checked against the bytes left in the file
and against ``max_record_bytes``, a chunk is opened by :mod:`ingest.mcap_chunk` (bounded, CRC
checked) and its records read by :class:`~ingest.mcap_channels.ChannelDecoders`. A damaged
chunk is skipped and reported; a truncated file keeps everything before the cut (and what the
cut chunk's prefix holds). Only :data:`~ingest.mcap_damage.DAMAGE_ERRORS` are caught.
"""

from __future__ import annotations

import hashlib
from typing import IO

from ingest.mcap_channels import ChannelDecoders
from ingest.mcap_chunk import ChunkTooLarge, chunk_records, cut_chunk_records
from ingest.mcap_damage import DAMAGE_ERRORS, account_losses
from ingest.mcap_records import (
    CHUNK_HEADER,
    MAGIC,
    RECORD_HEADER,
    RECORD_HEADER_SIZE,
    Opcode,
    RecordCursor,
    parse_statistics,
    record_name,
)
from ingest.mcap_scan_result import RecordingScan
from ingest.mcap_summary import Summary
from schemas.topics import PROCEDURE_METADATA_NAME

_LOOSE_BATCH_BYTES = 4 * 1024 * 1024  # messages outside chunks are decoded in batches this big
# A file's chunks together may decompress to at most this many times its size (or one chunk's
# limit, for a small file). Real recordings decompress 2-2.5x (JIGSAWS through the importer);
# 16 chunks of one repeated record (390 KB) decompressed to 4 GiB, 40 M messages, 7.4 GB of
# memory, each chunk under the per-chunk limit.
INFLATION_LIMIT = 100

# The records the walk reads; every other one (indexes, attachments, unknown) is stepped over.
_NEEDED = frozenset({Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL,
                     Opcode.MESSAGE, Opcode.CHUNK, Opcode.METADATA, Opcode.STATISTICS})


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


class RecordWalk:
    """One pass over one file (``size`` bytes, its ``summary`` already read): :meth:`run`
    returns the :class:`RecordingScan`."""

    def __init__(self, source: str, size: int, summary: Summary, *, decoder: str,
                 max_chunk_bytes: int, max_record_bytes: int):
        self.scan = RecordingScan(source_uri=source, sha256="", size=size)
        self.max_chunk_bytes = max_chunk_bytes
        self.max_record_bytes = max_record_bytes
        # a sound summary's chunk index lets a damaged record header not end the pass; a
        # missing or damaged summary just means none
        self.summary = summary
        self.scan.notes.extend(summary.notes)
        # a summary's copies declare lost channels only when its CRC vouches for them: a
        # flipped byte in an unchecked copy could file one arm's poses under another
        self.channels = ChannelDecoders(
            self.scan, decoder, summary.expected_counts,
            (summary.schema_copies, summary.channel_copies) if summary.verified else None)
        self.loose = bytearray()
        self.chunk_index = 0
        self.inflate_left = max(max_chunk_bytes, INFLATION_LIMIT * size)

    # ------------------------------------------------------------------ top level
    def run(self, fh: IO[bytes]) -> RecordingScan:
        """Walk ``fh`` from byte 0 (its magic already checked by the caller) to the end."""
        scan = self.scan
        rd = _HashingReader(fh)
        rd.read(len(MAGIC))  # checked by the caller
        try:
            while self._step(rd):
                pass
        finally:
            scan.sha256 = rd.hexdigest()
        self._flush_loose()
        self.channels.finish()
        account_losses(scan, self.channels.decode_errors, self.summary.sound)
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
            if op == Opcode.METADATA:
                scan.damaged_metadata.append(scan.damage[-1])
        return True

    def _repair_chunk_header(
        self, at: int, op: int, length: int, left: int, name: str
    ) -> tuple[int, int, str]:
        """The summary's chunk index knows a chunk at ``at``: its length beats a damaged
        record header, when the summary CRC vouches for the index."""
        known = self.summary.chunk_lengths.get(at)
        header = RECORD_HEADER_SIZE
        if known is None or not self.summary.verified \
                or (op == Opcode.CHUNK and length == known - header) or known - header > left:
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
            self.channels.schema(c)
        elif op == Opcode.CHANNEL:
            self.channels.channel(c)
        elif op == Opcode.METADATA:
            name = c.string()
            data = c.string_map()
            self.scan.metadata_names.append(name)
            if name == PROCEDURE_METADATA_NAME:
                self.scan.metadata.update(data)
        elif op == Opcode.STATISTICS:
            self.scan.expected_messages, self.scan.expected_counts = parse_statistics(c)
        # everything else (indexes, attachments, data end, unknown opcodes) is not needed

    # ------------------------------------------------------------------ chunks
    def _chunk(self, body: bytes, at: int) -> None:
        self.chunk_index += 1
        self.scan.n_chunks += 1
        k = self.chunk_index
        try:
            usize = CHUNK_HEADER.unpack_from(body, 0)[2]
            if usize > self.inflate_left:
                raise ChunkTooLarge(
                    f"{usize} uncompressed bytes would take the file past "
                    f"{INFLATION_LIMIT}x its size decompressed (a compression bomb)")
            self.inflate_left -= usize  # charged before the CRC check: a bad chunk costs too
            data = chunk_records(body, self.max_chunk_bytes)
            self.channels.read_records(data)
        except DAMAGE_ERRORS as e:
            if isinstance(e, ChunkTooLarge):
                self.scan.too_large = True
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
            cut = cut_chunk_records(body, self.max_chunk_bytes)
            if cut is None:
                return ""
            records, usize = cut
            self._flush_loose()
            before = sum(self.scan.partial_counts.values())
            self.channels.read_records(records, self.scan.partial_counts)
        except DAMAGE_ERRORS as e:
            return f"nothing recovered from the cut chunk ({e}); messages after byte {at} lost"
        k = sum(self.scan.partial_counts.values()) - before
        return (f"{k} messages recovered from the first {len(records)} of the cut chunk's "
                f"{usize} uncompressed bytes, not CRC-checked; the rest lost")

    # ------------------------------------------------------------------ messages outside chunks
    def _flush_loose(self) -> None:
        if self.loose:
            data = bytes(self.loose)
            self.loose = bytearray()
            try:
                self.channels.read_records(data)
            except DAMAGE_ERRORS as e:
                self.scan.damage.append(f"messages outside chunks unreadable: {e}")

    def _loose_count(self) -> int:
        # only used for the truncation note; cheap enough on a <= 4 MiB buffer
        n, pos, data = 0, 0, self.loose
        while pos + RECORD_HEADER_SIZE <= len(data):
            n += 1
            pos += RECORD_HEADER_SIZE + RECORD_HEADER.unpack_from(data, pos)[1]
        return n
