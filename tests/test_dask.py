"""Scale-out: the ingest on a dask.distributed cluster gives the same warehouse as threads."""

from __future__ import annotations

import pytest

from schemas.warehouse import PROCEDURES
from tests.conftest import TEST_RATE_HZ

pytestmark = pytest.mark.slow

# ingested_at is the wall clock of the run: everything else must be identical.
_COLUMNS = [c for c in PROCEDURES.column_names if c != "ingested_at"]


def _procedures(data):
    import warehouse

    with warehouse.reader(data) as con:
        return con.execute(
            f"SELECT {', '.join(_COLUMNS)} FROM procedures ORDER BY procedure_id").fetchall()


def _rejections(data):
    import warehouse

    with warehouse.reader(data) as con:
        return con.execute("SELECT source_uri, source_sha256, reason FROM rejected_recordings "
                           "ORDER BY source_uri").fetchall()


def test_ingest_on_local_dask_cluster_matches_threads(prefect_harness, sim_recordings, tmp_path):
    from distributed import LocalCluster

    from flows.nightly import run_pipeline

    threads = run_pipeline([str(sim_recordings)], str(tmp_path / "threads"), ingest_only=True,
                           rate_hz=TEST_RATE_HZ)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        dask = run_pipeline([str(sim_recordings)], str(tmp_path / "dask"), ingest_only=True,
                            rate_hz=TEST_RATE_HZ, runner="dask",
                            dask_address=cluster.scheduler_address)
    assert dask.ok and threads.ok
    assert sorted(dask.ingested) == sorted(threads.ingested) and len(dask.ingested) == 6
    rows = _procedures(tmp_path / "dask")
    assert len(rows) == 7
    assert rows == _procedures(tmp_path / "threads")
    assert _rejections(tmp_path / "dask") == _rejections(tmp_path / "threads")
