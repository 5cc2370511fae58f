"""Grid A* on the clearance map: 8-connected, no corner cutting -- the exact oracle on grids.

The map is cut into square cells of ``cell_um`` (default: half the OEM's clearance radius).
A cell is free when the clearance at its centre is at least the radius and two map pixels
(segment checks read the map to a pixel); a step joins the
centres of two free cells when the disc swept between them stays clear (sphere-traced on
the clearance map); a diagonal step also needs both cells beside it free (no corner
cutting), as in the MovingAI benchmarks: a straight step costs ``cell_um``, a diagonal one
``sqrt(2) cell_um``. Moving obstacles block every cell whose centre is closer than the
disc's reach plus half a cell diagonal, so that no step near a disc can touch it. Start and
goal are joined to the centre of their own cell, or of the nearest neighbour that they see.

``shortcut=False`` gives the raw cell path (for an oracle: its length is the octile optimum
when start and goal are cell centres); the default shortcuts it greedily, which the
control loop follows more smoothly.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from numerics.compiled import cached_njit
from twin.planning.free_space import FreeSpace, segment_clear_of_map
from twin.planning.planner import Discs, PlanningWorld
from twin.planning.search import parent_chain

# (d_row, d_col) of the 8 steps; index k and 7 - k are opposite.
_STEPS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)], np.int64)


@cached_njit(nogil=True)
def _cell_steps(free: np.ndarray, clear_map: np.ndarray, res: float, cell_um: float,
                radius: float, steps: np.ndarray) -> np.ndarray:
    """ok[r, c, k]: the step k from cell (r, c) is allowed."""
    rows, cols = free.shape
    ok = np.zeros((rows, cols, 8), np.bool_)
    for r in range(rows):
        for c in range(cols):
            if not free[r, c]:
                continue
            for k in range(4, 8):  # the other four are their opposites
                nr, nc = r + steps[k, 0], c + steps[k, 1]
                if not (0 <= nr < rows and 0 <= nc < cols) or not free[nr, nc]:
                    continue
                if steps[k, 0] != 0 and steps[k, 1] != 0 and not (free[r, nc] and free[nr, c]):
                    continue
                # the scalar check: an array a step made the allocations cost more than the check
                if segment_clear_of_map(clear_map, res, (c + 0.5) * cell_um, (r + 0.5) * cell_um,
                                        (nc + 0.5) * cell_um, (nr + 0.5) * cell_um, radius):
                    ok[r, c, k] = True
                    ok[nr, nc, 7 - k] = True
    return ok


@cached_njit(nogil=True)
def _discs_block(rows: int, cols: int, cell_um: float, centres: np.ndarray, reach: np.ndarray
                 ) -> np.ndarray:
    """blocked[r, c]: cell (r, c)'s centre is closer than reach[d] + half a cell diagonal to
    some centre[d]."""
    blocked = np.zeros((rows, cols), np.bool_)
    half_diagonal = cell_um * math.sqrt(0.5)
    for d in range(centres.shape[0]):
        rr = reach[d] + half_diagonal
        c0 = max(int(math.floor((centres[d, 0] - rr) / cell_um)), 0)
        c1 = min(int(math.floor((centres[d, 0] + rr) / cell_um)), cols - 1)
        r0 = max(int(math.floor((centres[d, 1] - rr) / cell_um)), 0)
        r1 = min(int(math.floor((centres[d, 1] + rr) / cell_um)), rows - 1)
        for r in range(r0, r1 + 1):
            for c in range(c0, c1 + 1):
                dx = (c + 0.5) * cell_um - centres[d, 0]
                dy = (r + 0.5) * cell_um - centres[d, 1]
                if dx * dx + dy * dy < rr * rr:
                    blocked[r, c] = True
    return blocked


@cached_njit(nogil=True)
def _astar(step_ok, blocked, cell_um, steps, start_cells, start_costs, goal_cells, goal_costs,
           goal_x, goal_y):
    """Cells (row, col) from a start cell to a goal cell, cheapest with the link costs; empty
    when there is none. Heuristic: straight-line distance to the goal point (consistent)."""
    rows, cols = blocked.shape
    n = rows * cols
    goal = n  # the virtual goal node
    g = np.full(n + 1, np.inf)
    parent = np.full(n + 1, -2, np.int64)  # -1: a start cell
    closed = np.zeros(n + 1, np.bool_)
    goal_link = np.full(n, np.inf)
    for k in range(goal_cells.shape[0]):
        goal_link[goal_cells[k]] = min(goal_link[goal_cells[k]], goal_costs[k])
    heap = [(0.0, np.int64(0))]
    heap.pop()
    for k in range(start_cells.shape[0]):
        u = start_cells[k]
        if start_costs[k] < g[u]:
            g[u] = start_costs[k]
            parent[u] = -1
            r, c = u // cols, u % cols
            h = math.hypot((c + 0.5) * cell_um - goal_x, (r + 0.5) * cell_um - goal_y)
            heapq.heappush(heap, (g[u] + h, np.int64(u)))
    diagonal = math.sqrt(2.0) * cell_um
    while len(heap) > 0:
        _, u = heapq.heappop(heap)
        if closed[u]:
            continue
        closed[u] = True
        if u == goal:
            break
        if goal_link[u] < np.inf and g[u] + goal_link[u] < g[goal]:
            g[goal] = g[u] + goal_link[u]
            parent[goal] = u
            heapq.heappush(heap, (g[goal], np.int64(goal)))
        r, c = u // cols, u % cols
        for k in range(8):
            if not step_ok[r, c, k]:
                continue
            nr, nc = r + steps[k, 0], c + steps[k, 1]
            if blocked[nr, nc]:
                continue
            v = nr * cols + nc
            if closed[v]:
                continue
            cost = g[u] + (diagonal if steps[k, 0] != 0 and steps[k, 1] != 0 else cell_um)
            if cost < g[v]:
                g[v] = cost
                parent[v] = u
                h = math.hypot((nc + 0.5) * cell_um - goal_x, (nr + 0.5) * cell_um - goal_y)
                heapq.heappush(heap, (cost + h, np.int64(v)))
    return parent_chain(parent, goal)


def _drop_collinear(path: np.ndarray) -> np.ndarray:
    """The polyline without repeated points and without vertices inside straight runs
    (same length, fewer nodes)."""
    keep = np.ones(len(path), bool)
    keep[1:] = np.any(np.diff(path, axis=0) != 0.0, axis=1)
    path = path[keep]
    if len(path) < 3:
        return path
    d = np.diff(path, axis=0)
    cross = d[:-1, 0] * d[1:, 1] - d[:-1, 1] * d[1:, 0]
    dot = np.einsum("ij,ij->i", d[:-1], d[1:])
    turn = np.abs(cross) > 1e-9 * np.linalg.norm(d[:-1], axis=1) * np.linalg.norm(d[1:], axis=1)
    keep = np.concatenate([[True], turn | (dot <= 0), [True]])
    return path[keep]


class GridAStarPlanner:
    """Shortest 8-connected cell paths (see the module's docstring)."""

    def __init__(self, cell_um: float | None = None, shortcut: bool = True) -> None:
        if cell_um is not None and not cell_um > 0:
            raise ValueError(f"grid_astar: cell_um must be positive, got {cell_um}")
        self.cell_um_option = cell_um
        self.shortcut = bool(shortcut)
        self.last_failure: str | None = None

    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None:
        """Cells and their steps (no randomness: ``rng`` is not drawn from)."""
        self.free = FreeSpace(world)
        self.cell_um = float(self.cell_um_option or world.radius_um / 2.0)
        width_um, height_um = world.size_um
        self.rows, self.cols = int(height_um // self.cell_um), int(width_um // self.cell_um)
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"grid_astar: a {self.cell_um} um cell is larger than the map")
        centres = (np.arange(max(self.rows, self.cols)) + 0.5) * self.cell_um
        pixel_col = np.minimum((centres[:self.cols] / world.resolution_um).astype(int),
                               world.clearance_um.shape[1] - 1)
        pixel_row = np.minimum((centres[:self.rows] / world.resolution_um).astype(int),
                               world.clearance_um.shape[0] - 1)
        # Two pixels more than the radius: segment checks read the map to a pixel.
        threshold_um = world.radius_um + 2.0 * world.resolution_um
        self.free_cells = self.free.clearance_um[np.ix_(pixel_row, pixel_col)] >= threshold_um
        self.step_ok = _cell_steps(self.free_cells, self.free.clearance_um, self.free.resolution_um,
                                   self.cell_um, self.free.radius_um, _STEPS)
        # Compile (or load) the query kernels now, not in the first query.
        none, blocked = np.zeros(0, np.int64), np.zeros((self.rows, self.cols), bool)
        _astar(self.step_ok, blocked, self.cell_um, _STEPS, none, np.zeros(0), none, np.zeros(0),
               0.0, 0.0)
        _discs_block(self.rows, self.cols, self.cell_um, np.zeros((0, 2)), np.zeros(0))

    def cell_of(self, xy_um: np.ndarray) -> tuple[int, int]:
        return int(math.floor(xy_um[1] / self.cell_um)), int(math.floor(xy_um[0] / self.cell_um))

    def centre_of(self, row: int, col: int) -> np.ndarray:
        return np.array([(col + 0.5) * self.cell_um, (row + 0.5) * self.cell_um])

    def _links(self, point: np.ndarray, blocked: np.ndarray, discs: Discs, is_start: bool
               ) -> tuple[np.ndarray, np.ndarray]:
        """Cells (flat index) that ``point`` joins straight, with the joins' lengths: its own
        cell's centre, else the centres of its neighbours."""
        row, col = self.cell_of(point)
        candidates = [(row, col)] + [(row + dr, col + dc) for dr, dc in _STEPS]
        if is_start:  # the start may leave a wall or a disc it is already close to
            leaving, radius = self.free.discs_apart_from(point, discs), self.free.start_radius(point)
        cells, costs = [], []
        for r, c in candidates:
            if not (0 <= r < self.rows and 0 <= c < self.cols) or not self.free_cells[r, c]:
                continue
            if blocked[r, c]:
                continue
            centre = self.centre_of(r, c)
            if is_start:
                clear = self.free.segment_clear(point, centre, leaving, radius)
            else:
                clear = self.free.segment_clear(centre, point, discs)
            if clear:
                cells.append(r * self.cols + c)
                costs.append(float(np.hypot(*(centre - point))))
            if cells and (r, c) == (row, col):
                break  # its own cell's centre is enough
        return np.array(cells, np.int64), np.array(costs, float)

    def _blocked(self, discs: Discs) -> np.ndarray:
        if len(discs) == 0:
            return np.zeros((self.rows, self.cols), bool)
        reach = np.asarray(discs.radius_um, float) + self.free.radius_um
        return _discs_block(self.rows, self.cols, self.cell_um,
                            np.ascontiguousarray(discs.xy_um, float), reach)

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        start, goal = np.asarray(start_um, float), np.asarray(goal_um, float)
        self.last_failure = self.free.end_off_the_map(start, goal)
        if self.last_failure is not None:
            return None
        blocked = self._blocked(obstacles)
        # The start may lie in reach of a disc (it may leave it): its cells are blocked only
        # by the others, and the search never enters a cell that any disc blocks.
        start_cells, start_costs = self._links(
            start, self._blocked(self.free.discs_apart_from(start, obstacles)), obstacles,
            is_start=True)
        goal_cells, goal_costs = self._links(goal, blocked, obstacles, is_start=False)
        if len(start_cells) == 0:
            self.last_failure = "start"
            return None
        if len(goal_cells) == 0:
            self.last_failure = "goal"
            return None
        cells = _astar(self.step_ok, blocked, self.cell_um, _STEPS, start_cells, start_costs,
                       goal_cells, goal_costs, goal[0], goal[1])
        if len(cells) == 0:
            self.last_failure = "graph"
            return None
        centres = np.stack([(cells % self.cols + 0.5) * self.cell_um,
                            (cells // self.cols + 0.5) * self.cell_um], axis=1)
        path = _drop_collinear(np.vstack([start, centres, goal]))
        if len(path) < 2:
            path = np.stack([start, goal])
        return self.free.shortcut(path, obstacles) if self.shortcut else path
