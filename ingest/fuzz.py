"""Seeded mutation fuzzing of the ingest path: ``tests/test_fuzz.py`` and ``benchmarks/fuzz.py``.

Base recordings are small simulated demos (``tsc.synthetic`` + ``ingest.writer.write_demo``,
in several layouts: zstd / lz4 / uncompressed chunks, small and large chunks, with and without
a summary, JSON channels) and, for the byte-level mutations, the MCAP conformance files. Case
``i`` of seed ``s`` is always the same file: its generator is seeded with ``(s, i)``.

Mutation classes (:data:`MUTATIONS`): byte flips, truncation anywhere, huge length fields,
zeroed spans, damage inside a chunk with the chunk's CRC and sizes recomputed (so the damage
reaches the record walker and the decoders; the summary is dropped, its offsets would lie),
absurd values and outlier timestamps (re-encoded with ``ingest.writer.write_recording``), and
hostile metadata (``../``, quotes, SQL, NUL, 10 kB strings, non-UTF-8 bytes).

:func:`run_case` runs one file through ``read_recording`` (the ``reader`` path) and through
``align_recording`` and ``ingest_file`` (the ``ingest`` path: read -> align -> lake), under a
watchdog (SIGALRM) and with tracemalloc, and classifies each path's outcome as ``ok``,
``salvaged``, ``rejected:<reason>`` or a failure (``unexpected:<error>``, ``timeout``,
``memory``, ``violation:<what>``). A failure is what the fuzzing exists to find.
"""

from __future__ import annotations

import dataclasses
import shutil
import signal
import struct
import time
import tracemalloc
import zlib
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import lz4.frame
import numpy as np
import pyarrow.parquet as pq
import zstandard

from ingest.align import align_recording
from ingest.mcap_records import MAGIC, Opcode
from ingest.pipeline import ingest_file
from ingest.plausibility import DEFAULT_LIMITS
from ingest.reader import read_recording
from ingest.types import RecordingData, RecordingRejected, TopicArrays
from ingest.writer import demo_metadata, demo_streams, write_demo, write_recording
from schemas.topics import ARMS, JAW, MEASURED_CP, METADATA_KEYS, PENETRATION, arm_column
from schemas.warehouse import REJECTION_REASONS

if TYPE_CHECKING:
    from tsc.synthetic import SurgicalDemo

BYTE_MUTATIONS = ("byte_flip", "truncate", "huge_length", "zero_span", "chunk_damage")
STREAM_MUTATIONS = ("absurd_values", "outlier_timestamps", "hostile_metadata")
MUTATIONS = BYTE_MUTATIONS + STREAM_MUTATIONS
FAILURES = ("unexpected", "timeout", "memory", "violation")

_NON_UTF8_MARK = "@@not-utf-8@@"
HOSTILE_STRINGS = (
    "../../../../tmp/ESC", "/etc/passwd", "..", ".", "sut'uring; DROP TABLE procedures;--",
    'a"b\'c`d', "nul\x00byte", "x" * 10_000, "", "   ", "tab\tnew\nline", "ünï©ødé ✂",
    "a/b\\c", "CON", "-rf", "%s%n{0}$(id)", _NON_UTF8_MARK,
)
ABSURD_VALUES = (5.8e272, -2.4e13, 1e300, -1e300, 1e-310, 7.0, -4.0, np.nan, np.inf, 0.0)


@dataclass
class Base:
    """One recording mutations start from."""

    name: str
    data: bytes
    streams: dict[str, TopicArrays] | None = None  # None: byte-level mutations only
    metadata: dict[str, str] | None = None
    write_kw: dict[str, Any] = field(default_factory=dict)


@dataclass
class Case:
    index: int
    mutation: str
    base: str
    what: str  # the mutation, in words


@dataclass
class PathResult:
    outcome: str  # ok | salvaged | rejected:<reason> | unexpected:<error> | timeout | memory ...
    seconds: float
    peak_bytes: int
    detail: str = ""

    @property
    def failed(self) -> bool:
        return self.outcome.split(":")[0] in FAILURES


# ------------------------------------------------------------------ bases


def short_demo(task: str, seconds: float, seed: int) -> SurgicalDemo:
    """The first ``seconds`` of a simulated demo (a small, realistic recording)."""
    from tsc.synthetic import simulate_task

    d = simulate_task(task, 1, seed=seed)[0]
    return _first_frames(d, max(2, min(d.n_frames, int(seconds * d.rate_hz))))


def _first_frames(d: Any, n: int) -> Any:
    return dataclasses.replace(
        d, t_s=d.t_s[:n], arms={a: {k: v[:n] for k, v in arm.items()} for a, arm in d.arms.items()},
        gesture=d.gesture[:n], regimes=d.regimes[:n],
        true_transitions=d.true_transitions[d.true_transitions < n],
        loops=[lp for lp in d.loops if lp[1] < n],
    )


def make_bases(folder: Path, conformance: Path | None = None, seconds: float = 2.0) -> list[Base]:
    """Small demos in several layouts (one of them a single 1 MiB chunk), plus every
    conformance file under ``conformance``."""
    folder.mkdir(parents=True, exist_ok=True)
    layouts = [
        ("suturing", dict(compression="zstd", chunk_size=32 * 1024)),
        ("suturing", dict(compression="lz4", chunk_size=32 * 1024)),
        ("needle_passing", dict(compression="none", chunk_size=32 * 1024)),
        ("circle_cutting", dict(compression="zstd", chunk_size=64 * 1024, with_summary=False)),
        ("suturing", dict(compression="lz4", chunk_size=8 * 1024, with_summary=False)),
        ("needle_passing", dict(compression="zstd", json_topics={
            MEASURED_CP.topic("PSM2"), JAW.topic("PSM1"), PENETRATION.topic("PSM1")})),
    ]
    bases = []
    demos = {task: short_demo(task, seconds, seed=0) for task, _kw in layouts}
    for i, (task, kw) in enumerate(layouts):
        demo = demos[task]  # one simulation per task; each layout its own topic clocks
        p = write_demo(folder / f"base{i}.mcap", demo, seed=i, **kw)
        bases.append(Base(f"{task}-{i}", p.read_bytes(), demo_streams(demo, seed=i),
                          demo_metadata(demo), kw))
    if conformance is not None and conformance.is_dir():
        for p in sorted(conformance.rglob("*.mcap")):
            bases.append(Base(f"conformance/{p.stem}", p.read_bytes()))
    return bases


# ------------------------------------------------------------------ byte-level mutations


def _pick(rng: np.random.Generator, options: Any) -> Any:
    """One of ``options`` as it is (``rng.choice`` would turn big ints into floats)."""
    options = list(options)
    return options[int(rng.integers(0, len(options)))]


def top_records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset, length) of the top-level records, walked until one does not fit."""
    out, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + length > len(data):
            break
        out.append((op, pos, length))
        pos += 9 + length
    return out


def _byte_flip(rng: np.random.Generator, data: bytearray) -> str:
    where = rng.integers(0, len(data), rng.integers(1, 9))
    for i in where.tolist():
        data[i] ^= int(rng.integers(1, 256))
    return f"{len(where)} bytes flipped at {sorted(where.tolist())[:4]}..."


def _truncate(rng: np.random.Generator, data: bytearray) -> str:
    cut = int(rng.integers(0, len(data)))
    del data[cut:]
    return f"cut at byte {cut}"


def _huge_length(rng: np.random.Generator, data: bytearray) -> str:
    recs = top_records(bytes(data))
    if not recs:
        return _byte_flip(rng, data)
    op, off, length = recs[int(rng.integers(0, len(recs)))]
    value = _pick(rng, [2**64 - 1, 2**63, 2**62, 2**40, len(data) * 4, length + 1])
    # the record's own length, or (in a chunk) its uncompressed size or records length, or
    # the first string/array length of the body
    fields = [(off + 1, "<Q", "record length")]
    if op == Opcode.CHUNK and length >= 40:
        clen = struct.unpack_from("<I", data, off + 9 + 28)[0]
        fields += [(off + 9 + 16, "<Q", "chunk uncompressed size")]
        if off + 9 + 32 + clen + 8 <= len(data):
            fields += [(off + 9 + 32 + clen, "<Q", "chunk records length")]
    if length >= 4:
        id_bytes = 2 if op in (Opcode.SCHEMA, Opcode.CHANNEL) else 0  # a u16 id comes first
        fields += [(off + 9 + id_bytes, "<I", "first length field")]
    pos, fmt, name = fields[int(rng.integers(0, len(fields)))]
    value &= (1 << (8 * struct.calcsize(fmt))) - 1
    struct.pack_into(fmt, data, pos, value)
    return f"{name} of the record at byte {off} (opcode 0x{op:02x}) set to {value}"


def _zero_span(rng: np.random.Generator, data: bytearray) -> str:
    start = int(rng.integers(0, len(data)))
    n = int(rng.integers(1, 4097))
    data[start:start + n] = bytes(len(data[start:start + n]))
    return f"{n} bytes zeroed from byte {start}"


def _inflate(comp: str, raw: bytes) -> bytes:
    return {"": lambda b: b, "zstd": zstandard.decompress, "lz4": lz4.frame.decompress}[comp](raw)


def _deflate(comp: str, records: bytes) -> bytes:
    if comp == "zstd":
        return zstandard.ZstdCompressor().compress(records)
    return lz4.frame.compress(records) if comp == "lz4" else records


def _damage_records(rng: np.random.Generator, records: bytearray) -> str:
    """One kind of damage to a chunk's decompressed records."""
    kind = int(rng.integers(0, 6))
    msgs = [off for op, off, _ in _walk(bytes(records)) if op == Opcode.MESSAGE]
    if kind == 0 or not msgs:
        return "inside: " + _byte_flip(rng, records)
    if kind == 1:
        return "inside: " + _zero_span(rng, records)
    at = msgs[int(rng.integers(0, len(msgs)))]
    if kind == 2:
        v = _pick(rng, [0, 5, 21, 2**32, 2**64 - 1])
        struct.pack_into("<Q", records, at + 1, v)
        return f"inside: a message record's length set to {v}"
    if kind == 3:
        v = _pick(rng, [2**64 - 1, 2**63, 0, 1])
        struct.pack_into("<Q", records, at + 15, v)  # log_time: 9 header + 2 channel + 4 sequence
        return f"inside: a message's log_time set to {v}"
    if kind == 4:
        v = int(rng.integers(0, 2**16))
        struct.pack_into("<H", records, at + 9, v)
        return f"inside: a message's channel id set to {v}"
    del records[int(rng.integers(0, len(records))):]
    return "inside: records cut short"


def _walk(records: bytes) -> Iterator[tuple[int, int, int]]:
    pos = 0
    while pos + 9 <= len(records):
        op, length = struct.unpack_from("<BQ", records, pos)
        yield op, pos, length
        pos += 9 + length


def _chunk_damage(rng: np.random.Generator, data: bytearray) -> str:
    """Damage a chunk's records, then give it a CRC and sizes that match the damage; the file
    ends after its data section with a footer without summary (the summary's offsets would
    lie about the re-compressed chunk)."""
    recs = top_records(bytes(data))
    chunks = [(off, ln) for op, off, ln in recs if op == Opcode.CHUNK]
    if not chunks:
        return _byte_flip(rng, data)
    off, ln = chunks[int(rng.integers(0, len(chunks)))]
    body = bytes(data[off + 9:off + 9 + ln])
    start, end = struct.unpack_from("<QQ", body, 0)
    clen = struct.unpack_from("<I", body, 28)[0]
    comp = body[32:32 + clen].decode()
    records = bytearray(_inflate(comp, body[32 + clen + 8:]))
    what = _damage_records(rng, records)
    packed = _deflate(comp, bytes(records))
    new = (struct.pack("<QQQI", start, end, len(records), zlib.crc32(records))
           + struct.pack("<I", clen) + comp.encode() + struct.pack("<Q", len(packed)) + packed)
    stop = next((o for op, o, _ in recs if op in (Opcode.DATA_END, Opcode.FOOTER)), len(data))
    out = (bytes(data[:off]) + struct.pack("<BQ", Opcode.CHUNK, len(new)) + new
           + bytes(data[off + 9 + ln:stop])
           + struct.pack("<BQI", Opcode.DATA_END, 4, 0)
           + struct.pack("<BQQQI", Opcode.FOOTER, 20, 0, 0, 0) + MAGIC)
    data[:] = out
    return f"chunk at byte {off} ({comp or 'uncompressed'}) {what}; CRC recomputed, no summary"


_BYTE_FUNCS: dict[str, Callable[[np.random.Generator, bytearray], str]] = {
    "byte_flip": _byte_flip, "truncate": _truncate, "huge_length": _huge_length,
    "zero_span": _zero_span, "chunk_damage": _chunk_damage,
}


# ------------------------------------------------------------------ re-encoded mutations


def _copy(streams: dict[str, TopicArrays]) -> dict[str, TopicArrays]:
    return {t: TopicArrays(t, ta.log_time_ns.copy(), {k: v.copy() for k, v in ta.values.items()})
            for t, ta in streams.items()}


def _absurd_values(rng: np.random.Generator, streams: dict[str, TopicArrays],
                   md: dict[str, str]) -> str:
    floats = [(t, k) for t, ta in streams.items() for k, v in ta.values.items()
              if v.dtype.kind == "f"]
    done = []
    for _ in range(int(rng.integers(1, 4))):
        topic, key = floats[int(rng.integers(0, len(floats)))]
        v = streams[topic].values[key]
        value = float(_pick(rng, ABSURD_VALUES))
        span = int(_pick(rng, [1, 5, 50, len(v)]))
        i = int(rng.integers(0, max(len(v) - span, 0) + 1))
        v[i:i + span] = value
        done.append(f"{topic}.{key}[{i}:{i + span}] = {value:g}")
    return "; ".join(done)


def _outlier_timestamps(rng: np.random.Generator, streams: dict[str, TopicArrays],
                        md: dict[str, str]) -> str:
    topics = sorted(streams)
    topic = topics[int(rng.integers(0, len(topics)))]
    t = streams[topic].log_time_ns
    kind = int(rng.integers(0, 6))
    hour, year = 3600 * 10**9, 365 * 24 * 3600 * 10**9
    i = int(rng.integers(0, len(t)))
    if kind == 0:
        t[i] += year
        what = f"{topic}[{i}] a year ahead"
    elif kind == 1:
        k = int(rng.integers(1, 6))
        t[i:i + k] -= 10 * hour
        what = f"{topic}[{i}:{i + k}] ten hours back"
    elif kind == 2:
        t += 3 * hour
        what = f"all of {topic} three hours ahead"
    elif kind == 3:
        t[i] = 0
        what = f"{topic}[{i}] at the epoch"
    elif kind == 4:
        t[i:] = t[i]
        what = f"{topic}[{i}:] all one timestamp"
    else:
        t[i] += int(rng.integers(1, 50)) * 60 * 10**9
        what = f"{topic}[{i}] some minutes ahead"
    # what a builtin_interfaces/Time stamp can hold (the writer checks it)
    np.clip(t, 0, (2**31 - 1) * 10**9, out=t)
    return what


def _hostile_metadata(rng: np.random.Generator, streams: dict[str, TopicArrays],
                      md: dict[str, str]) -> str:
    done = []
    for key in rng.choice(list(METADATA_KEYS),
                          size=int(rng.integers(1, 4)), replace=False).tolist():
        value = str(_pick(rng, HOSTILE_STRINGS))
        md[key] = value
        done.append(f"{key}={value[:40]!r}{'...' if len(value) > 40 else ''}")
    return ", ".join(done)


_STREAM_FUNCS = {"absurd_values": _absurd_values, "outlier_timestamps": _outlier_timestamps,
                 "hostile_metadata": _hostile_metadata}


def make_case(bases: list[Base], seed: int, index: int, out: Path) -> Case:
    """Write case ``index`` of ``seed`` to ``out`` and describe it."""
    rng = np.random.default_rng([seed, index])
    mutation = MUTATIONS[index % len(MUTATIONS)]
    demos = [b for b in bases if b.streams is not None]
    pool = demos if mutation in STREAM_MUTATIONS or mutation == "chunk_damage" else bases
    if mutation in BYTE_MUTATIONS and len(pool) > len(demos) and rng.random() < 0.75:
        pool = demos  # most byte-level cases on demos: the conformance files are tiny
    base = pool[int(rng.integers(0, len(pool)))]
    if mutation in BYTE_MUTATIONS:
        data = bytearray(base.data)
        what = _BYTE_FUNCS[mutation](rng, data) if data else "empty"
        out.write_bytes(bytes(data))
        return Case(index, mutation, base.name, what)
    streams, md = _copy(base.streams or {}), dict(base.metadata or {})
    what = _STREAM_FUNCS[mutation](rng, streams, md)
    write_recording(out, md, streams, **base.write_kw)
    if _NON_UTF8_MARK in md.values():
        raw = out.read_bytes().replace(_NON_UTF8_MARK.encode(), b"\xff\xfe" * 6 + b"\xc3")
        out.write_bytes(raw)  # metadata records carry no CRC: the bytes reach the reader
    return Case(index, mutation, base.name, what)


# ------------------------------------------------------------------ running one case


class CaseTimeout(BaseException):
    """Raised by the watchdog; a BaseException so that no ``except Exception`` swallows it."""


@contextmanager
def watchdog(seconds: float) -> Iterator[None]:
    """SIGALRM after ``seconds`` raises :class:`CaseTimeout` in the main thread."""
    def fire(_sig: int, _frame: Any) -> None:
        raise CaseTimeout(f"no result after {seconds:g} s")

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _measured(fn: Callable[[], str], timeout_s: float, memory_limit: int,
              trace: bool = True) -> PathResult:
    """Run one path under the watchdog (and tracemalloc unless ``trace`` is False)."""
    if trace:
        tracemalloc.start()
    t0 = time.perf_counter()
    try:
        with watchdog(timeout_s):
            outcome, detail = fn(), ""
    except CaseTimeout as e:
        outcome, detail = "timeout", str(e)
    except MemoryError as e:
        outcome, detail = "memory", f"MemoryError: {e}"
    except Exception as e:  # noqa: BLE001 - what the fuzzing is looking for
        outcome, detail = f"unexpected:{type(e).__name__}", f"{type(e).__name__}: {e}"[:500]
    finally:
        seconds = time.perf_counter() - t0
        peak = tracemalloc.get_traced_memory()[1] if trace else 0
        tracemalloc.stop()
    if "|" in outcome:  # a failure the path found itself: "<class>|<detail>"
        outcome, detail = outcome.split("|", 1)
    if peak > memory_limit and not outcome.startswith(FAILURES):
        outcome, detail = "memory", f"peak {peak / 2**20:.0f} MiB traced"
    return PathResult(outcome, seconds, peak, detail)


def _rejection(e: RecordingRejected, path: Path) -> str:
    if e.reason not in REJECTION_REASONS:
        return f"violation:reason|reason {e.reason!r} not in schemas"
    if not e.message or e.source != str(path):
        return f"violation:message|rejection without a message or naming {e.source!r}"
    return f"rejected:{e.reason}"


def reader_path(path: Path, keep: list[RecordingData]) -> str:
    """read_recording: data or a RecordingRejected (the data is kept for the ingest path)."""
    try:
        keep.append(read_recording(path))
    except RecordingRejected as e:
        return _rejection(e, path)
    return keep[-1].status


def ingest_path(path: Path, data_root: Path, recording: RecordingData | None) -> str:
    """align (must end in data or a RecordingRejected: ``ingest_file`` would turn any other
    error into a rejection) -> ingest_file (the same, and the lake file must lie under the
    data root and hold only plausible values)."""
    if recording is not None:
        try:
            align_recording(recording, limits=DEFAULT_LIMITS)
        except RecordingRejected as e:
            if (r := _rejection(e, path)).startswith("violation"):
                return r
    out = ingest_file(path, data_root, known_sha256s=set(), known_procedures={})
    if out.status == "rejected":
        if out.reason not in REJECTION_REASONS or not out.message:
            return f"violation:reason|{out.reason!r}: {out.message!r}"
        if "MemoryError" in out.message:  # ingest_file turns unknown errors into rejections
            return f"memory|{out.message[:300]}"
        return f"rejected:{out.reason}"
    return _check_lake(out.lake_path, data_root) or out.status


def _check_lake(lake_path: Path | None, data_root: Path) -> str:
    if lake_path is None or not lake_path.is_file():
        return "violation:lake|ingested without a lake file"
    if not lake_path.resolve().is_relative_to(data_root.resolve()):
        return f"violation:path|lake file {lake_path} outside the data root"
    tab = pq.read_table(lake_path)
    lim = DEFAULT_LIMITS
    for arm in ARMS:
        checks = [(s, lim.workspace_m) for s in ("x", "y", "z", "penetration")]
        checks.append(("jaw", lim.jaw_limit_rad))
        for suffix, bound in checks:
            v = tab.column(arm_column(arm, suffix)).to_numpy(zero_copy_only=False)
            v = v[~np.isnan(v)] if v.dtype.kind == "f" else v
            if v.size and not (np.abs(v) <= bound).all():
                return f"violation:lake-values|{arm_column(arm, suffix)} holds {np.abs(v).max():g}"
    return ""


def run_case(path: Path, work: Path, *, timeout_s: float = 30.0, memory_limit: int = 2**30,
             trace_reader: bool = True) -> dict[str, PathResult]:
    """Both paths on one file; ``work`` is a scratch folder (a fresh data root per case).
    ``trace_reader=False`` runs the reader path without tracemalloc (3x faster): the ingest
    path, always traced, reads the same file again inside ``ingest_file``."""
    root = work / "data"
    shutil.rmtree(root, ignore_errors=True)
    read: list[RecordingData] = []
    try:
        out = {"reader": _measured(lambda: reader_path(path, read), timeout_s, memory_limit,
                                   trace=trace_reader)}
        recording = read[0] if read else None
        out["ingest"] = _measured(lambda: ingest_path(path, root, recording), timeout_s,
                                  memory_limit)
        return out
    finally:
        shutil.rmtree(root, ignore_errors=True)
