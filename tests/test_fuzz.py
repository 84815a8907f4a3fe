"""Seeded mutation fuzzing (ingest.fuzz): every mutant of a small simulated recording or of an
MCAP conformance file ends as data or as a rejection with a reason from ``schemas``, through
the reader and through the whole ``ingest_file`` path (read -> align -> lake), within a memory
bound (tracemalloc peak) and under a watchdog that turns a hang into a failure. Ingested
mutants leave their lake file under the data root, holding only plausible values.

Mutation classes: byte flips, truncation anywhere, huge length fields, zeroed spans, damage
inside a chunk with its CRC recomputed, absurd values, outlier timestamps, hostile metadata.
The conformance files join the bases when ``../shared/fixtures/mcap-conformance`` exists.
``benchmarks/fuzz.py --cases N`` runs the same cases at length.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import pytest

from ingest.fuzz import MUTATIONS, make_bases, make_case, run_case, top_records
from ingest.reader import scan_recording

ROOT = Path(__file__).resolve().parents[1]
CONFORMANCE = ROOT / ".." / "shared" / "fixtures" / "mcap-conformance"
SEED = 20240610
N_CASES = 8 * 26  # 26 of each mutation class
TIMEOUT_S = 60.0  # a generous watchdog: a case takes well under a second
MEMORY_LIMIT = 256 * 2**20  # tracemalloc peak per path; a normal case needs under 20 MiB


@pytest.fixture(scope="module")
def bases(tmp_path_factory):
    return make_bases(tmp_path_factory.mktemp("fuzz-bases"),
                      CONFORMANCE if CONFORMANCE.is_dir() else None)


@pytest.mark.parametrize("index", range(N_CASES),
                         ids=[f"{i:03d}-{MUTATIONS[i % len(MUTATIONS)]}" for i in range(N_CASES)])
def test_mutant_ends_as_data_or_a_rejection_with_a_reason(tmp_path, bases, index):
    path = tmp_path / "case.mcap"
    case = make_case(bases, SEED, index, path)
    # the reader path untraced (it is traced inside the ingest path, which reads the file)
    results = run_case(path, tmp_path, timeout_s=TIMEOUT_S, memory_limit=MEMORY_LIMIT,
                       trace_reader=False)
    for name, r in results.items():
        assert not r.failed, f"{name}: {r.outcome} ({r.detail}) on {case}"
        assert r.outcome in ("ok", "salvaged") or r.outcome.startswith("rejected:")


def test_mutants_differ_from_their_base_and_are_reproducible(tmp_path, bases):
    by_name = {b.name: b for b in bases}
    for i in range(0, 40):
        a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
        case = make_case(bases, SEED, i, a)
        make_case(bases, SEED, i, b)
        assert a.read_bytes() == b.read_bytes(), case
        if case.mutation in ("byte_flip", "truncate", "huge_length", "chunk_damage"):
            assert a.read_bytes() != by_name[case.base].data, case


def _chunk_crcs_hold(data: bytes) -> bool:
    """Every chunk of the file has the CRC of what it decompresses to (mcap's own decoders)."""
    import lz4.frame
    import zstandard

    for op, off, _ln in top_records(data):
        if op != 0x06:
            continue
        usize, crc = struct.unpack_from("<QI", data, off + 9 + 16)
        clen = struct.unpack_from("<I", data, off + 9 + 28)[0]
        comp = data[off + 9 + 32:off + 9 + 32 + clen].decode()
        rlen = struct.unpack_from("<Q", data, off + 9 + 32 + clen)[0]
        raw = data[off + 9 + 32 + clen + 8:off + 9 + 32 + clen + 8 + rlen]
        records = {"": bytes, "zstd": zstandard.decompress, "lz4": lz4.frame.decompress}[comp](raw)
        if len(records) != usize or zlib.crc32(records) != crc:
            return False
    return True


def test_chunk_damage_carries_a_matching_crc_so_the_damage_reaches_the_decoder(tmp_path, bases):
    seen = 0
    for i in range(MUTATIONS.index("chunk_damage"), 30 * len(MUTATIONS), len(MUTATIONS)):
        p = tmp_path / "c.mcap"
        case = make_case(bases, SEED, i, p)
        if not case.what.startswith("chunk at byte"):
            continue
        seen += 1
        assert _chunk_crcs_hold(p.read_bytes()), case
        assert not any("crc mismatch" in d for d in scan_recording(p).damage), case
    assert seen >= 20


@pytest.mark.skipif(not CONFORMANCE.is_dir(), reason=f"conformance fixtures not found at "
                    f"{CONFORMANCE.resolve()}")
def test_conformance_files_are_among_the_bases(bases):
    assert sum(b.name.startswith("conformance/") for b in bases) > 100
