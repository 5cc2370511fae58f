"""Target assignment (III-F2): OR-Tools linear sum assignment on path-length costs."""

from __future__ import annotations

import numpy as np
from ortools.graph.python import linear_sum_assignment

UNREACHABLE_COST = 10**12


def assign_targets(cost_um: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (oem, target) of least total cost; each OEM gets at most one target and vice versa.

    ``cost_um[i, j]`` is the path length from OEM i to target j (inf: unreachable).
    Unreachable pairs are never returned. The matrix may be rectangular.
    """
    cost = np.asarray(cost_um, float)
    n_oems, n_targets = cost.shape
    size = max(n_oems, n_targets)
    if size == 0:
        return []
    # Square it with zero-cost dummies so that a perfect matching always exists.
    square = np.zeros((size, size), np.int64)
    finite = np.where(np.isfinite(cost), np.round(cost), UNREACHABLE_COST).astype(np.int64)
    square[:n_oems, :n_targets] = np.minimum(finite, UNREACHABLE_COST)
    solver = linear_sum_assignment.SimpleLinearSumAssignment()
    for i in range(size):
        for j in range(size):
            solver.add_arc_with_cost(i, j, int(square[i, j]))
    status = solver.solve()
    if status != solver.OPTIMAL:
        raise RuntimeError(f"assignment solver failed with status {status}")
    pairs = []
    for i in range(n_oems):
        j = solver.right_mate(i)
        if j < n_targets and np.isfinite(cost[i, j]):
            pairs.append((i, j))
    return pairs
