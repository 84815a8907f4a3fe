"""One pass over an MCAP file, record by record: everything readable, plus what was damaged.

:func:`scan_recording` opens the file, rejects what is not MCAP at all, reads the summary and
runs the record walk. The pass is built of small parts, each its own module:

* :mod:`ingest.mcap_scan_result`: what a scan recovered (:class:`RecordingScan`,
  :class:`ChannelInfo`), before any accept/reject decision;
* :mod:`ingest.mcap_damage`: which exceptions count as damage (and not as a bug), stated once
  as data (:data:`DAMAGE_ERRORS`, :data:`SCHEMA_ERRORS`, :data:`MESSAGE_ERRORS`), and the
  losses a finished scan reports;
* :mod:`ingest.mcap_chunk`: a chunk's bytes: bounded decompression and CRC check, the prefix
  of a cut chunk, message records located and their fields gathered with numpy;
* :mod:`ingest.mcap_channels`: schemas and channels, and each contract channel's messages
  decoded (in bulk by :mod:`ingest.cdr`, else by ``mcap_ros2`` or :mod:`json`) into topic
  arrays;
* :mod:`ingest.mcap_walk`: the walk over the top-level records (one linear pass, sha256 from
  the same bytes) and the salvage of each kind of damage, helped by a sound summary
  (:mod:`ingest.mcap_summary`) but never needing one.

The names other modules use (the scan, its results, the limits and the damage policy) are
importable from here.
"""

from __future__ import annotations

import os

from ingest.mcap_damage import DAMAGE_ERRORS, MESSAGE_ERRORS, SCHEMA_ERRORS
from ingest.mcap_records import MAGIC
from ingest.mcap_scan_result import ChannelInfo, RecordingScan
from ingest.mcap_summary import read_summary
from ingest.mcap_walk import RecordWalk
from ingest.types import RecordingRejected

__all__ = [
    "DAMAGE_ERRORS",
    "DEFAULT_MAX_CHUNK_BYTES",
    "DEFAULT_MAX_RECORD_BYTES",
    "MESSAGE_ERRORS",
    "SCHEMA_ERRORS",
    "ChannelInfo",
    "RecordingScan",
    "scan_recording",
]

DEFAULT_MAX_CHUNK_BYTES = 256 * 1024 * 1024
DEFAULT_MAX_RECORD_BYTES = 512 * 1024 * 1024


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
        try:
            summary = read_summary(fh, size, max_record_bytes)
            fh.seek(0)
            walk = RecordWalk(source, size, summary, decoder=decoder,
                              max_chunk_bytes=max_chunk_bytes, max_record_bytes=max_record_bytes)
            return walk.run(fh)
        except OSError as e:
            raise RecordingRejected(source, "unreadable", f"read failed: {e}") from e
