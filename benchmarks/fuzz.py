"""Long fuzzing runs of the ingest path (ingest.fuzz): outcomes by mutation class.

Each case is one seeded mutant (case ``i`` of ``--seed`` is always the same file) run through
``read_recording`` (reader) and through ``align_recording`` + ``ingest_file`` (ingest: read ->
align -> lake), in a worker process under a per-case watchdog (SIGALRM) with tracemalloc and
the RSS high-water mark reset per path (``/proc/self/clear_refs``). The worker's address space
is capped (``--address-space-gib``, default 4), so a runaway allocation fails as a
MemoryError instead of taking the machine; a worker that stops answering (a hang in C) is
killed after twice the watchdog and the case counted as a timeout; one that dies is restarted
and the case counted as unexpected. A memory blow-up is a peak over 1 GiB (traced or RSS).

    .venv/bin/python benchmarks/fuzz.py --cases 3000        # writes benchmarks/results/fuzz.md
    .venv/bin/python benchmarks/fuzz.py --cases 200 --no-write
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import select
import subprocess
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CONFORMANCE = ROOT / ".." / "shared" / "fixtures" / "mcap-conformance"
BLOW_UP = 2**30
PATHS = ("reader", "ingest")


# ------------------------------------------------------------------ worker


def _rss_reset() -> int:
    """Reset this process's RSS high-water mark (Linux); returns the current RSS in bytes."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass
    return _status("VmRSS")


def _status(key: str) -> int:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def worker(seed: int, work: Path, timeout_s: float, address_space_gib: float) -> None:
    """Answer case indices read from stdin with one JSON line each on stdout."""
    limit = int(address_space_gib * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    # answers go to the original stdout; anything a library prints goes to stderr
    answers = os.fdopen(os.dup(1), "w", buffering=1)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    import ingest.fuzz as F

    bases = F.make_bases(work / "bases", CONFORMANCE if CONFORMANCE.is_dir() else None)
    print(json.dumps({"ready": len(bases)}), file=answers)
    path = work / "case.mcap"
    for line in sys.stdin:
        index = int(line)
        case = F.make_case(bases, seed, index, path)
        out = {"index": index, "mutation": case.mutation, "base": case.base, "what": case.what}
        rss0 = _rss_reset()
        results = F.run_case(path, work, timeout_s=timeout_s, memory_limit=BLOW_UP)
        # both paths share one RSS window: the ingest path re-reads the file anyway
        rss_peak = max(_status("VmHWM") - rss0, 0)
        for name, r in results.items():
            outcome = r.outcome
            if rss_peak > BLOW_UP and not r.failed:
                outcome = "memory"
            out[name] = {"outcome": outcome, "seconds": r.seconds, "peak": r.peak_bytes,
                         "rss_peak": rss_peak, "detail": r.detail}
        print(json.dumps(out), file=answers)


# ------------------------------------------------------------------ parent


class Worker:
    def __init__(self, args: argparse.Namespace, work: Path):
        self.proc = subprocess.Popen(
            [sys.executable, __file__, "--worker", "--seed", str(args.seed), "--work", str(work),
             "--timeout", str(args.timeout), "--address-space-gib", str(args.address_space_gib)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1,
        )
        self.line(600.0)  # "ready" once the bases are written

    def line(self, timeout: float) -> str | None:
        ready, _, _ = select.select([self.proc.stdout], [], [], timeout)
        if not ready:
            return None
        return self.proc.stdout.readline() or None

    def ask(self, index: int, timeout: float) -> dict | str:
        self.proc.stdin.write(f"{index}\n")
        self.proc.stdin.flush()
        got = self.line(timeout)
        if got is None:
            return "timeout" if self.proc.poll() is None else f"crash:{self.proc.poll()}"
        return json.loads(got)

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


def run(args: argparse.Namespace) -> list[dict]:
    results = []
    with tempfile.TemporaryDirectory(prefix="tsc-fuzz-") as tmp:
        w = Worker(args, Path(tmp))
        t0 = time.perf_counter()
        for i in range(args.cases):
            got = w.ask(i, 2 * args.timeout + 30)
            if isinstance(got, str):  # the worker hung in C or died: restart it
                w.kill()
                failed = {"outcome": "timeout" if got == "timeout" else f"unexpected:{got}",
                          "seconds": 2 * args.timeout + 30, "peak": 0, "rss_peak": 0,
                          "detail": f"worker {got}"}
                got = {"index": i, "mutation": "?", "base": "?", "what": "?",
                       "reader": failed, "ingest": failed}
                w = Worker(args, Path(tmp))
            results.append(got)
            if (i + 1) % 250 == 0:
                print(f"{i + 1} cases, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        w.kill()
    return results


def _kind(outcome: str) -> str:
    return outcome.split(":")[0]


def table(results: list[dict], path: str) -> list[str]:
    """One row per mutation class: outcomes of ``path`` (reader | ingest)."""
    rows = defaultdict(list)
    for r in results:
        rows[r["mutation"]].append(r[path])
    lines = [
        "| mutation | cases | ok | salvaged | rejected (by reason) | unexpected | timeout "
        "| memory > 1 GiB | violations | max s | max traced MiB | max RSS MiB |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for mutation in sorted(rows):
        lines.append(_row(mutation, rows[mutation]))
    lines.append(_row("**all**", [r[path] for r in results]))
    return lines


def _row(name: str, rs: list[dict]) -> str:
    kinds = Counter(_kind(r["outcome"]) for r in rs)
    reasons = Counter(r["outcome"].split(":", 1)[1] for r in rs
                      if _kind(r["outcome"]) == "rejected")
    by_reason = ", ".join(f"{k} {v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1]))
    rejected = f"{kinds['rejected']}" + (f" ({by_reason})" if by_reason else "")
    return (f"| {name} | {len(rs)} | {kinds['ok']} | {kinds['salvaged']} | {rejected} | "
            f"{kinds['unexpected']} | {kinds['timeout']} | {kinds['memory']} | "
            f"{kinds['violation']} | "
            f"{max(r['seconds'] for r in rs):.2f} | {max(r['peak'] for r in rs) / 2**20:.0f} | "
            f"{max(r['rss_peak'] for r in rs) / 2**20:.0f} |")


def report(results: list[dict], args: argparse.Namespace, seconds: float) -> str:
    failures = [(r, p) for r in results for p in PATHS
                if _kind(r[p]["outcome"]) in ("unexpected", "timeout", "memory", "violation")]
    cmd = " ".join(["benchmarks/fuzz.py", *sys.argv[1:]])
    out = [
        "# Fuzzing the ingest path",
        "",
        f"`.venv/bin/python {cmd}`: {args.cases} cases, seed {args.seed}, watchdog "
        f"{args.timeout:g} s per path, {seconds:.0f} s in all (2-core machine shared with other "
        "jobs). Mutation classes and the paths are described in `ingest/fuzz.py`; a blow-up is "
        "a peak over 1 GiB (tracemalloc, or the process's RSS high-water mark over the case).",
        "",
        "## reader: `read_recording`",
        "",
        *table(results, "reader"),
        "",
        "## ingest: `align_recording` + `ingest_file` (read -> align -> lake)",
        "",
        *table(results, "ingest"),
        "",
        f"**{len(failures)} failures** (unexpected exceptions, timeouts, memory blow-ups, "
        "violated invariants).",
    ]
    for r, p in failures[:30]:
        out.append(f"- case {r['index']} ({r['mutation']}, {r['base']}: {r['what']}), {p}: "
                   f"{r[p]['outcome']}: {r[p]['detail']}")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=30.0, help="watchdog per path, seconds")
    ap.add_argument("--address-space-gib", type=float, default=4.0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "fuzz.md")
    ap.add_argument("--no-write", action="store_true", help="print the tables only")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--work", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.seed, args.work, args.timeout, args.address_space_gib)
        return 0
    t0 = time.perf_counter()
    results = run(args)
    text = report(results, args, time.perf_counter() - t0)
    print(text)
    if not args.no_write:
        from ingest.atomic import atomic_output

        args.out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(args.out) as fh:
            fh.write(text.encode())
        print(f"wrote {args.out}")
    failed = sum(_kind(r[p]["outcome"]) in ("unexpected", "timeout", "memory", "violation")
                 for r in results for p in PATHS)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
