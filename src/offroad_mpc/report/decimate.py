"""Fewer points for display (figures and HTML reports), never for the data written to disk."""

from __future__ import annotations

import numpy as np


def display_indices(values: np.ndarray, buckets: int = 600) -> np.ndarray:
    """Indices of ``values`` to draw: the first and last sample and, in each of ``buckets`` equal runs
    of samples, the smallest and the largest (min-max decimation keeps every peak and every edge of a
    saturated voltage that a plain stride could step over).

    Parameters
    ----------
    values : numpy.ndarray
        One signal, in the order it is drawn.
    buckets : int
        Runs of samples; at most ``2 * buckets + 2`` indices are returned.

    Returns
    -------
    numpy.ndarray
        Increasing indices into ``values``.
    """
    values = np.asarray(values, dtype=float)
    n = len(values)
    if n <= 2 * buckets + 2:
        return np.arange(n)
    size = -(-n // buckets)
    padded = np.concatenate([values, np.full(size * buckets - n, values[-1])]).reshape(buckets, size)
    base = np.arange(buckets) * size
    chosen = np.concatenate([[0, n - 1], base + np.argmin(padded, axis=1), base + np.argmax(padded, axis=1)])
    return np.unique(np.minimum(chosen, n - 1))

