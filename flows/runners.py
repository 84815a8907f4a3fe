"""Task runner choice: threads by default, Dask for scale-out (``--runner dask``)."""

from __future__ import annotations

import os
from typing import Any

RUNNERS: tuple[str, ...] = ("threads", "dask")
DEFAULT_RUNNER = "threads"


def default_runner_workers() -> int:
    """Parallel tasks of a local runner (``--workers``' default): the cores this process may
    run on. Not ``tsc.parallel.default_workers``, the fit's threads, which stops at 4 for
    memory: an ingest or feature task holds one recording, not a chunk of a task's fit."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def make_task_runner(
    kind: str = DEFAULT_RUNNER,
    dask_address: str | None = None,
    max_workers: int | None = None,
) -> Any:
    """A Prefect task runner.

    ``threads``: ``ThreadPoolTaskRunner(max_workers)``. ``dask``: ``prefect_dask.DaskTaskRunner``
    connected to ``dask_address`` (an existing ``tcp://host:port`` scheduler) or, without an
    address, to a temporary local cluster of ``max_workers`` single-threaded worker processes.

    Workers of an existing cluster run the ingest and feature tasks themselves: they need this
    package installed and the recordings and the data root at the same paths (a shared
    filesystem). The warehouse is only ever written by the flow's own process.
    """
    if kind not in RUNNERS:
        raise ValueError(f"unknown task runner {kind!r}; choose one of {', '.join(RUNNERS)}")
    if dask_address and kind != "dask":
        raise ValueError("--dask-address needs --runner dask")
    workers = max_workers or default_runner_workers()
    if kind == "threads":
        from prefect.task_runners import ThreadPoolTaskRunner

        return ThreadPoolTaskRunner(max_workers=workers)
    from prefect_dask import DaskTaskRunner

    if dask_address:
        return DaskTaskRunner(address=dask_address)
    # One thread per worker process: the ingest and feature work holds the GIL.
    return DaskTaskRunner(
        cluster_kwargs={"n_workers": workers, "threads_per_worker": 1, "processes": True}
    )
