"""Worker processes for runs in parallel, each with one BLAS thread, that fail cleanly.

A worker is one process per core; OpenBLAS's own threads in two workers on two cores fight over
them (measured on a 60-run study on the 2-core machine: 1.71x with 2 workers and threaded BLAS,
2.00x single-threaded; one worker alone is also a little faster single-threaded, the matrices
of one run being small). One thread everywhere also makes the floating-point summation order,
hence the results, independent of the number of workers.

Faults:

* A worker that dies (killed, out of memory) breaks its pool. :func:`resilient_map` starts a
  fresh pool and runs the jobs that were in flight again, each at most ``attempts`` times in all
  and one such suspect at a time (so a job that kills its worker every time cannot take the
  others with it); a job that lost its worker ``attempts`` times yields :class:`WorkerLost` as its
  result and the rest go on.
* Workers die with the process that started them (``PR_SET_PDEATHSIG`` on Linux, and a check of
  the parent at start-up): killing a sweep does not leave its workers computing.
* An exception in the caller (Ctrl-C, a failed write) terminates the workers at once instead of
  waiting for the jobs in flight.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
from collections import Counter, deque
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Sequence

from threadpoolctl import threadpool_limits

_LIMITED = False

ATTEMPTS = 3
"""How many times a job may lose its worker before it is reported lost."""

_PR_SET_PDEATHSIG = 1


class WorkerLost(RuntimeError):
    """A worker process died (was killed, ran out of memory) while running a job, every attempt."""


def limit_blas_threads() -> None:
    """One BLAS thread for the rest of this (worker) process's life."""
    global _LIMITED
    if not _LIMITED:
        threadpool_limits(limits=1, user_api="blas")
        _LIMITED = True


def die_with_parent(parent_pid: int) -> None:
    """Have the kernel kill this process when its parent dies (Linux); exit now if it already has."""
    library = ctypes.util.find_library("c")
    if library is not None:
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(library, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


def _initialise_worker(parent_pid: int) -> None:
    die_with_parent(parent_pid)
    # the parent handles Ctrl-C (it terminates its workers); a worker ignores it, and is ended by
    # SIGTERM whatever handler it inherited
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    limit_blas_threads()


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    """One BLAS thread inside the block (for jobs run inline in the caller's process)."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def worker_pool(workers: int) -> ProcessPoolExecutor:
    """Worker processes that run with one BLAS thread each and die with this process."""
    return ProcessPoolExecutor(max_workers=workers, initializer=_initialise_worker, initargs=(os.getpid(),))


def terminate(pool: ProcessPoolExecutor) -> None:
    """Stop a pool now: cancel what has not started, kill what runs."""
    processes = list(getattr(pool, "_processes", {}).values())  # the executor has no public handle on them
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        with contextlib.suppress(Exception):
            process.kill()
    for process in processes:
        with contextlib.suppress(Exception):
            process.join(timeout=5)


def default_workers() -> int:
    """Two at most: the machines this runs on have two cores."""
    return max(1, min(2, os.cpu_count() or 1))


def _collect(finished: set, running: dict[Any, int], lost: list[int]) -> Iterator[tuple[int, Any]]:
    """``(index, result)`` of each finished future (removed from ``running``); the index of each
    whose worker died goes to ``lost``."""
    for future in finished:
        index = running.pop(future)
        try:
            result = future.result()
        except BrokenProcessPool:
            lost.append(index)
            continue
        yield index, result


def resilient_map(
    function: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int,
    attempts: int = ATTEMPTS,
) -> Iterator[tuple[int, Any]]:
    """``(index, function(jobs[index]))`` for every job, in the order they finish, in ``workers``
    processes (inline for one worker).

    A job whose worker died ``attempts`` times yields ``(index, WorkerLost(...))``; an exception
    raised by ``function`` itself propagates (and stops the workers).
    """
    if workers <= 1:
        with single_blas_thread():
            for index, job in enumerate(jobs):
                yield index, function(job)
        return
    waiting: deque[int] = deque(range(len(jobs)))
    suspects: deque[int] = deque()
    losses: Counter[int] = Counter()
    pool = worker_pool(workers)
    running: dict[Any, int] = {}
    try:
        while waiting or suspects or running:
            broken = False
            while len(running) < workers:
                suspect_running = any(losses[i] for i in running.values())
                if suspects and not suspect_running:
                    queue = suspects
                elif waiting:
                    queue = waiting
                else:
                    break
                index = queue.popleft()
                try:
                    running[pool.submit(function, jobs[index])] = index
                except BrokenProcessPool:  # a worker died since the last wait
                    queue.appendleft(index)
                    broken = True
                    break
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            lost: list[int] = []
            yield from _collect(finished, running, lost)
            if lost or broken:
                # the pool is broken: every job still in it has finished or failed, or soon will
                yield from _collect(wait(running)[0], running, lost)
                terminate(pool)
                pool = worker_pool(workers)
                for index in lost:
                    losses[index] += 1
                    if losses[index] >= attempts:
                        yield index, WorkerLost(f"its worker process died {losses[index]} times (killed or out of memory)")
                    else:
                        suspects.append(index)
    finally:
        terminate(pool)


def parallel_map(
    function: Callable[[Any], Any],
    jobs: Sequence[Any],
    workers: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    chunksize: int = 1,
) -> list[Any]:
    """``[function(job) for job in jobs]`` in ``workers`` processes (inline for one worker).

    Jobs whose worker dies are retried (:func:`resilient_map`); a job lost every time raises
    :class:`WorkerLost`. ``chunksize`` is accepted for compatibility and ignored.
    """
    workers = workers or default_workers()
    results: list[Any] = [None] * len(jobs)
    for number, (index, result) in enumerate(resilient_map(function, jobs, workers), start=1):
        if isinstance(result, WorkerLost):
            raise WorkerLost(f"job {index + 1} of {len(jobs)}: {result}")
        results[index] = result
        if progress:
            progress(number, len(jobs))
    return results

