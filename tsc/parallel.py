"""Chunks of a fit's linear work on every core, in the order of a plain loop.

The fit's per-row work (building n(t), labelling it with the regime DP-GMM, scoring the
boundaries of the dynamics merge) is numpy and BLAS on arrays of ~260,000 rows, code that
releases the GIL: threads run it on every core without copying the procedures into worker
processes. BLAS's own threads do not: its products here are ``(8192, 28) @ (28, 560)``, where
OpenBLAS's two threads cost more in hand-off than they save (on 2 cores the labelling takes
1.5x the time and 1.7x the CPU with them), so BLAS is held to one thread while the workers
run. A row's label does not depend on which thread computes it nor on how many BLAS threads
there are (the products of one row are the same kernel either way), so the results are those
of the sequential loop.

The limit is the process's (BLAS has one setting): BLAS work of *other* threads in the
meantime also runs on one BLAS thread. The pipeline fits its tasks one after the other, so
nothing else runs then; a caller fitting two models at once in one process should set
``TSC_WORKERS=1``, as a DP-GMM fit rounds differently with another BLAS thread count (the
fit's result already depends on the machine's core count through it).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from threadpoolctl import threadpool_limits

T = TypeVar("T")
R = TypeVar("R")

#: Environment variable overriding the number of worker threads (1: the plain loop).
WORKERS_ENV = "TSC_WORKERS"


def default_workers() -> int:
    """``TSC_WORKERS`` if set, else the cores this process may run on (at most 4: beyond, the
    chunks in flight cost memory for little gain)."""
    env = os.environ.get(WORKERS_ENV)
    if env:
        n = int(env)
        if n < 1:
            raise ValueError(f"{WORKERS_ENV} must be an integer >= 1, got {env!r}")
        return n
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(4, cores))


def ordered_map(fn: Callable[[T], R], items: Iterable[T],
                workers: int | None = None) -> Iterator[R]:
    """``fn(item)`` for every item, yielded in the order of ``items``, computed by ``workers``
    threads (``None``: :func:`default_workers`) with BLAS held to one thread meanwhile. At most
    ``workers + 1`` items are in flight (their memory is bounded, whatever the number of
    items); an exception in ``fn`` is raised here, at its item. ``workers=1``, or a single
    item, is the plain loop on the calling thread (BLAS left as it is)."""
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise ValueError(f"workers must be >= 1, got {workers!r}")
    items = list(items)
    if n == 1 or len(items) <= 1:
        yield from map(fn, items)
        return
    with threadpool_limits(limits=1, user_api="blas"), ThreadPoolExecutor(n) as pool:
        pending: deque = deque()
        for item in items:
            pending.append(pool.submit(fn, item))
            if len(pending) > n:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
