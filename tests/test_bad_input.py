"""Every class of bad recording (CONTRACT.md section 1, "Bad recordings"): truncated, damaged
chunks, gigantic records, compression bombs, empty, not MCAP, no pose topic, no task; and a
byte-flip fuzz that must never raise anything but RecordingRejected nor return damaged data as
"ok"."""

from __future__ import annotations

import hashlib
import struct
import tracemalloc
import zlib
from pathlib import Path

import numpy as np
import pytest
import zstandard
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import IndexType, Writer

from ingest import cdr
from ingest.reader import read_recording, scan_recording
from ingest.types import RecordingData, RecordingRejected
from ingest.writer import example_streams, write_recording
from schemas.topics import GRASP, JAW, MEASURED_CP, ROS2MSG_DEFINITIONS
from schemas.warehouse import REJECTION_REASONS

META = {"procedure_id": "p1", "task": "suturing"}
CP1 = MEASURED_CP.topic("PSM1")


def _read_bounded(path: Path) -> RecordingData:
    """read_recording, asserting that its peak Python memory stays under 64 MiB."""
    tracemalloc.start()
    try:
        recording = read_recording(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 64 * 2**20, f"peak {peak / 2**20:.0f} MiB reading {path.name}"
    return recording


@pytest.fixture(scope="module")
def streams():
    return example_streams(6.0, seed=11)


@pytest.fixture(scope="module")
def chunked(tmp_path_factory, streams):
    """A file of many small zstd chunks and its clean read."""
    p = tmp_path_factory.mktemp("bad") / "ok.mcap"
    write_recording(p, META, streams, chunk_size=16 * 1024)
    return p, read_recording(p)


def chunk_layout(path):
    """[(offset, length, n_messages)] of every chunk record, from mcap's own reader."""
    with open(path, "rb") as f:
        idx = make_reader(f).get_summary().chunk_indexes
    out = []
    data = path.read_bytes()
    for ci in idx:
        with open(path, "rb") as f:
            f.seek(ci.chunk_start_offset)
            record = next(iter(StreamReader(f, skip_magic=True, emit_chunks=True).records))
        assert isinstance(record, Chunk)
        n = sum(isinstance(r, Message) for r in breakup_chunk(record))
        out.append((ci.chunk_start_offset, ci.chunk_length, n))
    assert out and len(data) > out[-1][0]
    return out


def reference_prefix_count(path):
    """Messages mcap's linear StreamReader yields before the file ends (the oracle)."""
    n = 0
    try:
        for record in StreamReader(str(path)).records:
            n += isinstance(record, Message)
    except (EndOfFile, struct.error):  # the library's two ways of hitting the cut
        pass
    return n


def assert_prefix(recording, full):
    for topic, ta in recording.topics.items():
        ref = full.topics[topic]
        k = len(ta.log_time_ns)
        np.testing.assert_array_equal(ta.log_time_ns, ref.log_time_ns[:k])
        for key, v in ta.values.items():
            np.testing.assert_array_equal(v, ref.values[key][:k])


def assert_same(recording, full):
    assert recording.n_messages == full.n_messages
    assert set(recording.topics) == set(full.topics)
    assert_prefix(recording, full)


def rejected(path, reason, **kw):
    with pytest.raises(RecordingRejected) as ei:
        read_recording(path, **kw)
    assert ei.value.reason == reason, ei.value
    assert ei.value.reason in REJECTION_REASONS
    assert ei.value.source == str(path)
    return ei.value


# ------------------------------------------------------------------ truncation


@pytest.mark.parametrize("frac", [0.2, 0.5, 0.77, 0.999])
def test_truncated_file_keeps_everything_before_the_cut(tmp_path, chunked, frac):
    p, full = chunked
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * frac)])
    recording = read_recording(cut)
    assert recording.status == "salvaged"
    assert "truncated" in recording.salvage_note
    assert 0 < recording.n_messages <= full.n_messages
    scan = scan_recording(cut)
    assert scan.n_read == reference_prefix_count(cut)
    assert_prefix(recording, full)
    assert recording.metadata == META


def test_cut_after_the_data_section_keeps_every_message(tmp_path, chunked):
    p, full = chunked
    data = p.read_bytes()
    # the footer says where the summary starts; cut there (the recorder died while closing)
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:summary_start])
    recording = read_recording(cut)
    assert recording.status == "salvaged" and "truncated" in recording.salvage_note
    assert recording.n_messages == full.n_messages


def test_cut_before_any_message_is_rejected(tmp_path, chunked):
    p, _ = chunked
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes()[:120])
    e = rejected(cut, "no_messages")
    assert "truncated" in e.message


def test_truncated_inside_the_magic(tmp_path):
    p = tmp_path / "m.mcap"
    p.write_bytes(b"\x89MCA")
    assert "magic" in rejected(p, "corrupt").message


# ------------------------------------------------------------------ damaged chunks


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_damaged_chunk_is_skipped_and_counted(tmp_path, streams, compression):
    p = write_recording(tmp_path / "a.mcap", META, streams, compression=compression,
                        chunk_size=16 * 1024)
    full = read_recording(p)
    layout = chunk_layout(p)
    k = len(layout) // 2
    off, length, n_lost = layout[k]
    data = bytearray(p.read_bytes())
    # a few flipped bytes deep inside the chunk's data (floats, for an uncompressed chunk:
    # only the CRC can tell)
    for d in (length // 2, length // 2 + 37, length - 40):
        data[off + d] ^= 0x5A
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    recording = read_recording(bad)
    assert recording.status == "salvaged"
    assert f"chunk #{k + 1} at byte {off}" in recording.salvage_note
    assert f"{n_lost} messages lost" in recording.salvage_note
    assert recording.n_messages == full.n_messages - n_lost
    # everything outside that chunk is intact
    scan = scan_recording(bad)
    assert scan.damaged_chunks == 1 and scan.n_read == sum(n for *_x, n in layout) - n_lost


def test_a_damaged_first_chunk_costs_its_messages_not_the_channels_it_declared(
        tmp_path, chunked):
    # A writer declares each channel once, in the chunk of its first message; the summary
    # repeats the declarations. Losing chunk #1 must not make every later message
    # "undeclared".
    p, full = chunked
    off, length, n_lost = chunk_layout(p)[0]
    data = bytearray(p.read_bytes())
    data[off + length // 2] ^= 0x5A
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    recording = read_recording(bad)
    assert recording.status == "salvaged"
    assert recording.n_messages == full.n_messages - n_lost
    assert "declared from the summary's copy" in recording.salvage_note
    assert "undeclared channel" not in recording.salvage_note


def test_an_unverified_summary_declares_no_lost_channel(tmp_path, chunked):
    # A summary CRC of 0 vouches for nothing: a flipped byte in a copy could file one arm's
    # poses under another's topic, so with the first chunk lost nothing is declared.
    p, full = chunked
    off, length, _n = chunk_layout(p)[0]
    data = bytearray(p.read_bytes())
    data[off + length // 2] ^= 0x5A
    (_op, footer_at, _ln), = [r for r in top_records(bytes(data)) if r[0] == 0x02]
    struct.pack_into("<I", data, footer_at + 9 + 16, 0)  # summary CRC: not computed
    bad = tmp_path / "unverified.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingRejected) as e:
        read_recording(bad)
    assert "undeclared channel" in e.value.message and "declared from" not in e.value.message


def test_an_unverified_chunk_index_never_overrides_a_sound_chunk_header(tmp_path, chunked):
    # A summary CRC of 0 means "not computed": its chunk index may lie, and the chunk's
    # own header (CRC-checked with its data) wins.
    p, full = chunked
    data = bytearray(p.read_bytes())
    records = top_records(bytes(data))
    (_op, footer_at, _ln), = [r for r in records if r[0] == 0x02]  # Footer
    summary_start = struct.unpack_from("<Q", data, footer_at + 9)[0]
    index = [(o, ln) for op, o, ln in records if op == 0x08 and o >= summary_start]
    at, _ = index[0]  # ChunkIndex: start/end time, then the chunk's offset and length
    (chunk_length,) = struct.unpack_from("<Q", data, at + 9 + 24)
    struct.pack_into("<Q", data, at + 9 + 24, chunk_length + 10)
    struct.pack_into("<I", data, footer_at + 9 + 16, 0)  # summary CRC: not computed
    bad = tmp_path / "lying_index.mcap"
    bad.write_bytes(bytes(data))
    assert_same(read_recording(bad), full)


def top_records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset, length) of every top-level record, walked by hand."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        op, ln = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, ln))
        pos += 9 + ln
    return out


def _unindexed_poses(path: Path, chunk_size: int, messages) -> None:
    """PSM1 poses ``(log time, CDR payload)`` in chunks of ``chunk_size``, without any index
    (statistics only, as some writers do)."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, index_types=IndexType.NONE)
        w.start("ros2", "test")
        w.add_metadata("procedure", META)
        sid = w.register_schema(MEASURED_CP.ros_type, "ros2msg",
                                ROS2MSG_DEFINITIONS[MEASURED_CP.ros_type].encode())
        cid = w.register_channel(CP1, "cdr", sid)
        for t, payload in messages:
            w.add_message(cid, t, payload, t)
        w.finish()


@pytest.fixture(scope="module")
def stats_only(tmp_path_factory, streams):
    """Small chunks, statistics but no chunk index (some writers do this)."""
    p = tmp_path_factory.mktemp("stats") / "s.mcap"
    s = streams[CP1]
    b = cdr.encode_pose_stamped(s.log_time_ns, s.values)
    _unindexed_poses(p, 8192, ((t, b.payload(i)) for i, t in enumerate(s.log_time_ns.tolist())))
    return p, read_recording(p)


def test_damaged_chunk_opcode_is_repaired_from_the_chunk_index(tmp_path, chunked):
    p, full = chunked
    off, _len, _n = chunk_layout(p)[3]
    data = bytearray(p.read_bytes())
    data[off] = 0x7F  # the chunk now looks like an unknown record, which readers skip
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    recording = read_recording(bad)
    assert recording.status == "salvaged"
    assert f"record at byte {off} (length" in recording.salvage_note
    assert "header repaired" in recording.salvage_note
    assert_same(recording, full)


def test_damaged_opcode_without_index_is_caught_by_the_statistics(tmp_path, stats_only):
    p, full = stats_only
    data = bytearray(p.read_bytes())
    chunks = [(off, ln) for op, off, ln in top_records(bytes(data)) if op == 0x06]
    assert len(chunks) > 4
    data[chunks[2][0]] = 0x7F
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    recording = read_recording(bad)
    assert recording.status == "salvaged"
    assert "statistics count" in recording.salvage_note
    assert 0 < recording.n_messages < full.n_messages


def test_every_chunk_damaged_is_corrupt(tmp_path, streams):
    p = write_recording(tmp_path / "a.mcap", META, streams, compression="none")
    data = bytearray(p.read_bytes())
    for off, length, _n in chunk_layout(p):
        data[off + length - 20] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    e = rejected(bad, "corrupt")
    assert "crc mismatch" in e.message


# ------------------------------------------------------------------ sizes


def _gigantic(tmp_path, data: bytes, off: int):
    data = bytearray(data)
    data[off + 1:off + 9] = struct.pack("<Q", 2**62)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    recording = _read_bounded(bad)
    return recording


def test_gigantic_record_length_is_not_believed(tmp_path, chunked):
    p, full = chunked
    layout = chunk_layout(p)
    # a chunk's length: the chunk index has the true one
    recording = _gigantic(tmp_path, p.read_bytes(), layout[2][0])
    assert recording.status == "salvaged" and "header repaired" in recording.salvage_note
    assert_same(recording, full)
    # a message index's length: resume at the next chunk, nothing lost
    data = p.read_bytes()
    mx = next(off for op, off, _ln in top_records(data) if op == 0x07 and off > layout[4][0])
    recording = _gigantic(tmp_path, data, mx)
    assert recording.status == "salvaged"
    assert "resumed at the chunk at byte" in recording.salvage_note
    assert_same(recording, full)


def test_gigantic_record_length_without_index(tmp_path, stats_only):
    p, full = stats_only
    data = p.read_bytes()
    chunks = [off for op, off, _ln in top_records(data) if op == 0x06]
    recording = _gigantic(tmp_path, data, chunks[2])
    assert recording.status == "salvaged" and f"claims {2**62} bytes" in recording.salvage_note
    assert "not a truncation" in recording.salvage_note
    assert 0 < recording.n_messages < full.n_messages
    assert_prefix(recording, full)


def test_records_over_the_limits_are_too_large(tmp_path, chunked):
    p, _ = chunked
    e = rejected(p, "too_large", max_record_bytes=1024)
    assert "over the 1024-byte limit" in e.message
    e = rejected(p, "too_large", max_chunk_bytes=2048)
    assert "over the 2048-byte limit" in e.message


def _chunk_record(payload_records: bytes, usize: int, comp: str, data: bytes) -> bytes:
    body = struct.pack("<QQQI", 0, 0, usize, zlib.crc32(payload_records))
    body += struct.pack("<I", len(comp)) + comp.encode() + struct.pack("<Q", len(data)) + data
    return struct.pack("<BQ", 0x06, len(body)) + body


def test_compression_bomb_is_never_inflated(tmp_path, chunked):
    """A chunk whose zstd frame inflates to 1 GiB while its header claims 4 KiB."""
    p, full = chunked
    cobj = zstandard.ZstdCompressor(level=1).compressobj(size=2**30)
    zero = bytes(2**20)
    bomb = b"".join(cobj.compress(zero) for _ in range(1024)) + cobj.flush()
    assert len(bomb) < 2**20
    data = p.read_bytes()
    first = chunk_layout(p)[0][0]
    rec_bytes = _chunk_record(b"", 4096, "zstd", bomb)
    bad = tmp_path / "bomb.mcap"
    bad.write_bytes(data[:first] + rec_bytes + data[first:])
    recording = _read_bounded(bad)
    assert recording.status == "salvaged"
    assert "decompressed to 4097 bytes, header says 4096" in recording.salvage_note
    assert recording.n_messages == full.n_messages


# ------------------------------------------------------------------ not recordings


def _one_pose_repeated(path: Path) -> tuple[Path, bytes]:
    """40 chunks of 600 copies of one pose record (time included): 375x smaller than it
    decompresses. Returns the path and the payload."""
    t0 = 1_700_000_000_000_000_000
    one = {k: np.array([0.01]) for k in ("x", "y", "z", "qx", "qy", "qz")}
    payload = cdr.encode_pose_stamped(np.array([t0]), {**one, "qw": np.array([1.0])}).payload(0)
    _unindexed_poses(path, 60_000, ((t0, payload) for _ in range(40 * 600)))
    return path, payload


def test_many_chunks_each_under_the_limit_cannot_inflate_past_100x_the_file(tmp_path):
    # Each chunk is under the per-chunk limit, but together they would decompress to 375x
    # the file (one record repeated): the chunks past 100x are skipped, named a bomb.
    from ingest.mcap_walk import INFLATION_LIMIT

    p, payload = _one_pose_repeated(tmp_path / "bomb.mcap")
    scan = scan_recording(p, max_chunk_bytes=128 * 1024)
    kept = sum(n for n in scan.message_counts.values())
    assert scan.too_large and 0 < kept < 40 * 600
    assert kept * len(payload) <= INFLATION_LIMIT * p.stat().st_size
    recording = read_recording(p, max_chunk_bytes=128 * 1024)
    assert recording.status == "salvaged" and "(a compression bomb)" in recording.salvage_note


def test_chunks_that_fail_their_crc_still_count_against_the_decompression_budget(tmp_path):
    # Each bad chunk is inflated before its CRC is checked: charged or not, it costs the time.
    p, _payload = _one_pose_repeated(tmp_path / "bomb.mcap")
    data = bytearray(p.read_bytes())
    for op, at, _ln in top_records(bytes(data)):
        if op == 0x06:  # Chunk: its uncompressed CRC (after start, end, size) made wrong
            crc_at = at + 9 + 24
            struct.pack_into("<I", data, crc_at, struct.unpack_from("<I", data, crc_at)[0] ^ 1)
    p.write_bytes(bytes(data))
    scan = scan_recording(p, max_chunk_bytes=128 * 1024)
    note = "; ".join(scan.damage)
    assert scan.too_large and "(a compression bomb)" in note
    assert note.count("crc mismatch") < 40  # the chunks past the budget are never inflated


def test_an_empty_file_is_rejected_as_empty_naming_the_file(tmp_path):
    p = tmp_path / "e.mcap"
    p.write_bytes(b"")
    rejected(p, "empty")


@pytest.mark.parametrize("content", [
    b"hello, this is a text file\n",
    b"\x89PNG\r\n\x1a\n" + bytes(99),
    b"#ROSBAG V2.0\n" + bytes(50),
])
def test_a_text_png_or_rosbag_file_is_rejected_as_not_an_mcap_file(tmp_path, content):
    p = tmp_path / "x.mcap"
    p.write_bytes(content)
    assert "not an MCAP file" in rejected(p, "not_mcap").message


def test_garbage_after_the_magic_is_corrupt(tmp_path):
    rng = np.random.default_rng(0)
    p = tmp_path / "g.mcap"
    p.write_bytes(b"\x89MCAP0\r\n" + rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    assert "not a Header" in rejected(p, "corrupt").message


def test_missing_file_and_directory_are_unreadable(tmp_path):
    rejected(tmp_path / "nope.mcap", "unreadable")
    rejected(tmp_path, "unreadable")


# ------------------------------------------------------------------ contract violations


def test_no_measured_cp_topic(tmp_path, streams):
    s = {t: v for t, v in streams.items() if not t.endswith("measured_cp")}
    p = write_recording(tmp_path / "n.mcap", META, s)
    e = rejected(p, "no_pose_topics")
    assert JAW.topic("PSM1") in e.message and "measured_cp" in e.message


def test_a_missing_task_is_rejected_unless_not_required_and_no_messages_trumps_it(
        tmp_path, streams):
    s = {CP1: streams[CP1], GRASP.topic("PSM1"): streams[GRASP.topic("PSM1")]}
    p = write_recording(tmp_path / "t.mcap", {"procedure_id": "p9"}, s)
    e = rejected(p, "missing_task")
    assert "'procedure' metadata record has no 'task'" in e.message
    recording = read_recording(p, require_task=False)
    assert recording.status == "ok" and recording.metadata == {"procedure_id": "p9"}
    q = tmp_path / "nometa.mcap"
    with open(q, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        w.finish()
    rejected(q, "no_messages")


def test_no_metadata_record_at_all(tmp_path, streams):
    q = tmp_path / "nometa.mcap"
    s = streams[CP1]
    b = cdr.encode_pose_stamped(s.log_time_ns, s.values)
    with open(q, "wb") as f:
        w = Writer(f)
        w.start("ros2", "test")
        sid = w.register_schema(MEASURED_CP.ros_type, "ros2msg",
                                ROS2MSG_DEFINITIONS[MEASURED_CP.ros_type].encode())
        cid = w.register_channel(CP1, "cdr", sid)
        for i, t in enumerate(s.log_time_ns.tolist()):
            w.add_message(cid, t, b.payload(i), t)
        w.finish()
    assert "no 'procedure' metadata record" in rejected(q, "missing_task").message
    assert read_recording(q, require_task=False).n_messages == len(s.log_time_ns)


# ------------------------------------------------------------------ fuzz


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    p = tmp_path_factory.mktemp("fuzz") / "s.mcap"
    s = example_streams(0.6, seed=2)
    write_recording(p, META, s, chunk_size=2048)
    return p.read_bytes(), read_recording(p)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_flipped_bytes_never_crash_or_pass_as_ok(tmp_path, small, data):
    raw, full = small
    buf = bytearray(raw)
    n = data.draw(st.integers(1, 4))
    for _ in range(n):
        i = data.draw(st.integers(0, len(buf) - 1))
        buf[i] ^= data.draw(st.integers(1, 255))
    cut = data.draw(st.sampled_from([len(buf), len(buf), len(buf) // 2]))
    p = tmp_path / "f.mcap"
    p.write_bytes(bytes(buf[:cut]))
    try:
        recording = read_recording(p)
    except RecordingRejected as e:
        assert e.reason in REJECTION_REASONS
        return
    assert recording.status in ("ok", "salvaged")
    if recording.status == "ok":
        # unnoticed damage may only touch what no one reads (indexes, header strings);
        # the samples are exactly the original ones
        assert set(recording.topics) <= set(full.topics)
        for topic, ta in recording.topics.items():
            np.testing.assert_array_equal(ta.log_time_ns, full.topics[topic].log_time_ns)
            for k, v in ta.values.items():
                np.testing.assert_array_equal(v, full.topics[topic].values[k])


def test_big_attachment_is_skipped_not_too_large(tmp_path, streams):
    """Records the reader does not use (here a 3 MiB attachment) are hashed past, never held,
    so they do not count against max_record_bytes."""
    s = streams[CP1]
    b = cdr.encode_pose_stamped(s.log_time_ns, s.values)
    p = tmp_path / "att.mcap"
    with open(p, "wb") as f:
        w = Writer(f, chunk_size=16 * 1024)
        w.start("ros2", "test")
        w.add_metadata("procedure", META)
        w.add_attachment(0, 0, "endoscope.mp4", "video/mp4", bytes(3 * 2**20))
        sid = w.register_schema(MEASURED_CP.ros_type, "ros2msg",
                                ROS2MSG_DEFINITIONS[MEASURED_CP.ros_type].encode())
        cid = w.register_channel(CP1, "cdr", sid)
        for i, t in enumerate(s.log_time_ns.tolist()):
            w.add_message(cid, t, b.payload(i), t)
        w.finish()
    tracemalloc.start()
    try:
        recording = read_recording(p, max_record_bytes=2**20)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # Held whole, the attachment alone would take 3 MiB.
    assert peak < 3 * 2**20, f"peak {peak / 2**20:.2f} MiB: the attachment was held"
    assert recording.status == "ok"
    assert recording.n_messages == len(s.log_time_ns)
    assert recording.sha256 == hashlib.sha256(p.read_bytes()).hexdigest()
