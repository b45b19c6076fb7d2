"""Worker processes for runs in parallel, each with one BLAS thread.

A worker is one process per core; OpenBLAS's own threads in two workers on two cores fight over
them (measured on a 60-run study on the 2-core machine: 1.71x with 2 workers and threaded BLAS,
2.00x single-threaded; one worker alone is also a little faster single-threaded, the matrices
of one run being small). One thread everywhere also makes the floating-point summation order,
hence the results, independent of the number of workers.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor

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
