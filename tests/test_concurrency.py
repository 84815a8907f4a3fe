"""Concurrency with real processes: a publishing run vs readers, two runs, a run killed mid-publish.

Each helper process is ``python -c`` importing the warehouse package; it says ``ready`` on
stdout once it holds what the test is about.

No test asserts on the wall clock: where the waiting side runs in this process, the ``time``
of its module is a :class:`FakeClock`, and the test checks the sleeps the retry loop made and
the attempts it tried, in order with what the helper process reports.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable

import duckdb
import pytest

import warehouse as wh
from warehouse import db as wh_db
from warehouse import locks as wh_locks
from warehouse.testing import populate

HOLD_WRITER = """
import sys, time
import warehouse as wh
with wh.writer(sys.argv[1]) as con:
    print("ready", flush=True)
    time.sleep(float(sys.argv[2]))
print("closed", flush=True)
time.sleep(float(sys.argv[3]))
"""

# Holds the write connection until told (a line on stdin), says "closed", then stays alive
# holding nothing until told again: whoever gets in meanwhile got in because it closed.
HOLD_WRITER_UNTIL_TOLD = """
import sys
import warehouse as wh
with wh.writer(sys.argv[1]) as con:
    print("ready", flush=True)
    sys.stdin.readline()
print("closed", flush=True)
sys.stdin.readline()
"""

HOLD_RUN_LOCK_UNTIL_TOLD = """
import sys
import warehouse as wh
with wh.run_lock(sys.argv[1]):
    print("ready", flush=True)
    sys.stdin.readline()
print("released", flush=True)
"""

HOLD_READER = """
import sys, time
import warehouse as wh
with wh.reader(sys.argv[1]) as con:
    print("ready", flush=True)
    time.sleep(float(sys.argv[2]))
"""

HOLD_RUN_LOCK = """
import sys, time
import warehouse as wh
with wh.run_lock(sys.argv[1]):
    print("ready", flush=True)
    time.sleep(float(sys.argv[2]))
"""

# Publishes a new suturing model; TSC_TEST_SLEEP_IN_PUBLISH makes it sleep mid-transaction.
PUBLISH = """
import sys
import warehouse as wh
from warehouse.testing import cluster_rows, segmentation_rows
with wh.writer(sys.argv[1]) as con:
    procs = wh.procedures_for_task(con, "suturing")
    trans, segs = [], []
    for p in procs:
        t, s = segmentation_rows(p, [(2.0, 0)])
        trans += t
        segs += s
    model = {"model_id": "sut_m3", "task": "suturing", "params": {}, "n_regimes": 2}
    print("ready", flush=True)
    wh.publish_model(con, model, cluster_rows("suturing", 1), trans, segs,
                     [p["procedure_id"] for p in procs])
print("published", flush=True)
"""


def _start(script: str, *args: object, env: dict | None = None,
           stdin: int | None = None) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-c", script, *map(str, args)],
        stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, **(env or {})},
    )
    line = p.stdout.readline()
    if line.strip() != "ready":
        p.kill()
        raise AssertionError(f"helper did not start: {line!r} {p.stderr.read()}")
    return p


class FakeClock:
    """Stands in for the ``time`` module of warehouse.db / warehouse.locks: ``monotonic()``
    moves only when ``sleep()`` is called, and every sleep is recorded (``on_sleep`` runs
    after it). A loop that keeps reading the clock without ever sleeping would spin forever
    on it: past ``max_reads`` reads it fails instead (a hang guard, not a speed limit).
    It starts at 0.0 so that ``start + waited`` stays exact in floats: from a large start,
    the loop's last, capped sleep can be smaller than the clock's resolution and never
    reach ``wait_s`` (a real clock moves on anyway)."""

    def __init__(self, on_sleep: Callable[[float], None] | None = None,
                 max_reads: int = 500) -> None:
        self.now = 0.0
        self.sleeps: list[float] = []
        self.reads = 0
        self.max_reads = max_reads
        self.on_sleep = on_sleep

    def monotonic(self) -> float:
        self.reads += 1
        if self.reads > self.max_reads:
            raise AssertionError(f"the retry loop read the clock {self.reads} times "
                                 f"(sleeps so far: {self.sleeps})")
        return self.now

    def sleep(self, seconds: float) -> None:
        assert seconds >= 0, seconds
        self.sleeps.append(seconds)
        self.now += seconds
        if self.on_sleep is not None:
            self.on_sleep(seconds)


def _record_db_attempts(monkeypatch, log: list) -> None:
    """Append ``"refused"`` / ``"opened"`` to ``log`` for each ``duckdb.connect`` call."""
    real_connect = duckdb.connect

    def connect(*args, **kwargs):
        try:
            con = real_connect(*args, **kwargs)
        except duckdb.Error:
            log.append("refused")
            raise
        log.append("opened")
        return con

    monkeypatch.setattr(wh_db.duckdb, "connect", connect)


def _record_lock_attempts(monkeypatch, log: list) -> None:
    """Append ``"refused"`` / ``"locked"`` to ``log`` for each non-blocking ``flock``."""
    real_flock = fcntl.flock

    def flock(fd, op):
        if not op & fcntl.LOCK_NB:
            return real_flock(fd, op)
        try:
            real_flock(fd, op)
        except BlockingIOError:
            log.append("refused")
            raise
        log.append("locked")

    monkeypatch.setattr(wh_locks.fcntl, "flock", flock)


@pytest.fixture
def procs():
    started: list[subprocess.Popen] = []
    yield started
    for p in started:  # only the processes this test started
        if p.poll() is None:
            p.kill()
        p.wait()


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    r = tmp_path_factory.mktemp("template") / "data"
    with wh.writer(r) as con:
        populate(con)
    return r


@pytest.fixture
def root(template, tmp_path):
    """A copy of the populated warehouse (closed, so the file is complete)."""
    r = tmp_path / "data"
    shutil.copytree(template, r)
    return r


def test_reader_waits_then_says_a_run_is_publishing(root, procs, monkeypatch):
    p = _start(HOLD_WRITER, root, 30, 0)
    procs.append(p)
    clock, attempts = FakeClock(), []
    monkeypatch.setattr(wh_db, "time", clock)
    _record_db_attempts(monkeypatch, attempts)
    with pytest.raises(wh.WarehouseBusy) as err:
        wh.connect(root, read_only=True, wait_s=0.6)
    # It kept retrying, sleeping between attempts, for its whole wait, and no longer.
    assert len(attempts) > 1 and set(attempts) == {"refused"}, attempts
    assert len(attempts) == len(clock.sleeps) + 1, (attempts, clock.sleeps)
    assert all(s > 0 for s in clock.sleeps), clock.sleeps
    assert sum(clock.sleeps) == pytest.approx(0.6), clock.sleeps
    msg = str(err.value)
    assert "waited 0.6 s" in msg
    assert "tsc-pipeline run` is publishing" in msg and f"process {p.pid}" in msg
    assert "Try again when it finishes" in msg
    assert err.value.pid == p.pid


def test_reader_gets_in_once_the_publish_ends(root, procs, monkeypatch):
    p = _start(HOLD_WRITER_UNTIL_TOLD, root, stdin=subprocess.PIPE)
    procs.append(p)
    events: list[str] = []
    wall_sleep = wh_db.time.sleep  # the real one, taken before the fake clock goes in

    def on_sleep(seconds: float) -> None:
        if "closed" not in events:  # the reader's first wait: now the publish ends
            p.stdin.write("close\n")
            p.stdin.flush()
            events.append(p.stdout.readline().strip())
        else:  # the writer said it closed but DuckDB still refused: retry for real
            wall_sleep(seconds)

    clock = FakeClock(on_sleep)
    monkeypatch.setattr(wh_db, "time", clock)
    _record_db_attempts(monkeypatch, events)
    with wh.reader(root, wait_s=20) as con:
        assert wh.current_model(con, "suturing")["model_id"] == "sut_m2"
    # Refused while the writer held the warehouse, then it waited, and it got in only after
    # the writer closed (not by giving up: it was still within its wait).
    assert events[0] == "refused" and events[-1] == "opened", events
    assert events.index("closed") < events.index("opened"), events
    assert events.count("opened") == 1 and events.count("refused") >= 1, events
    assert clock.sleeps and sum(clock.sleeps) < 20, clock.sleeps
    assert p.poll() is None  # the writer let go of the file; its process did not end


def test_readers_share_but_block_a_writer(root, procs):
    p = _start(HOLD_READER, root, 30)
    procs.append(p)
    with wh.reader(root, wait_s=1) as con:  # two readers at once are fine
        assert con.execute("SELECT count(*) FROM procedures").fetchall() == [(12,)]
    with pytest.raises(wh.WarehouseBusy, match=f"held by process {p.pid}"):
        wh.connect(root, wait_s=0.3)


def test_second_run_is_refused_naming_the_pid_and_dead_owner_releases(
        root, procs, monkeypatch):
    p = _start(HOLD_RUN_LOCK, root, 30)
    procs.append(p)
    clock, attempts = FakeClock(), []
    monkeypatch.setattr(wh_locks, "time", clock)
    _record_lock_attempts(monkeypatch, attempts)
    with pytest.raises(wh.RunLocked, match=rf"another tsc-pipeline run \(pid {p.pid}, started"
                       ) as err:
        with wh.run_lock(root, wait_s=0.4):
            pass
    # It kept retrying, sleeping between attempts, for its whole wait, and no longer.
    assert len(attempts) > 1 and set(attempts) == {"refused"}, attempts
    assert len(attempts) == len(clock.sleeps) + 1, (attempts, clock.sleeps)
    assert all(s > 0 for s in clock.sleeps), clock.sleeps
    assert sum(clock.sleeps) == pytest.approx(0.4), clock.sleeps
    assert "waited 0.4 s" in str(err.value)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    lock = root / wh.RUN_LOCK_FILE
    assert json.loads(lock.read_text())["pid"] == p.pid  # stale contents, but no lock
    with wh.run_lock(root, wait_s=0):  # the OS released the dead owner's flock
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert lock.read_text() == ""


def test_second_run_waits_for_the_first_and_starts_once_it_releases(
        root, procs, monkeypatch):
    p = _start(HOLD_RUN_LOCK_UNTIL_TOLD, root, stdin=subprocess.PIPE)
    procs.append(p)
    events: list[str] = []
    wall_sleep = wh_locks.time.sleep  # the real one, taken before the fake clock goes in

    def on_sleep(seconds: float) -> None:
        if "released" not in events:  # the second run's first wait: now the first one ends
            p.stdin.write("release\n")
            p.stdin.flush()
            events.append(p.stdout.readline().strip())
        else:  # the first run said it let go but the lock was still refused: retry for real
            wall_sleep(seconds)

    clock = FakeClock(on_sleep)
    monkeypatch.setattr(wh_locks, "time", clock)
    _record_lock_attempts(monkeypatch, events)
    with wh.run_lock(root, wait_s=20):
        lock = root / wh.RUN_LOCK_FILE
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    # Refused while the first run held the lock, then it waited, and it took the lock only
    # after the first run released it (not by giving up: it was still within its wait).
    assert events[0] == "refused" and events[-1] == "locked", events
    assert events.index("released") < events.index("locked"), events
    assert events.count("locked") == 1, events
    assert clock.sleeps and sum(clock.sleeps) < 20, clock.sleeps
    assert p.wait(timeout=20) == 0


def test_run_lock_in_the_same_process_is_exclusive(tmp_path):
    with wh.run_lock(tmp_path):
        with pytest.raises(wh.RunLocked, match=f"pid {os.getpid()}"):
            with wh.run_lock(tmp_path, wait_s=0.1):
                pass
    with wh.run_lock(tmp_path):
        pass


def _snapshot(con):
    return {
        t: con.execute(f"SELECT count(*) FROM {t}").fetchall()[0][0]
        for t in ("models", "transition_clusters", "transitions", "segments",
                  "model_procedures", "current_segments")
    }


def test_kill_during_publish_keeps_previous_model(root, procs):
    with wh.reader(root) as con:
        before = _snapshot(con)
    p = _start(PUBLISH, root, env={wh.TEST_SLEEP_ENV: "30"})
    procs.append(p)
    line = p.stderr.readline()
    assert wh.TEST_SLEEP_ENV in line, line  # inside the transaction, between inserts
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    with wh.reader(root, wait_s=5) as con:
        assert wh.current_model(con, "suturing")["model_id"] == "sut_m2"
        assert _snapshot(con) == before
        for t in ("models", "transition_clusters", "transitions", "segments"):
            assert con.execute(f"SELECT count(*) FROM {t} WHERE model_id = 'sut_m3'"
                               ).fetchall() == [(0,)], t
    # The warehouse is still writable, and the same publish now goes through.
    p2 = _start(PUBLISH, root)
    procs.append(p2)
    assert p2.wait(timeout=60) == 0, p2.stderr.read()
    with wh.reader(root) as con:
        assert wh.current_model(con, "suturing")["model_id"] == "sut_m3"
        assert con.execute("SELECT count(*) FROM models WHERE task = 'suturing' AND is_current"
                           ).fetchall() == [(1,)]
