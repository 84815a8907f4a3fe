"""A file's schemas and channels, and how each contract channel's messages become topic arrays.

:class:`ChannelDecoders` reads the Schema and Channel records, decides per contract channel how
its messages are decoded (``ChannelInfo.mode``: ``fast``, ``general``, ``json`` or ``ignore``,
with the reason), and decodes each run of message records (a chunk, or the messages outside
chunks) into per-topic accumulators. The contract's fixed-layout CDR messages are decoded in
bulk by :mod:`ingest.cdr`; anything the bulk decoder cannot prove well-formed (big-endian,
multi-joint JointState, other layouts) by ``mcap_ros2``'s general decoder (a fresh
``DecoderFactory`` per file: a shared one caches by schema id and mis-decodes across files),
JSON channels with :mod:`json` (:mod:`ingest.message_decoding`). A schema or a payload no
decoder can use drops those messages and says so; it is never an uncaught error.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from mcap.records import Schema as McapSchema
from mcap_ros2.decoder import DecoderFactory

from ingest.cdr import FAST_DECODERS
from ingest.mcap_chunk import message_columns, message_positions
from ingest.mcap_damage import DAMAGE_ERRORS, MESSAGE_ERRORS, SCHEMA_ERRORS
from ingest.mcap_records import RecordCursor, RecordDamage
from ingest.mcap_scan_result import ChannelInfo, RecordingScan
from ingest.message_decoding import (
    TopicAccumulator,
    decode_cdr_messages,
    decode_json_messages,
    empty_values,
)
from ingest.msg_layout import layout_differs
from schemas.topics import (
    CDR_ENCODING,
    JSON_ENCODING,
    ROS2MSG_DEFINITIONS,
    ROS2MSG_SCHEMA_ENCODING,
    TopicSpec,
    parse_topic,
)


def _type_name(name: str) -> str:
    """``pkg/msg/Type`` and ROS 1 style ``pkg/Type`` name the same message."""
    return name.replace("/msg/", "/")


def _decoding_mode(
    topic: str, encoding: str, schema_id: int, schema: McapSchema | None, spec: TopicSpec,
    decoder: str,
) -> tuple[str, str]:
    """How a contract channel's messages are decoded (``ChannelInfo.mode``), and if they are
    ignored, why."""
    if encoding == JSON_ENCODING:
        return "json", ""
    if encoding != CDR_ENCODING:
        return "ignore", f"{topic}: unsupported message encoding {encoding!r}"
    if schema_id and schema is None:
        return "ignore", f"{topic}: channel refers to schema {schema_id}, never defined"
    if schema is None:
        return "ignore", f"{topic}: cdr channel without a schema"
    if schema.encoding != ROS2MSG_SCHEMA_ENCODING:
        return "ignore", f"{topic}: cdr channel with {schema.encoding!r} schema"
    if _type_name(schema.name) != _type_name(spec.ros_type):
        return "ignore", f"{topic}: type {schema.name!r}, the contract says {spec.ros_type!r}"
    if decoder == "fast" and (why := _layout_differs(spec, schema)):
        # the bulk decoder's fixed offsets would read other fields: decode by the text
        return "general", (f"{topic}: schema {schema.name!r} not in the standard layout "
                           f"({why}): decoded by its definition")
    return ("fast" if decoder == "fast" else "general"), ""


def _layout_differs(spec: TopicSpec, schema: McapSchema) -> str | None:
    try:
        text = bytes(schema.data).decode("utf-8")
    except UnicodeDecodeError:
        return None  # says nothing about the layout (mcap_ros2 reports it where it needs it)
    return layout_differs(spec.ros_type, text, ROS2MSG_DEFINITIONS[spec.ros_type])


class ChannelDecoders:
    """The schemas and channels of one file and the decoders of its contract channels; fills
    ``scan`` (channels, counts, topics, notes, damage) as records are read.

    ``decoder`` is ``fast`` or ``general`` (every CDR message with mcap_ros2);
    ``expected_counts`` (channel id -> messages, from a sound summary) sizes each topic's
    arrays up front; ``summary_copies`` (the Schema and Channel record bodies, by id, of a
    summary whose CRC was checked) declare a channel whose messages arrive without its own
    record (lost with a damaged chunk); every other channel keeps its own record.
    """

    def __init__(self, scan: RecordingScan, decoder: str, expected_counts: dict[int, int],
                 summary_copies: tuple[dict[int, bytes], dict[int, bytes]] | None = None):
        self.scan = scan
        self.schema_copies, self.channel_copies = summary_copies or ({}, {})
        self.decoder = decoder
        self.expected_counts = expected_counts
        self.schemas: dict[int, McapSchema] = {}
        self.accs: dict[str, TopicAccumulator] = {}
        self.chan_spec: dict[int, tuple[TopicSpec, str | None]] = {}
        self.fast: dict[int, Callable] = {}
        self.general: dict[int, Callable | None] = {}
        self.factory = DecoderFactory()  # fresh per file, on purpose
        self.decode_errors: dict[int, BaseException] = {}  # channel id -> first message error

    # ------------------------------------------------------------------ schemas/channels
    def schema(self, c: RecordCursor) -> None:
        """A Schema record's body."""
        sid = c.u2()
        name = c.string()
        enc = c.string()
        data = c.take(c.u4())
        if sid == 0:
            raise RecordDamage("schema id 0 is reserved")
        # the summary repeats schemas; the first definition wins
        self.schemas.setdefault(sid, McapSchema(id=sid, name=name, encoding=enc, data=data))

    def channel(self, c: RecordCursor) -> None:
        """A Channel record's body: declared in ``scan.channels``, and if it is a contract
        topic, how its messages are decoded."""
        cid = c.u2()
        sid = c.u2()
        topic = c.string()
        enc = c.string()
        c.string_map()
        if cid in self.scan.channels:
            return
        ch = ChannelInfo(cid, topic, enc, sid)
        self.scan.channels[cid] = ch
        schema = self.schemas.get(sid) if sid else None
        if schema is not None:
            ch.schema_name, ch.schema_encoding = schema.name, schema.encoding
        parsed = parse_topic(topic)
        if parsed is None:
            return
        spec, arm = parsed
        ch.mode, ch.note = _decoding_mode(topic, enc, sid, schema, spec, self.decoder)
        if ch.mode == "fast":
            self.fast[cid] = FAST_DECODERS[spec.ros_type]
        if ch.note:
            self.scan.notes.append(f"ignored {ch.note}" if ch.mode == "ignore" else ch.note)
        if ch.mode != "ignore":
            self.chan_spec[cid] = (spec, arm)
            if topic not in self.accs:
                self.accs[topic] = TopicAccumulator(
                    topic, spec, self.expected_counts.get(cid, 0))

    # ------------------------------------------------------------------ messages
    def read_records(self, data: bytes, counts: dict[int, int] | None = None) -> None:
        """Walk a run of records (a decompressed chunk); decode its messages per channel.
        ``counts`` (channel id -> messages) defaults to ``scan.message_counts``."""
        msg_pos = message_positions(data, self._one_record(self.schema, "Schema record in a chunk"),
                                    self._one_record(self.channel, "Channel record in a chunk"))
        if not msg_pos:
            return
        cols = message_columns(data, msg_pos)
        if counts is None:
            counts = self.scan.message_counts
        for cid, idx in cols.by_channel:
            counts[cid] = counts.get(cid, 0) + len(idx)
            if cid not in self.scan.channels and cid in self.channel_copies:
                self._declare_from_summary(cid)
            if cid not in self.chan_spec:
                if cid not in self.scan.channels:
                    self.scan.damage.append(
                        f"{len(idx)} messages on undeclared channel {cid} ignored"
                    )
                continue
            idx = self._within_int64(cid, cols.times, idx)  # only what the product decodes
            self._decode(cid, cols.buf, data, cols.times[idx].astype(np.int64),
                         cols.starts[idx], cols.lens[idx])

    def _declare_from_summary(self, cid: int) -> None:
        """Declare channel ``cid`` (and its schema, if undefined) from the summary's copy: a
        message on a channel no record declared means that record was lost (the chunk
        holding it was damaged). Only that channel: every other keeps its own record."""
        channel = self.channel_copies[cid]
        sid = int.from_bytes(channel[2:4], "little") if len(channel) >= 4 else 0
        schema = self.schema_copies.get(sid)
        if sid and sid not in self.schemas and schema is not None:
            self._one_record(self.schema, "Schema copy in the summary")(
                RecordCursor(schema, 0, len(schema)))
        self._one_record(self.channel, "Channel copy in the summary")(
            RecordCursor(channel, 0, len(channel)))
        if cid in self.scan.channels:
            self.scan.damage.append(f"channel {cid} ({self.scan.channels[cid].topic}) declared "
                                    "from the summary's copy (its own record was lost)")

    def _one_record(self, handler: Callable[[RecordCursor], None], what: str
                    ) -> Callable[[RecordCursor], None]:
        """``handler`` for one Schema or Channel record (``what``: which and where): one
        whose fields do not parse (a non-UTF-8 string in a checksummed chunk) is skipped
        alone, not with the whole chunk and the messages in it."""
        def handle(c: RecordCursor) -> None:
            try:
                handler(c)
            except DAMAGE_ERRORS as e:
                self.scan.damage.append(f"{what} unreadable, skipped: {e}")
        return handle

    def _within_int64(self, cid: int, times: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """``idx`` without the messages whose log time (u64 in the file) does not fit the
        lake's int64 nanoseconds (past the year 2262): dropped and noted, never wrapped to a
        time before 1970."""
        late = times[idx] > np.iinfo(np.int64).max
        if late.any():
            self.scan.n_beyond_int64 += int(late.sum())
            self.scan.damage.append(f"{int(late.sum())} messages on channel {cid} with a "
                                    "log time past 2262 (beyond int64 ns) dropped")
            idx = idx[~late]
        return idx

    def finish(self) -> None:
        """Hand every topic's arrays to ``scan.topics`` (each accumulator let go as it is)."""
        for topic in list(self.accs):
            self.scan.topics[topic] = self.accs.pop(topic).result()

    # ------------------------------------------------------------------ decoding
    def _decode(self, cid: int, buf: np.ndarray, data: bytes, t: np.ndarray,
                starts: np.ndarray, lens: np.ndarray) -> None:
        if self.scan.channels[cid].mode == "fast":
            self._decode_bulk(cid, buf, data, t, starts, lens)
        else:
            self._decode_one_by_one(cid, data, t, starts, lens)

    def _decode_bulk(self, cid: int, buf: np.ndarray, data: bytes, t: np.ndarray,
                     starts: np.ndarray, lens: np.ndarray) -> None:
        """The bulk CDR decoder; the rows it refuses go to the general decoder, in place."""
        scan = self.scan
        acc = self.accs[scan.channels[cid].topic]
        vals, ok = self.fast[cid](buf, starts, lens)
        n_ok = int(ok.sum())
        scan.n_fast += n_ok
        if n_ok == len(ok):
            acc.add(t, vals)
            scan.n_messages += n_ok
            return
        rest = np.flatnonzero(~ok)
        gvals, gok = self._decode_general(cid, data, starts[rest], lens[rest])
        scan.n_general += int(gok.sum())
        for k in vals:
            vals[k][rest] = gvals[k]
        keep = ok.copy()
        keep[rest] = gok
        acc.add(t[keep], {k: v[keep] for k, v in vals.items()})
        scan.n_messages += int(keep.sum())
        scan.n_undecodable += int((~keep).sum())

    def _decode_one_by_one(self, cid: int, data: bytes, t: np.ndarray, starts: np.ndarray,
                           lens: np.ndarray) -> None:
        """A JSON channel, or a CDR channel read with the general decoder only."""
        scan = self.scan
        ch = scan.channels[cid]
        if ch.mode == "json":
            spec = self.chan_spec[cid][0]
            gvals, gok, err = decode_json_messages(spec, data, starts, lens, MESSAGE_ERRORS)
            self._note_message_error(cid, err)
            scan.n_json += int(gok.sum())
        else:
            gvals, gok = self._decode_general(cid, data, starts, lens)
            scan.n_general += int(gok.sum())
        self.accs[ch.topic].add(t[gok], {k: v[gok] for k, v in gvals.items()})
        scan.n_messages += int(gok.sum())
        scan.n_undecodable += int((~gok).sum())

    def _decode_general(self, cid: int, data: bytes, starts: np.ndarray,
                        lens: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """CDR messages one by one with mcap_ros2; none usable when its schema is not."""
        spec = self.chan_spec[cid][0]
        fn = self._general_decoder(cid)
        if fn is None:
            return empty_values(spec, len(starts)), np.zeros(len(starts), dtype=bool)
        vals, ok, err = decode_cdr_messages(fn, spec, data, starts, lens, MESSAGE_ERRORS)
        self._note_message_error(cid, err)
        return vals, ok

    def _note_message_error(self, cid: int, err: BaseException | None) -> None:
        if err is not None:
            self.decode_errors.setdefault(cid, err)  # the first one, for the note

    def _general_decoder(self, cid: int) -> Callable | None:
        if cid not in self.general:
            ch = self.scan.channels[cid]
            schema = self.schemas.get(ch.schema_id)
            fn = None
            try:
                fn = self.factory.decoder_for(CDR_ENCODING, schema)
            except SCHEMA_ERRORS as e:
                self.scan.bad_schemas[ch.topic] = ch.schema_name
                self.scan.damage.append(
                    f"{ch.topic}: schema {ch.schema_name!r} unusable "
                    f"({type(e).__name__}: {e}): its messages the bulk decoder cannot read "
                    "are dropped"
                )
            self.general[cid] = fn
        return self.general[cid]
