"""Ingest speed and memory: ingest.reader.read_recording against the mcap_ros2 decoding path.

Both sides produce the same thing (per-topic numpy arrays of every contract field) from the
same files, in one process, alternating runs (best of --repeat):

* ``mcap_ros2``: ``mcap.reader.make_reader(..., decoder_factories=[DecoderFactory()])``
  ``.iter_decoded_messages(log_time_order=False)``, fields gathered into lists -> numpy.
* ``iter_messages`` (reference, no decoding at all): mcap's undecoded message iterator.
* ``read_recording``: this project's reader (bulk numpy CDR decoding; also checks CRCs and
  computes the file's sha256).

Then peak memory (RSS of a fresh process per reader) on a one-hour, 12-topic, 100 Hz recording
(and the mcap_ros2 path on a shorter one: it needs minutes for the hour), also of
read_recording followed by align_recording (what ingest_file does before the lake write).

    .venv/bin/python benchmarks/ingest.py            # full run, writes RESULTS-ingest.md
    .venv/bin/python benchmarks/ingest.py --quick    # shorter files, no results file
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ingest.reader import read_recording  # noqa: E402
from ingest.writer import example_streams, write_demo, write_recording  # noqa: E402
from schemas.topics import GESTURE, GRASP, parse_topic  # noqa: E402

META = {"procedure_id": "bench", "task": "suturing"}
MASTERS = ("MTML", "MTMR")  # with PSM1/PSM2's five topics each: 12 topics (+ gestures)


def _getter(path: str):
    parts = []
    for p in path.split("."):
        if p.endswith("]"):
            name, idx = p[:-1].split("[")
            parts.append((name, int(idx)))
        else:
            parts.append((p, None))

    def get(obj):
        for name, idx in parts:
            obj = getattr(obj, name)
            if idx is not None:
                obj = obj[idx]
        return obj

    return get


def mcap_ros2_path(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """The competitor: mcap_ros2 decoding, same output as read_recording."""
    acc: dict[str, tuple[list[int], dict[str, list], list]] = {}
    getters: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, ch, msg, dec in reader.iter_decoded_messages(log_time_order=False):
            topic = ch.topic
            if topic not in acc:
                parsed = parse_topic(topic)
                if parsed is None:
                    continue
                spec = parsed[0]
                getters[topic] = [(f.suffix, _getter(f.path)) for f in spec.fields]
                acc[topic] = ([], {f.suffix: [] for f in spec.fields}, spec)
            times, vals, _spec = acc[topic]
            times.append(msg.log_time)
            for suffix, get in getters[topic]:
                vals[suffix].append(get(dec))
    out = {}
    for topic, (times, vals, spec) in acc.items():
        dt = bool if spec is GRASP else object if spec is GESTURE else np.float64
        out[topic] = {"log_time_ns": np.asarray(times, np.int64),
                      **{k: np.asarray(v, dtype=dt) for k, v in vals.items()}}
    return out


def iter_messages_path(path: Path) -> int:
    n = 0
    with open(path, "rb") as f:
        for _ in make_reader(f).iter_messages(log_time_order=False):
            n += 1
    return n


def ours(path: Path) -> dict[str, dict[str, np.ndarray]]:
    recording = read_recording(path)
    assert recording.status == "ok", recording.salvage_note
    return {t: {"log_time_ns": ta.log_time_ns, **ta.values} for t, ta in recording.topics.items()}


def ours_aligned(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """read_recording then align_recording (what ingest_file does before the lake write):
    the result counted is the reader's arrays, the peak includes the aligned table."""
    from ingest.align import align_recording

    recording = read_recording(path)
    aligned = align_recording(recording)
    assert aligned.n_frames > 0
    return {t: {"log_time_ns": ta.log_time_ns, **ta.values} for t, ta in recording.topics.items()}


def _count(result) -> int:
    return sum(len(v["log_time_ns"]) for v in result.values())


def _best(fn, path, repeat):
    best, out = float("inf"), None
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        out = fn(path)
        best = min(best, time.perf_counter() - t0)
    return best, out


def _same(a, b) -> None:
    assert set(a) == set(b), (set(a) ^ set(b))
    for t in a:
        for k in a[t]:
            np.testing.assert_array_equal(a[t][k], b[t][k], err_msg=f"{t} {k}")


def _child(which: str, path: Path) -> None:
    """Run one reader in this (fresh) process and print its peak RSS as JSON."""
    t0 = time.perf_counter()
    n, size = 0, 0
    if which != "baseline":
        out = {"ours": ours, "ours+align": ours_aligned, "mcap_ros2": mcap_ros2_path}[which](path)
        n = _count(out)
        size = sum(v.nbytes for d in out.values() for v in d.values())
    dt = time.perf_counter() - t0
    # VmHWM is this address space's high-water mark; ru_maxrss would also count the parent's
    # RSS at fork, because Linux carries it across exec
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                rss = int(line.split()[1]) * 1024
    except OSError:
        pass
    print(json.dumps({"messages": n, "seconds": dt, "peak_rss": rss, "result_bytes": size}))


def _measure(which: str, path: Path) -> dict:
    res = subprocess.run(
        [sys.executable, __file__, "--child", which, str(path)],
        check=True, capture_output=True, text=True,
    )
    return json.loads(res.stdout.strip().splitlines()[-1])


class _Report:
    """Prints each line as it is measured and keeps it for the results file."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def say(self, s: str = "") -> None:
        print(s, flush=True)
        self.lines.append(s)


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short files, no results file")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--hour-s", type=float, default=None, help="length of the memory file")
    ap.add_argument("--competitor-s", type=float, default=None,
                    help="length of the file the mcap_ros2 path's memory is measured on "
                    "(default 10 min: on the hour it takes several minutes)")
    ap.add_argument("--child", nargs=2, metavar=("READER", "FILE"), help=argparse.SUPPRESS)
    return ap.parse_args(argv)


def speed_files(tmp: Path, session_s: float) -> dict[str, Path]:
    """Write the files the speed is measured on: {table label: path}."""
    files = {}
    p = tmp / "session.mcap"
    write_recording(p, META, example_streams(session_s, masters=MASTERS, seed=1))
    files[f"{session_s:.0f} s, 12 topics + gestures, zstd"] = p
    try:
        from tsc.synthetic import simulate_task

        demo = simulate_task("suturing", 1, seed=3)[0]
        p = tmp / "demo.mcap"
        write_demo(p, demo, seed=3)
        files[f"simulated suturing demo ({demo.t_s[-1]:.0f} s, write_demo)"] = p
    except ImportError:
        pass
    return files


def speed_table(files: dict[str, Path], repeat: int, report: _Report) -> None:
    """Best-of-``repeat`` rates of the three readers on each file, as a table."""
    say = report.say
    say(f"## Speed (best of {repeat}, one process, same files)")
    say()
    say("| file | messages | MB | mcap_ros2 msg/s | iter_messages msg/s (undecoded) "
        "| read_recording msg/s | ratio vs mcap_ros2 |")
    say("| --- | --- | --- | --- | --- | --- | --- |")
    ratios = []
    for name, path in files.items():
        t_theirs, theirs = _best(mcap_ros2_path, path, repeat)
        t_raw, n_raw = _best(iter_messages_path, path, repeat)
        t_ours, mine = _best(ours, path, repeat)
        _same(mine, theirs)  # the speed is not bought with different numbers
        n = _count(mine)
        ratio = t_theirs / t_ours
        ratios.append(ratio)
        say(f"| {name} | {n} | {path.stat().st_size / 1e6:.1f} | {n / t_theirs:,.0f} | "
            f"{n_raw / t_raw:,.0f} | {n / t_ours:,.0f} | **{ratio:.1f}x** |")
    say()
    say(f"read_recording is {min(ratios):.1f}x to {max(ratios):.1f}x faster than the "
        "mcap_ros2 decoding path (outputs checked equal).")
    say()


def memory_plan(hour_s: float, competitor_s: float) -> list[tuple[float, tuple[str, ...]]]:
    """Which readers' memory is measured on a file of which length (s)."""
    mem_files = [(hour_s, ("baseline", "ours", "ours+align"))]
    mem_files.append((competitor_s, ("ours", "mcap_ros2")))
    if competitor_s == hour_s:
        mem_files = [(hour_s, ("baseline", "ours", "ours+align", "mcap_ros2"))]
    return mem_files


def memory_table(tmp: Path, mem_files: list[tuple[float, tuple[str, ...]]],
                 report: _Report) -> None:
    """Peak RSS of a fresh process per reader and file, as a table."""
    say = report.say
    say("## Memory: peak RSS of a fresh process reading one file, 12 topics (+ gestures)")
    say()
    say("RSS includes the interpreter and imported libraries: `baseline` is a process that "
        "imports everything and reads nothing.")
    say()
    say("| file | reader | messages | time | peak RSS | over baseline | result arrays |")
    say("| --- | --- | --- | --- | --- | --- | --- |")
    base = None
    for dur, readers in mem_files:
        p = tmp / f"mem_{dur:.0f}.mcap"
        t0 = time.perf_counter()
        write_recording(p, META, example_streams(dur, masters=MASTERS, seed=2))
        t_write = time.perf_counter() - t0
        mb = p.stat().st_size / 1e6
        label = f"{dur / 60:.0f} min, {mb:.0f} MB (written in {t_write:.0f} s)"
        for which in readers:
            m = _measure(which, p)
            if which == "baseline":
                base = m["peak_rss"]
            over = f"{(m['peak_rss'] - base) / 2**20:,.0f} MiB" if base else "-"
            name = {"ours": "read_recording", "ours+align": "read_recording + align_recording",
                    "mcap_ros2": "mcap_ros2 path"}.get(which, which)
            say(f"| {label} | {name} | {m['messages']} | {m['seconds']:.1f} s | "
                f"{m['peak_rss'] / 2**20:,.0f} MiB | {over} | "
                f"{m['result_bytes'] / 2**20:,.0f} MiB |")
    say()


def write_results(lines: list[str], argv: list[str] | None) -> None:
    """Write RESULTS-ingest.md next to this script."""
    out = Path(__file__).with_name("RESULTS-ingest.md")
    cmd = " ".join(["benchmarks/ingest.py", *(argv if argv is not None else sys.argv[1:])])
    out.write_text(
        f"# Ingest benchmark\n\nMeasured by `.venv/bin/python {cmd}` (writes this file). "
        "2-core machine shared with other jobs: absolute rates vary by 2-4x between runs, "
        "the ratio is measured within one run on the same files.\n\n"
        + "\n".join(lines) + "\n"
    )
    print(f"wrote {out}")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.child:
        _child(args.child[0], Path(args.child[1]))
        return 0
    session_s = 60.0 if args.quick else 300.0
    hour_s = args.hour_s or (600.0 if args.quick else 3600.0)
    args.competitor_s = args.competitor_s or (120.0 if args.quick else 600.0)
    report = _Report()

    with tempfile.TemporaryDirectory() as tmp:
        files = speed_files(Path(tmp), session_s)
        speed_table(files, args.repeat, report)
        memory_table(Path(tmp), memory_plan(hour_s, args.competitor_s), report)

    if not args.quick:
        write_results(report.lines, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
