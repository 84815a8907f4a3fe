"""Data passed between the reader, the aligner and the lake (no I/O here)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class RecordingRejected(Exception):
    """A recording that cannot be used. ``reason`` is one of schemas.warehouse.REJECTION_REASONS."""

    def __init__(self, source: str, reason: str, message: str):
        self.source = source
        self.reason = reason
        self.message = message
        super().__init__(f"{source}: {reason}: {message}")


@dataclass
class TopicArrays:
    """All samples of one contract topic, in log-time order as read (not yet cleaned)."""

    topic: str
    log_time_ns: np.ndarray  # int64, shape (n,)
    values: dict[str, np.ndarray]  # Field.suffix -> shape (n,) (float64, bool, or object for str)


@dataclass
class RecordingData:
    """What the reader recovered from one MCAP file."""

    source_uri: str
    sha256: str  # lowercase hex of the file's bytes
    metadata: dict[str, str]  # the `procedure` metadata record (may be empty)
    topics: dict[str, TopicArrays]  # concrete topic name -> samples
    status: str = "ok"  # "ok" | "salvaged"
    salvage_note: str = ""  # why salvaged: "truncated after N messages", "damaged chunk ..."
    n_messages: int = 0  # contract-topic messages decoded
    ignored_topics: list[str] = field(default_factory=list)
