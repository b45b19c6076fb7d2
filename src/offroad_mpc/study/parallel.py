"""Run a function over jobs in worker processes, in order, reporting progress.

Every job runs with one BLAS thread (see :mod:`offroad_mpc.workers`).
"""

from __future__ import annotations

import os
from typing import Any, Callable, Sequence

from offroad_mpc.workers import single_blas_thread, worker_pool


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
