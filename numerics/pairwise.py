"""Sums that round as numpy rounds them, compiled (numba), for kernels that must give
numpy's bits: ``np.add.reduce`` of a contiguous float64 vector sums pairwise (blocks of at
most 128 terms, 8 running sums from 8 terms on), not in index order.

Below every package that compiles numpy expressions (``physics``, ``twin``); imports only
numpy and numba.
"""

from __future__ import annotations

import numpy as np

from numerics.compiled import cached_njit


@cached_njit()
def _pairwise_block(a: np.ndarray, start: int, count: int) -> float:
    """numpy's pairwise sum of at most 128 terms: in order below 8, else 8 running sums."""
    if count < 8:
        total = 0.0
        for j in range(start, start + count):
            total += a[j]
        return total
    r = a[start:start + 8].copy()
    j = start + 8
    end = start + count - count % 8
    while j < end:
        for lane in range(8):
            r[lane] += a[j + lane]
        j += 8
    total = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while j < start + count:
        total += a[j]
        j += 1
    return total


@cached_njit()
def pairwise_sum(a: np.ndarray) -> float:
    """``np.add.reduce`` of a contiguous float64 vector, rounded as numpy rounds it: blocks
    of at most 128 terms, and past that the two halves (the first a multiple of 8) added.
    numpy recurses; this walks the same tree with a stack (numba caches no recursion)."""
    if len(a) <= 128:
        # np.int64: numba would compile another specialisation for a Literal[int](0)
        return _pairwise_block(a, np.int64(0), len(a))  # type: ignore[arg-type]
    depth = 64
    starts = np.empty(depth, np.int64)
    counts = np.empty(depth, np.int64)
    visits = np.zeros(depth, np.int64)  # 0 new, 1 first half summed, 2 both
    partial = np.empty(depth)
    result = 0.0
    top = 0
    starts[0], counts[0], visits[0] = 0, len(a), 0
    while top >= 0:
        start, count = starts[top], counts[top]
        if count <= 128:
            result = _pairwise_block(a, start, count)
            top -= 1
        elif visits[top] == 0:
            half = count // 2
            half -= half % 8
            visits[top] = 1
            top += 1
            starts[top], counts[top], visits[top] = start, half, 0
            continue
        elif visits[top] == 1:
            partial[top] = result
            half = count // 2
            half -= half % 8
            visits[top] = 2
            top += 1
            starts[top], counts[top], visits[top] = start + half, count - half, 0
            continue
        else:
            result = partial[top] + result
            top -= 1
        # a finished node hands its sum (in result) to its parent
    return result
