"""Shortest paths on an occupancy grid: the exact oracle that sampling planners are held to.

    graph = GridGraph(free)                  # free: bool (rows, cols), True passable
    path = graph.shortest((r0, c0), (r1, c1))
    path.length, path.cells                  # in cells; None when the goal is unreachable

8-connected without corner cutting (a diagonal step needs both cells beside it free), a
straight step costing 1 and a diagonal one sqrt(2): the octile metric of the MovingAI
benchmarks. Dijkstra on a sparse graph (scipy.sparse.csgraph), one search per start,
kept for later goals from the same start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

_STEPS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, np.sqrt(2.0)), (1, -1, np.sqrt(2.0)))


@dataclass(frozen=True)
class GridPath:
    length: float  # cells
    cells: np.ndarray  # (n, 2) int (row, col), start first


class GridGraph:
    def __init__(self, free: np.ndarray) -> None:
        free = np.asarray(free, bool)
        if free.ndim != 2:
            raise ValueError(f"a grid is 2-D (rows, cols), got shape {free.shape}")
        self.free = free
        rows, cols = free.shape
        index = np.arange(rows * cols).reshape(rows, cols)
        sources, targets, costs = [], [], []
        for dr, dc, cost in _STEPS:
            # cells (r, c) and (r + dr, c + dc), both inside the grid
            r0, r1 = 0, rows - dr
            c0, c1 = max(0, -dc), cols - max(0, dc)
            a = free[r0:r1, c0:c1]
            b = free[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
            ok = a & b
            if dr and dc:  # no corner cutting: both cells beside the diagonal free
                ok &= free[r0 + dr:r1 + dr, c0:c1] & free[r0:r1, c0 + dc:c1 + dc]
            sources.append(index[r0:r1, c0:c1][ok])
            targets.append(index[r0 + dr:r1 + dr, c0 + dc:c1 + dc][ok])
            costs.append(np.full(int(ok.sum()), cost))
        s, t, w = np.concatenate(sources), np.concatenate(targets), np.concatenate(costs)
        size = rows * cols
        self._graph = csr_matrix((np.concatenate([w, w]), (np.concatenate([s, t]), np.concatenate([t, s]))),
                                 shape=(size, size))
        self._searched: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _check(self, cell: tuple[int, int], what: str) -> int:
        r, c = int(cell[0]), int(cell[1])
        rows, cols = self.free.shape
        if not (0 <= r < rows and 0 <= c < cols):
            raise ValueError(f"{what} {cell} is outside the {rows} x {cols} grid")
        return r * cols + c

    def shortest(self, start: tuple[int, int], goal: tuple[int, int]) -> GridPath | None:
        """The shortest path from ``start`` to ``goal`` (row, col), or None when there is none
        (either end blocked, or no connection)."""
        s, g = self._check(start, "start"), self._check(goal, "goal")
        if not (self.free.flat[s] and self.free.flat[g]):
            return None
        if s not in self._searched:
            distances, predecessors = dijkstra(self._graph, directed=False, indices=s,
                                               return_predecessors=True)
            self._searched[s] = (distances, predecessors)
        distances, predecessors = self._searched[s]
        if not np.isfinite(distances[g]):
            return None
        chain = [g]
        while chain[-1] != s:
            chain.append(int(predecessors[chain[-1]]))
        cols = self.free.shape[1]
        cells = np.array([(k // cols, k % cols) for k in reversed(chain)], int)
        return GridPath(float(distances[g]), cells)
