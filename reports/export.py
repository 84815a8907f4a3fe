"""Export a recording with its TSC segmentation as Foxglove-viewable channels.

The export is a copy of the original MCAP file (every schema, channel, message with its
log/publish time and sequence, metadata and attachment record, unchanged) plus two JSON
channels that Foxglove shows without configuration:

- ``/tsc/segments`` (``foxglove.Log``): one message at each segment start, so the Log panel
  lists the segments and the playhead shows the current one;
- ``/tsc/transitions`` (``foxglove.SceneUpdate``): at each kept transition state, one entity
  per arm with a sphere at the tool tip, coloured by transition cluster, in the frame of the
  arm's ``measured_cp`` pose so it lands on the pose shown by the 3D panel.

:func:`write_export` takes plain rows and does only the MCAP work; :func:`export_procedure`
fetches the rows of a procedure from the warehouse and the lake.
"""

from __future__ import annotations

import heapq
import json
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from ingest.atomic import atomic_output
from reports.colors import cluster_rgba
from schemas import foxglove as fg
from schemas.lake import FRAME
from schemas.topics import JSON_ENCODING, JSONSCHEMA_ENCODING, MEASURED_CP, PATIENT_ARMS, arm_column
from schemas.warehouse import TRANSITION_KEPT

DEFAULT_FRAME_ID = "world"
DEFAULT_SPHERE_DIAMETER_M = 0.006  # a few mm: visible next to a tool tip, not hiding it
LOG_NAME = "tsc"


class ExportError(Exception):
    """The export cannot be written (bad source, destination, or procedure)."""


@dataclass(frozen=True)
class SegmentMark:
    """One segment of the procedure (a row of the warehouse ``segments`` table)."""

    segment_index: int
    start_ns: int
    end_ns: int
    start_cluster_id: int | None = None
    end_cluster_id: int | None = None
    duration_s: float | None = None


@dataclass(frozen=True)
class TransitionMark:
    """One kept transition state and the tool-tip position of each arm at its frame."""

    t_ns: int
    cluster_id: int | None
    frame: int = -1
    t_s: float | None = None
    status: str = TRANSITION_KEPT
    positions: Mapping[str, tuple[float, float, float]] = field(default_factory=dict)


@dataclass
class ExportSummary:
    """What :func:`write_export` wrote."""

    path: Path
    n_messages_copied: int = 0
    n_schemas_copied: int = 0
    n_channels_copied: int = 0
    n_metadata_copied: int = 0
    n_attachments_copied: int = 0
    n_segment_logs: int = 0
    n_transition_updates: int = 0
    source_note: str = ""  # non-empty when the source could not be read to its end


def _segment_text(seg: SegmentMark, n_segments: int) -> str:
    a, b = seg.start_cluster_id, seg.end_cluster_id
    after = "start" if a is None else f"transition cluster {a}"
    until = "end" if b is None else f"transition cluster {b}"
    dur = "" if seg.duration_s is None else f", {seg.duration_s:.2f} s"
    return f"segment {seg.segment_index + 1}/{n_segments}: {after} -> {until}{dur}"


def segment_log_messages(
    segments: Sequence[SegmentMark], model_id: str = ""
) -> list[tuple[int, dict]]:
    """``(log_time_ns, foxglove.Log dict)`` at the start of each segment."""
    out = []
    for seg in sorted(segments, key=lambda s: s.segment_index):
        out.append((int(seg.start_ns), {
            "timestamp": fg.stamp(seg.start_ns),
            "level": fg.LOG_LEVEL_INFO,
            "message": _segment_text(seg, len(segments)),
            "name": LOG_NAME,
            # Foxglove shows file:line beside each entry; the model and segment index are what
            # a reader needs to find the row in the warehouse.
            "file": model_id,
            "line": int(seg.segment_index),
        }))
    return out


def transition_scene_updates(
    transitions: Sequence[TransitionMark],
    frame_ids: Mapping[str, str],
    *,
    lifetime_s: float = 0.0,
    sphere_diameter_m: float = DEFAULT_SPHERE_DIAMETER_M,
) -> list[tuple[int, dict]]:
    """``(log_time_ns, foxglove.SceneUpdate dict)`` at each kept transition state.

    One entity per arm (entities carry a single ``frame_id``, and the arms' poses may be in
    different frames). ``lifetime_s=0`` keeps every marker visible, so the scene accumulates
    the transition states like the paper's Figs. 6-9.
    """
    out = []
    lifetime = fg.stamp(round(lifetime_s * 1e9))
    kept = [t for t in transitions if t.status == TRANSITION_KEPT]
    for k, tr in enumerate(sorted(kept, key=lambda t: t.t_ns)):
        r, g, b, a = cluster_rgba(tr.cluster_id, alpha=0.9)
        entities = []
        for arm, pos in sorted(tr.positions.items()):
            x, y, z = (float(v) for v in pos)
            if not all(map(_finite, (x, y, z))):
                continue
            meta = {
                "cluster_id": "" if tr.cluster_id is None else str(tr.cluster_id),
                "arm": arm,
                "frame": str(tr.frame),
                "t_s": "" if tr.t_s is None else f"{tr.t_s:.3f}",
            }
            entities.append({
                "timestamp": fg.stamp(tr.t_ns),
                "frame_id": frame_ids.get(arm, DEFAULT_FRAME_ID),
                "id": f"transition-{k}-{arm}",
                "lifetime": lifetime,
                "frame_locked": False,
                "metadata": [{"key": key, "value": v} for key, v in meta.items()],
                "arrows": [],
                "cubes": [],
                "spheres": [{
                    "pose": {
                        "position": {"x": x, "y": y, "z": z},
                        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    },
                    "size": {"x": sphere_diameter_m, "y": sphere_diameter_m,
                             "z": sphere_diameter_m},
                    "color": {"r": r, "g": g, "b": b, "a": a},
                }],
                "cylinders": [],
                "lines": [],
                "triangles": [],
                "texts": [],
                "models": [],
            })
        if entities:
            out.append((int(tr.t_ns), {"deletions": [], "entities": entities}))
    return out


def _finite(v: float) -> bool:
    return v == v and v not in (float("inf"), float("-inf"))


def _records(src: Path, note: list[str]) -> Iterator[object]:
    """Records of ``src`` in file order (chunks expanded); stops at damage, noting why."""
    try:
        with open(src, "rb") as fh:
            try:
                yield from StreamReader(fh, validate_crcs=True).records
            except Exception as e:  # noqa: BLE001 - damage shows as many exception types
                # A truncated or damaged recording (ingested as `salvaged`): the copy keeps
                # what precedes the damage, as ingestion did. (CRC, zstd/lz4, struct errors.)
                note.append(f"source read stopped early: {type(e).__name__}: {e}")
    except OSError as e:
        raise ExportError(f"{src}: cannot open the original recording: {e}") from e


def pose_frame_ids(src: str | os.PathLike[str], arms: Sequence[str]) -> dict[str, str]:
    """``header.frame_id`` of the first ``/ARM/measured_cp`` message of each arm in ``src``.

    Arms without a decodable pose message are left out (callers fall back to "world").
    """
    from mcap_ros2.decoder import DecoderFactory

    wanted = {MEASURED_CP.topic(arm): arm for arm in arms}
    found: dict[str, str] = {}
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    factory = DecoderFactory()
    for record in _records(Path(src), []):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            ch = channels.get(record.channel_id)
            if ch is None or ch.topic not in wanted or wanted[ch.topic] in found:
                continue
            try:
                if ch.message_encoding == JSON_ENCODING:
                    frame_id = json.loads(record.data)["header"]["frame_id"]
                else:
                    decode = factory.decoder_for(ch.message_encoding, schemas.get(ch.schema_id))
                    if decode is None:
                        continue
                    frame_id = decode(record.data).header.frame_id
            except Exception:  # noqa: BLE001 - an undecodable pose just means "no frame"
                continue
            if isinstance(frame_id, str) and frame_id:
                found[wanted[ch.topic]] = frame_id
            if len(found) == len(wanted):
                break
    return found


def write_export(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    segments: Sequence[SegmentMark],
    transitions: Sequence[TransitionMark],
    *,
    model_id: str = "",
    frame_ids: Mapping[str, str] | None = None,
    lifetime_s: float = 0.0,
    sphere_diameter_m: float = DEFAULT_SPHERE_DIAMETER_M,
) -> ExportSummary:
    """Copy ``src`` to ``dst`` (atomically) adding the ``/tsc/*`` Foxglove channels."""
    src, dst = Path(src), Path(dst)
    if not src.is_file():
        raise ExportError(f"{src}: original recording not found")
    if dst.exists() and dst.resolve() == src.resolve():
        raise ExportError(f"{dst}: the export would overwrite the original recording")
    if not dst.parent.is_dir():
        raise ExportError(f"{dst.parent}: output directory does not exist")
    if frame_ids is None:
        arms = sorted({arm for t in transitions for arm in t.positions})
        frame_ids = pose_frame_ids(src, arms) if arms else {}

    added: list[tuple[int, int, str, dict]] = []  # (log_time, order, topic, message)
    for t, msg in segment_log_messages(segments, model_id):
        added.append((t, len(added), fg.TSC_SEGMENTS_TOPIC, msg))
    for t, msg in transition_scene_updates(
        transitions, frame_ids, lifetime_s=lifetime_s, sphere_diameter_m=sphere_diameter_m
    ):
        added.append((t, len(added), fg.TSC_TRANSITIONS_TOPIC, msg))
    heapq.heapify(added)

    summary = ExportSummary(path=dst)
    note: list[str] = []
    with atomic_output(dst) as out:
        _copy_with_added(src, out, added, summary, note)
    summary.source_note = "; ".join(note)
    return summary


def _copy_with_added(
    src: Path,
    out: Any,
    added: list[tuple[int, int, str, dict]],
    summary: ExportSummary,
    note: list[str],
) -> None:
    copier = _Copier(src, out, added, summary)
    for record in _records(src, note):
        copier.copy(record)
    if copier.writer is None:
        raise ExportError(f"{src}: not a readable MCAP file ({'; '.join(note) or 'no header'})")
    copier.emit_added_until(copier.writer, None)
    copier.writer.finish()


class _Copier:
    """The records of the original, written again (ids renumbered by the new writer), with the
    ``added`` messages (a heap by log time) interleaved."""

    def __init__(self, src: Path, out: Any, added: list[tuple[int, int, str, dict]],
                 summary: ExportSummary) -> None:
        self.src, self.out, self.added, self.summary = src, out, added, summary
        self.writer: Writer | None = None
        self.schema_map: dict[int, int] = {0: 0}
        self.channel_map: dict[int, int] = {}
        self.new_channels: dict[str, int] = {}

    def _start(self, profile: str = "", library: str = "") -> Writer:
        w = Writer(self.out, compression=CompressionType.ZSTD)
        w.start(profile=profile, library=library or "tsc-pipeline export")
        return w

    def emit_added_until(self, w: Writer, t_ns: int | None) -> None:
        # Added messages are interleaved in log-time order so that a reader that plays the
        # file front to back (no index) still sees each one at its time.
        while self.added and (t_ns is None or self.added[0][0] <= t_ns):
            t, _, topic, msg = heapq.heappop(self.added)
            if topic not in self.new_channels:
                name, schema = (
                    (fg.LOG_SCHEMA_NAME, fg.LOG_JSON_SCHEMA)
                    if topic == fg.TSC_SEGMENTS_TOPIC
                    else (fg.SCENE_UPDATE_SCHEMA_NAME, fg.SCENE_UPDATE_JSON_SCHEMA)
                )
                sid = w.register_schema(name, JSONSCHEMA_ENCODING, fg.schema_bytes(schema))
                self.new_channels[topic] = w.register_channel(topic, JSON_ENCODING, sid)
            data = json.dumps(msg, separators=(",", ":")).encode()
            w.add_message(self.new_channels[topic], log_time=t, data=data, publish_time=t)
            if topic == fg.TSC_SEGMENTS_TOPIC:
                self.summary.n_segment_logs += 1
            else:
                self.summary.n_transition_updates += 1

    def copy(self, record: Any) -> None:
        """One record of the original."""
        if isinstance(record, Header):
            if self.writer is None:
                self.writer = self._start(record.profile, record.library)
            return
        if self.writer is None:  # no header record: cannot happen for a file StreamReader accepts
            self.writer = self._start()
        writer, summary = self.writer, self.summary
        if isinstance(record, Schema):
            if record.id not in self.schema_map:  # summary sections repeat schemas
                self.schema_map[record.id] = writer.register_schema(record.name, record.encoding,
                                                                 record.data)
                summary.n_schemas_copied += 1
        elif isinstance(record, Channel):
            self._channel(writer, record)
        elif isinstance(record, Message):
            self._message(writer, record)
        elif isinstance(record, Metadata):
            writer.add_metadata(record.name, dict(record.metadata))
            summary.n_metadata_copied += 1
        elif isinstance(record, Attachment):
            writer.add_attachment(
                create_time=record.create_time, log_time=record.log_time, name=record.name,
                media_type=record.media_type, data=record.data,
            )
            summary.n_attachments_copied += 1
        # Chunk/index/statistics/summary records are rebuilt by the writer.

    def _channel(self, writer: Writer, record: Channel) -> None:
        if record.id in self.channel_map:
            return
        if record.schema_id not in self.schema_map:
            raise ExportError(
                f"{self.src}: channel {record.topic!r} refers to unknown schema {record.schema_id}"
            )
        self.channel_map[record.id] = writer.register_channel(
            record.topic, record.message_encoding, self.schema_map[record.schema_id],
            dict(record.metadata),
        )
        self.summary.n_channels_copied += 1

    def _message(self, writer: Writer, record: Message) -> None:
        if record.channel_id not in self.channel_map:
            raise ExportError(f"{self.src}: message on unknown channel {record.channel_id}")
        self.emit_added_until(writer, record.log_time)
        writer.add_message(
            self.channel_map[record.channel_id], log_time=record.log_time, data=record.data,
            publish_time=record.publish_time, sequence=record.sequence,
        )
        self.summary.n_messages_copied += 1


# --- from the warehouse and the lake --------------------------------------------------------


def positions_at_frames(
    kinematics: Any, frames: Sequence[int], arms: Sequence[str] = PATIENT_ARMS
) -> list[dict[str, tuple[float, float, float]]]:
    """Per requested lake frame, ``{arm: (x, y, z)}`` of the arms with a finite position there
    (``kinematics`` is a lake kinematics table; unknown frames give ``{}``)."""
    import numpy as np

    lake_frames = kinematics.column(FRAME).to_numpy()
    order = np.argsort(lake_frames, kind="stable")
    sorted_frames = lake_frames[order]
    cols = {}
    for arm in arms:
        names = [arm_column(arm, s) for s in ("x", "y", "z")]
        if all(n in kinematics.column_names for n in names):
            cols[arm] = np.stack([kinematics.column(n).to_numpy(zero_copy_only=False)
                                  .astype(float) for n in names], axis=1)
    out: list[dict[str, tuple[float, float, float]]] = []
    for f in frames:
        k = int(np.searchsorted(sorted_frames, int(f)))
        pos: dict[str, tuple[float, float, float]] = {}
        if k < len(sorted_frames) and sorted_frames[k] == int(f):
            row = order[k]
            for arm, xyz in cols.items():
                p = xyz[row]
                if np.all(np.isfinite(p)):
                    pos[arm] = (float(p[0]), float(p[1]), float(p[2]))
        out.append(pos)
    return out


def export_procedure(
    procedure_id: str,
    out: str | os.PathLike[str],
    data_root: str | os.PathLike[str],
    *,
    lifetime_s: float = 0.0,
    wait_s: float = 30.0,
) -> ExportSummary:
    """Export ``procedure_id``'s original recording with its current segmentation added."""
    import warehouse
    from ingest import lake
    from warehouse import reads

    with warehouse.reader(data_root, wait_s=wait_s) as con:
        proc = reads.procedure_row(con, procedure_id)
        if proc is None:
            raise ExportError(f"procedure {procedure_id!r} is not in the warehouse of "
                              f"{data_root}")
        task = str(proc["task"])
        model = warehouse.current_model(con, task)
        if model is None:
            raise ExportError(f"procedure {procedure_id!r}: task {task!r} has no current model")
        model_id = str(model["model_id"])
        segs = reads.model_segments(con, model_id, procedure_id)
        trans = reads.model_transitions(con, model_id, procedure_id)
    if not segs:
        raise ExportError(
            f"procedure {procedure_id!r} has no segments under the current model {model_id} "
            "(segment it first: tsc-pipeline segment FILE.mcap)")
    if not proc.get("source_uri"):
        raise ExportError(f"procedure {procedure_id!r}: no source_uri recorded")
    kept = [t for t in trans if t["status"] == TRANSITION_KEPT]
    try:
        kin = lake.read_kinematics(data_root, task, procedure_id)
        positions = positions_at_frames(kin, [int(t["frame"]) for t in kept])
    except FileNotFoundError:
        positions = [{} for _ in kept]  # segments still exported; no markers without poses
    marks = [TransitionMark(int(t["t_ns"]), t["cluster_id"], frame=int(t["frame"]),
                            t_s=float(t["t_s"]), status=TRANSITION_KEPT, positions=p)
             for t, p in zip(kept, positions, strict=True)]
    seg_marks = [SegmentMark(int(s["segment_index"]), int(s["start_ns"]), int(s["end_ns"]),
                             s["start_cluster_id"], s["end_cluster_id"], s["duration_s"])
                 for s in segs]
    return write_export(proc["source_uri"], out, seg_marks, marks, model_id=model_id,
                        lifetime_s=lifetime_s)
