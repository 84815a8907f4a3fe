"""A file cut inside a chunk keeps that chunk's messages whose records decompress wholly before
the cut (zstd and lz4 streaming decompression yield the prefix; an uncompressed chunk every
whole record). The reference is computed here from the uncut file: its chunk decompressed in
full, walked record by record, and the length of prefix that each library's own streaming
decompressor gives for the bytes left."""

from __future__ import annotations

import struct
from collections import Counter
from pathlib import Path

import lz4.frame
import numpy as np
import pytest
import zstandard

from ingest.reader import read_recording, scan_recording
from ingest.types import RecordingRejected
from ingest.writer import example_streams, write_recording
from schemas.topics import MEASURED_CP, parse_topic

META = {"procedure_id": "cut", "task": "suturing"}
OP_MESSAGE, OP_CHUNK = 0x05, 0x06


def chunks_of(data: bytes) -> list[dict]:
    """Every top-level chunk: where its compressed records start and end, its compression,
    and (channel id, end offset in the uncompressed records) of each message record."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == OP_CHUNK:
            body = data[pos + 9:pos + 9 + length]
            (clen,) = struct.unpack_from("<I", body, 28)
            comp = body[32:32 + clen].decode()
            (rlen,) = struct.unpack_from("<Q", body, 32 + clen)
            start = pos + 9 + 32 + clen + 8
            raw = data[start:start + rlen]
            records = {"": lambda b: b, "zstd": zstandard.decompress,
                       "lz4": lz4.frame.decompress}[comp](raw)
            msgs, q = [], 0
            while q < len(records):
                rop, rl = struct.unpack_from("<BQ", records, q)
                if rop == OP_MESSAGE:
                    msgs.append((struct.unpack_from("<H", records, q + 9)[0], q + 9 + rl))
                q += 9 + rl
            out.append({"start": start, "end": start + rlen, "comp": comp, "raw": raw,
                        "messages": msgs})
        pos += 9 + length
    return out


def prefix_length(comp: str, raw: bytes) -> int:
    """Bytes the library's own streaming decompressor yields from a compressed prefix."""
    if comp == "zstd":
        return len(zstandard.ZstdDecompressor().decompressobj().decompress(raw))
    if comp == "lz4":
        return len(lz4.frame.LZ4FrameDecompressor().decompress(raw))
    return len(raw)


@pytest.fixture(scope="module", params=["zstd", "lz4", "none"])
def recording(request, tmp_path_factory):
    """A 30 s recording whose first chunk (1 MiB uncompressed, ~11k messages) spans several
    zstd / lz4 blocks, its full read and its chunks."""
    p = tmp_path_factory.mktemp("cut") / f"{request.param}.mcap"
    write_recording(p, META, example_streams(30.0, seed=4), compression=request.param)
    data = p.read_bytes()
    chunks = chunks_of(data)
    assert len(chunks) >= 2 and len(chunks[0]["messages"]) > 5000
    return data, read_recording(p), scan_recording(p), chunks


def expected_counts(chunks: list[dict], k: int, cut: int) -> Counter:
    """Channel id -> messages that are in whole chunks before chunk k, or wholly in chunk k's
    decompressed prefix when the file ends at byte ``cut``."""
    want: Counter = Counter()
    for ch in chunks[:k]:
        want.update(cid for cid, _end in ch["messages"])
    ch = chunks[k]
    n = prefix_length(ch["comp"], ch["raw"][:max(cut - ch["start"], 0)])
    want.update(cid for cid, end in ch["messages"] if end <= n)
    return want


def check_cut(tmp_path: Path, recording, k: int, cut: int) -> int:
    data, full, full_scan, chunks = recording
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:cut])
    want = expected_counts(chunks, k, cut)
    topic_of = {cid: ch.topic for cid, ch in full_scan.channels.items()}
    per_topic = Counter()
    for cid, n in want.items():
        per_topic[topic_of[cid]] += n
    has_pose = any(parse_topic(t)[0] is MEASURED_CP for t in per_topic)
    if not has_pose:
        with pytest.raises(RecordingRejected) as ei:
            read_recording(p)
        assert ei.value.reason == ("no_messages" if not want else "no_pose_topics")
        assert "truncated" in ei.value.message
        return 0
    salvaged = read_recording(p)
    assert salvaged.status == "salvaged" and "truncated" in salvaged.salvage_note
    assert salvaged.n_messages == sum(want.values())
    assert {t: len(ta.log_time_ns) for t, ta in salvaged.topics.items()} == dict(per_topic)
    for topic, ta in salvaged.topics.items():  # the very samples of the uncut file, in order
        n = len(ta.log_time_ns)
        np.testing.assert_array_equal(ta.log_time_ns, full.topics[topic].log_time_ns[:n])
        for key, v in ta.values.items():
            np.testing.assert_array_equal(v, full.topics[topic].values[key][:n])
    scan = scan_recording(p)
    # whole records are counted as any MCAP reader would; the cut chunk's apart
    assert scan.n_read == sum(len(c["messages"]) for c in chunks[:k])
    assert sum(scan.partial_counts.values()) == sum(want.values()) - scan.n_read
    return salvaged.n_messages


def test_cut_inside_the_first_chunk_keeps_the_messages_of_its_decompressed_prefix(
    tmp_path, recording
):
    _data, _full, _scan, chunks = recording
    first = chunks[0]
    cuts = np.linspace(first["start"], first["end"] - 1, 25).astype(int).tolist()
    cuts += [first["start"] - 30]  # inside the chunk's own header: nothing to recover
    kept = [check_cut(tmp_path, recording, 0, c) for c in cuts]
    # the prefix grows with the bytes left, and most of the chunk is recovered by its end
    assert kept[:-1] == sorted(kept[:-1])
    assert kept[-2] > 0.7 * len(first["messages"])
    assert kept[-1] == 0


def test_cut_inside_a_later_chunk_keeps_the_whole_chunks_and_the_prefix(tmp_path, recording):
    _data, _full, _scan, chunks = recording
    second = chunks[1]
    for frac in (0.3, 0.6, 0.95):
        cut = int(second["start"] + frac * (second["end"] - second["start"]))
        assert check_cut(tmp_path, recording, 1, cut) >= len(chunks[0]["messages"])
