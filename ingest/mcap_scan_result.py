"""What one pass over an MCAP file recovered (:class:`RecordingScan`), before any judgement.

Plain data, filled by the record walk (:mod:`ingest.mcap_walk`) and judged by
:func:`ingest.reader.read_recording`: no I/O and no policy here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ingest.types import TopicArrays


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
    damaged_metadata: list[str] = field(default_factory=list)  # notes of records lost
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
    n_beyond_int64: int = 0  # messages dropped for a log time past 2262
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
