"""Bounded chunk decompression, and the decompressed prefix of a chunk the file was cut inside.

:func:`inflate` never produces more than one byte past what the chunk header declares (a
compression bomb or a lying header shows as a length mismatch, never as an allocation). With
``prefix=True`` (a chunk the file was cut inside) a decoding error or the end of the input ends
the output instead of raising: streaming decompression yields whatever decoded before the cut.

* zstd: ``stream_reader`` yields whole blocks (at most 128 KiB of output each);
* lz4 frames: whole blocks (64 KiB by default; a block stored uncompressed byte by byte);
* uncompressed: every byte present.

:func:`ingest.mcap_records.whole_records_end` then says where the last complete MCAP record
of such a prefix ends, so the reader parses exactly the records that are wholly in it.
"""

from __future__ import annotations

import lz4.frame
import zstandard

_LZ4_STEP = 1 << 16  # prefix mode feeds lz4 this many input bytes at a time


class InflateError(ValueError):
    """The compressed bytes cannot be decoded (or the compression is unknown)."""


def _zstd(raw: memoryview, limit: int, prefix: bool) -> list[bytes]:
    # stream_reader honours our bound; ZstdDecompressor.decompress would trust the frame
    # header's content size and allocate whatever it claims
    rd = zstandard.ZstdDecompressor().stream_reader(raw, read_across_frames=True)
    parts: list[bytes] = []
    got = 0
    try:
        while got < limit:
            piece = rd.read(limit - got)
            if not piece:
                break
            parts.append(piece)
            got += len(piece)
    except zstandard.ZstdError:
        if not prefix:
            raise
    return parts


def _lz4(raw: memoryview, limit: int, prefix: bool) -> list[bytes]:
    d = lz4.frame.LZ4FrameDecompressor()
    step = _LZ4_STEP if prefix else max(len(raw), 1)
    parts: list[bytes] = []
    got = 0
    try:
        for i in range(0, len(raw), step):
            piece = d.decompress(bytes(raw[i:i + step]), max_length=limit - got)
            parts.append(piece)
            got += len(piece)
            if got >= limit or d.eof:
                break
    except RuntimeError as e:  # lz4 reports every decoding failure as RuntimeError
        if not prefix:
            raise InflateError(f"lz4: {e}") from e
    return parts


def inflate(comp: str, raw: memoryview | bytes, usize: int, *, prefix: bool = False) -> bytes:
    """Decompress ``raw`` (compression ``comp``: ``""``, ``zstd`` or ``lz4``) into at most
    ``usize + 1`` bytes: a result longer than ``usize`` means the header lied."""
    raw = memoryview(raw)
    limit = usize + 1
    if comp == "":
        return bytes(raw[:limit])
    if comp == "zstd":
        return b"".join(_zstd(raw, limit, prefix))
    if comp == "lz4":
        return b"".join(_lz4(raw, limit, prefix))
    raise InflateError(f"unsupported compression {comp!r}")

