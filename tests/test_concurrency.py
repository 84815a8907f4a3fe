"""Concurrency with real processes: a publishing run vs readers, two runs, a run killed mid-publish.

Each helper process is ``python -c`` importing the warehouse package; it says ``ready`` on
stdout once it holds what the test is about.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest

import warehouse as wh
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


def _start(script: str, *args: object, env: dict | None = None) -> subprocess.Popen:
    p = subprocess.Popen(
        [sys.executable, "-c", script, *map(str, args)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, **(env or {})},
    )
    line = p.stdout.readline()
    if line.strip() != "ready":
        p.kill()
        raise AssertionError(f"helper did not start: {line!r} {p.stderr.read()}")
    return p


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


def test_reader_waits_then_says_a_run_is_publishing(root, procs):
    p = _start(HOLD_WRITER, root, 30, 0)
    procs.append(p)
    t0 = time.monotonic()
    with pytest.raises(wh.WarehouseBusy) as err:
        wh.connect(root, read_only=True, wait_s=0.6)
    waited = time.monotonic() - t0
    assert 0.5 <= waited < 5
    msg = str(err.value)
    assert "tsc-pipeline run` is publishing" in msg and f"process {p.pid}" in msg
    assert "Try again when it finishes" in msg
    assert err.value.pid == p.pid


def test_reader_gets_in_once_the_publish_ends(root, procs):
    p = _start(HOLD_WRITER, root, 1.0, 30)
    procs.append(p)
    t0 = time.monotonic()
    with wh.reader(root, wait_s=20) as con:
        assert wh.current_model(con, "suturing")["model_id"] == "sut_m2"
    assert time.monotonic() - t0 >= 0.3  # it really waited for the writer
    assert p.stdout.readline().strip() == "closed"  # ... which let go on its own


def test_readers_share_but_block_a_writer(root, procs):
    p = _start(HOLD_READER, root, 30)
    procs.append(p)
    with wh.reader(root, wait_s=1) as con:  # two readers at once are fine
        assert con.execute("SELECT count(*) FROM procedures").fetchall() == [(12,)]
    with pytest.raises(wh.WarehouseBusy, match=f"held by process {p.pid}"):
        wh.connect(root, wait_s=0.3)


def test_second_run_is_refused_naming_the_pid_and_dead_owner_releases(root, procs):
    p = _start(HOLD_RUN_LOCK, root, 30)
    procs.append(p)
    t0 = time.monotonic()
    with pytest.raises(wh.RunLocked, match=rf"another tsc-pipeline run \(pid {p.pid}, started"):
        with wh.run_lock(root, wait_s=0.4):
            pass
    assert time.monotonic() - t0 >= 0.35
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    lock = root / wh.RUN_LOCK_FILE
    assert json.loads(lock.read_text())["pid"] == p.pid  # stale contents, but no lock
    with wh.run_lock(root, wait_s=0):  # the OS released the dead owner's flock
        assert json.loads(lock.read_text())["pid"] == os.getpid()
    assert lock.read_text() == ""


def test_second_run_waits_a_bounded_time_for_the_first(root, procs):
    p = _start(HOLD_RUN_LOCK, root, 1.0)
    procs.append(p)
    with wh.run_lock(root, wait_s=20):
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
