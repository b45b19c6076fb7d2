"""Worker processes for runs in parallel, each with one BLAS thread.

A worker is one process per core; OpenBLAS's own threads in two workers on two cores fight over
them (measured on a 60-run study on the 2-core machine: 1.71x with 2 workers and threaded BLAS,
2.00x single-threaded; one worker alone is also a little faster single-threaded, the matrices
of one run being small). One thread everywhere also makes the floating-point summation order,
hence the results, independent of the number of workers.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Sequence

from threadpoolctl import threadpool_limits

_LIMITED = False


def limit_blas_threads() -> None:
    """One BLAS thread for the rest of this (worker) process's life."""
    global _LIMITED
    if not _LIMITED:
        threadpool_limits(limits=1, user_api="blas")
        _LIMITED = True


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    """One BLAS thread inside the block (for jobs run inline in the caller's process)."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """Worker processes that run with one BLAS thread each."""
    return ProcessPoolExecutor(max_workers=workers, initializer=limit_blas_threads)


def default_workers() -> int:
    """Two at most: the machines this runs on have two cores."""
    return max(1, min(2, os.cpu_count() or 1))


def parallel_map(
    function: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    chunksize: int = 1,
) -> list[Any]:
    """``[function(job) for job in jobs]`` in ``workers`` processes (inline for one worker)."""
    workers = workers or default_workers()
    results: list[Any] = []
    if workers <= 1:
        with single_blas_thread():
            for number, result in enumerate(map(function, jobs), start=1):
                results.append(result)
                if progress:
                    progress(number, len(jobs))
        return results
    with worker_pool(workers) as pool:
        for number, result in enumerate(pool.map(function, jobs, chunksize=chunksize), start=1):
            results.append(result)
            if progress:
                progress(number, len(jobs))
    return results


def completed(
    function: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int | None = None,
) -> Iterator[Any]:
    """``function(job)`` for every job, yielded as each finishes (inline for one worker; at most
    two jobs per worker queued at a time, so that a caller storing results as they come loses at
    most the jobs in flight when killed)."""
    workers = workers or default_workers()
    if workers <= 1:
        with single_blas_thread():
            for job in jobs:
                yield function(job)
        return
    queue = iter(jobs)
    with worker_pool(workers) as pool:
        pending = set()
        for job in queue:
            pending.add(pool.submit(function, job))
            if len(pending) >= 2 * workers:
                break
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in finished:
                yield future.result()
                job = next(queue, None)
                if job is not None:
                    pending.add(pool.submit(function, job))
