"""Read one contract MCAP recording into per-topic numpy arrays, fast and defensively.

Built along MCAP's own seams, as the ``mcap`` library is:

* :mod:`ingest.mcap_records`: the framing (magic, :class:`~ingest.mcap_records.Opcode`,
  record and chunk headers, strict reads over a record body);
* :mod:`ingest.mcap_summary`: the summary section (chunk index, statistics), used when sound;
* :mod:`ingest.mcap_scan`: :func:`scan_recording`, the one pass over the file, made of the
  record walk and its salvage policy (:mod:`ingest.mcap_walk`: what is kept, what is damage),
  a chunk's bytes (:mod:`ingest.mcap_chunk`), the channels' decoding
  (:mod:`ingest.mcap_channels`) and the exceptions that count as damage, stated as data
  (:mod:`ingest.mcap_damage`);
* :mod:`ingest.message_decoding` (and :mod:`ingest.cdr`, the bulk CDR decoder): payloads to
  per-topic arrays, one decoder per message encoding;
* here: :func:`read_recording`, the judgement of a scan: read (``ok`` or ``salvaged``) or
  rejected with a reason.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from ingest.mcap_records import MAGIC
from ingest.mcap_scan import (
    DEFAULT_MAX_CHUNK_BYTES,
    DEFAULT_MAX_RECORD_BYTES,
    ChannelInfo,
    RecordingScan,
    scan_recording,
)
from ingest.types import RecordingData, RecordingRejected
from schemas.topics import MEASURED_CP, PROCEDURE_METADATA_NAME, parse_topic

__all__ = [
    "DEFAULT_MAX_CHUNK_BYTES",
    "DEFAULT_MAX_RECORD_BYTES",
    "MAGIC",
    "ChannelInfo",
    "RecordingScan",
    "file_sha256",
    "read_recording",
    "scan_recording",
]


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
    has_pose = any(
        parse_topic(t)[0] is MEASURED_CP and len(ta.log_time_ns) > 0
        for t, ta in scan.topics.items()
    )
    if not has_pose:
        raise _rejection_without_pose(scan)
    if require_task and not scan.metadata.get("task"):
        where = (
            f"the {PROCEDURE_METADATA_NAME!r} metadata record has no 'task'"
            if PROCEDURE_METADATA_NAME in scan.metadata_names
            else f"no {PROCEDURE_METADATA_NAME!r} metadata record"
        )
        # A damaged metadata record is dropped by the walk: say so, it is why there is none.
        damage = "; ".join(scan.damaged_metadata)
        raise RecordingRejected(source, "missing_task", f"{where}; give one with --task"
                                + (f" ({damage})" if damage else ""))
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


def _rejection_without_pose(scan: RecordingScan) -> RecordingRejected:
    """Why a file with no pose message is rejected, most specific reason first."""
    source = scan.source_uri
    note = "; ".join(scan.damage + scan.notes)
    # damage other than a clean cut at the end (a truncated file is only "salvaged")
    damaged = bool(scan.damaged_chunks or scan.n_undecodable or
                   len(scan.damage) > int(scan.truncated))
    if scan.too_large:
        return RecordingRejected(source, "too_large", note)
    bad_pose = {t: n for t, n in scan.bad_schemas.items()
                if parse_topic(t) and parse_topic(t)[0] is MEASURED_CP}
    if bad_pose:
        topic, name = next(iter(bad_pose.items()))
        return RecordingRejected(
            source, "bad_schema",
            f"no pose message decodable: {topic} has schema {name!r}, whose message "
            f"definition is not valid ROS 2 (fix the recorder's .msg text); {note}",
        )
    if scan.n_beyond_int64 and not scan.damaged_chunks:
        return RecordingRejected(source, "implausible_timestamps", note)
    if damaged:
        return RecordingRejected(source, "corrupt", note)
    if scan.n_read + sum(scan.partial_counts.values()) == 0:
        why = "no messages" + (f" ({note})" if note else "")
        return RecordingRejected(source, "no_messages", why)
    seen = sorted(scan.topic_counts)
    return RecordingRejected(
        source, "no_pose_topics",
        f"no {MEASURED_CP.pattern.format(arm='<ARM>')} messages; topics: {seen}"
        + (f" ({note})" if note else ""),
    )


def file_sha256(path: str | os.PathLike[str]) -> str:
    """Lowercase hex sha256 of a file, streamed."""
    with open(Path(path), "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()
