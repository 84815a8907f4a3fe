"""tsc.parallel: chunks of work on several threads, results in the order of a plain loop."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from threadpoolctl import threadpool_info

from tsc import parallel
from tsc.parallel import WORKERS_ENV, default_workers, ordered_map


def _blas_threads() -> int:
    return min(p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas")


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_ordered_map_yields_what_the_plain_loop_does_in_its_order(workers):
    rng = np.random.default_rng(0)
    delays = rng.uniform(0, 0.01, 20)  # later items often finish first

    def work(i):
        time.sleep(delays[i])
        return i * i

    assert list(ordered_map(work, range(20), workers)) == [i * i for i in range(20)]


def test_ordered_map_uses_several_threads_with_blas_held_to_one():
    seen, blas = set(), []

    def work(i):
        seen.add(threading.get_ident())
        blas.append(_blas_threads())
        time.sleep(0.02)
        return i

    assert list(ordered_map(work, range(8), 2)) == list(range(8))
    assert len(seen) == 2 and set(blas) == {1}


def test_ordered_map_keeps_at_most_workers_plus_one_items_in_flight():
    started, done, most = [0], [0], [0]
    lock = threading.Lock()

    def work(i):
        with lock:
            started[0] += 1
        time.sleep(0.005)
        return i

    for _ in ordered_map(work, range(30), 2):
        done[0] += 1
        time.sleep(0.01)  # a slow consumer: the workers must wait for it
        with lock:
            most[0] = max(most[0], started[0] - done[0])
    assert most[0] <= 3


def test_ordered_map_raises_the_exception_of_an_item_at_that_item():
    def work(i):
        if i == 3:
            raise KeyError(i)
        return i

    got = []
    with pytest.raises(KeyError):
        for r in ordered_map(work, range(6), 2):
            got.append(r)
    assert got == [0, 1, 2]


def test_one_item_or_one_worker_is_the_plain_loop_on_this_thread():
    main = threading.get_ident()
    assert list(ordered_map(lambda i: threading.get_ident(), [0], 2)) == [main]
    assert set(ordered_map(lambda i: threading.get_ident(), range(4), 1)) == {main}
    with pytest.raises(ValueError, match="workers"):
        list(ordered_map(abs, [1], 0))


def test_the_default_number_of_workers_is_the_environment_s_or_the_cores_up_to_four(
        monkeypatch):
    monkeypatch.setenv(WORKERS_ENV, "3")
    assert default_workers() == 3
    monkeypatch.setenv(WORKERS_ENV, "0")
    with pytest.raises(ValueError, match=WORKERS_ENV):
        default_workers()
    monkeypatch.delenv(WORKERS_ENV)
    for cores, expected in [(1, 1), (3, 3), (16, 4)]:
        # tsc.parallel looks the cores up as os.sched_getaffinity at call time.
        monkeypatch.setattr(parallel.os, "sched_getaffinity",
                            lambda pid, cores=cores: set(range(cores)), raising=False)
        assert default_workers() == expected


@pytest.mark.parametrize(("cpu_count", "expected"), [(None, 1), (2, 2), (3, 3), (16, 4)])
def test_without_sched_getaffinity_the_default_number_of_workers_is_the_cpu_count_up_to_four(
        monkeypatch, cpu_count, expected):
    monkeypatch.delenv(WORKERS_ENV, raising=False)
    monkeypatch.delattr(parallel.os, "sched_getaffinity", raising=False)  # as off Linux
    monkeypatch.setattr(parallel.os, "cpu_count", lambda: cpu_count)
    assert default_workers() == expected
