"""Shared test fixtures.

Prefect reads its settings when it is first imported, so the environment is prepared here at
import time, before any test module imports Prefect: a private temporary PREFECT_HOME (cached
task results and the harness database must not leak between sessions), no telemetry, and a
generous ephemeral-server start timeout for cold CI machines.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from collections.abc import Iterator

import pytest

_PREFECT_HOME = tempfile.mkdtemp(prefix="tsc-test-prefect-")
atexit.register(shutil.rmtree, _PREFECT_HOME, ignore_errors=True)
os.environ["PREFECT_HOME"] = _PREFECT_HOME
os.environ.pop("PREFECT_API_URL", None)  # never talk to a real server from tests
os.environ.setdefault("DO_NOT_TRACK", "1")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS", "120")
os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")


@pytest.fixture(scope="session")
def prefect_harness() -> Iterator[str]:
    """A Prefect test server for the whole session (started once: ~15-20 s); yields its API
    URL so subprocesses (``python -m flows.cli``) can use the same server instead of starting
    their own ephemeral one."""
    from prefect.settings import PREFECT_API_URL
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        yield str(PREFECT_API_URL.value())


@pytest.fixture
def cli_env(prefect_harness: str) -> dict[str, str]:
    """Environment for a ``python -m flows.cli`` subprocess on the session's Prefect server."""
    env = dict(os.environ)
    env["PREFECT_API_URL"] = prefect_harness
    env.pop("TSC_DATA", None)
    return env


# --- simulator recordings ------------------------------------------------------------------

#: Lake kinematics rate of the end-to-end tests: 10 Hz, the pipeline's default *model* rate
#: (ingest.features.DEFAULT_MODEL_RATE_HZ), so the features keep every lake row; the lake's
#: own default is 30 Hz (flows.ingest_flow.PIPELINE_RATE_HZ; the demo-accuracy test runs at
#: it). Spelled out so the tests do not change if those defaults do.
TEST_RATE_HZ = 10.0
TWO_TASKS = ("suturing", "circle_cutting")


@pytest.fixture(scope="session")
def sim_recordings(tmp_path_factory: pytest.TempPathFactory):
    """Simulator recordings of two tasks (3 procedures each) plus the demo's bad files
    (truncated -> salvaged, not MCAP -> rejected, a byte-identical copy -> skipped).
    Read-only for tests: copy before changing."""
    from flows.demo import write_demo_recordings

    out = tmp_path_factory.mktemp("recordings")
    write_demo_recordings(out, n_per_task=3, tasks=TWO_TASKS, seed=7)
    return out


@pytest.fixture(scope="session")
def extra_suturing_recording(tmp_path_factory: pytest.TempPathFactory):
    """One more suturing recording (another seed: a new procedure id), in its own folder."""
    from ingest.writer import write_demo
    from tsc.synthetic import simulate_task

    out = tmp_path_factory.mktemp("extra")
    (demo,) = simulate_task("suturing", 1, seed=99)
    demo.procedure_id = "suturing_extra_001"
    return write_demo(out / "suturing_extra_001.mcap", demo, seed=99)


# --- helpers of the end-to-end tests -------------------------------------------------------


def run_flows(paths, data, **kw):
    """``flows.nightly.run_pipeline`` on ``paths`` into ``data`` at the tests' rate."""
    from flows.nightly import run_pipeline

    kw.setdefault("rate_hz", TEST_RATE_HZ)
    return run_pipeline(paths=[str(p) for p in paths], data_root=str(data), **kw)


def sql_rows(data, sql: str, params: list | None = None) -> list[tuple]:
    """Rows of a read-only query on ``data``'s warehouse (connection closed afterwards)."""
    import warehouse

    with warehouse.reader(data) as con:
        return con.execute(sql, params or []).fetchall()
