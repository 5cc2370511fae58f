"""OEM path-finding (III-F1): PRM* (OMPL) over the free space S_f of the labeled map.

S_f is the clearance (distance transform) of the obstacle space thresholded at
half the maximum diameter of an OEM and its light pattern. The static part is
a roadmap grown once per run by OMPL's PRM* with a count-based termination and
a sampler fed by the run's own generator, so the roadmap depends only on the
map and the seed (never on wall time or on what ran before in the process).
Moving obstacles and other OEMs are discs: a query links start and goal to their
nearest visible milestones, searches the graph (A*) over the roadmap edges that no
disc blocks (testing an edge against the discs of its grid cells when the search
first takes it) and shortcuts the result. A query costs about a millisecond.
"""

from __future__ import annotations

import heapq
import math
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from numerics.compiled import cached_njit
from numerics.pixels import MaskPixels
from twin.planning.free_space import FreeSpace, disc_reaches_segment
from twin.planning.ompl_space import OmplSpace
from twin.planning.planner import Discs, PlanningWorld, path_length_um
from twin.planning.search import parent_chain


@cached_njit(nogil=True)
def _csr(keys, values, n_keys):
    """CSR (start, values) of ``values`` grouped by their ``keys`` (0 <= key < n_keys), each
    group in the order given: ``values[start[k]:start[k + 1]]`` are key k's."""
    start = np.zeros(n_keys + 1, np.int64)
    for j in range(len(keys)):
        start[keys[j] + 1] += 1
    for k in range(n_keys):
        start[k + 1] += start[k]
    fill = start[:-1].copy()
    out = np.empty(len(keys), np.int64)
    for j in range(len(keys)):
        out[fill[keys[j]]] = values[j]
        fill[keys[j]] += 1
    return start, out


@cached_njit(nogil=True)
def _grid_edges(a, b, cell_um, n_cols, n_rows):
    """CSR of roadmap edges per grid cell: each edge listed in every cell that it passes through
    (widened by a micrometre's millionth against rounding), by index. (Listing an edge in every
    cell of its bounding box instead would list a long diagonal edge in many cells that it never
    meets: the queries' candidates would double.)"""
    widen_um = 1e-6
    cells, edges = [np.int64(0)] * 0, [np.int64(0)] * 0
    for e in range(a.shape[0]):
        ax, ay, bx, by = a[e, 0], a[e, 1], b[e, 0], b[e, 1]
        if ay > by:
            ax, ay, bx, by = bx, by, ax, ay
        r0 = int(math.floor((ay - widen_um) / cell_um))
        r1 = int(math.floor((by + widen_um) / cell_um))
        for r in range(max(r0, 0), min(r1, n_rows - 1) + 1):
            # the part of the edge in this row of cells spans x from x_low to x_high
            y_low, y_high = max(ay, r * cell_um), min(by, (r + 1) * cell_um)
            if by > ay:
                x_low = ax + (bx - ax) * (y_low - ay) / (by - ay)
                x_high = ax + (bx - ax) * (y_high - ay) / (by - ay)
            else:
                x_low, x_high = ax, bx
            x_low, x_high = min(x_low, x_high), max(x_low, x_high)
            c0 = int(math.floor((x_low - widen_um) / cell_um))
            c1 = int(math.floor((x_high + widen_um) / cell_um))
            for c in range(max(c0, 0), min(c1, n_cols - 1) + 1):
                cells.append(np.int64(r * n_cols + c))
                edges.append(np.int64(e))
    return _csr(cells, edges, n_cols * n_rows)


@cached_njit(nogil=True)
def _cells_by_item(cell_items, n_items):
    """The transpose of a CSR of items per cell: (start, cells) with ``cells[start[i]:start[i
    + 1]]`` the cells that list item i, in ascending order."""
    cell_start, items = cell_items
    cells = np.empty(items.shape[0], np.int64)
    for cell in range(cell_start.shape[0] - 1):
        cells[cell_start[cell]:cell_start[cell + 1]] = cell
    return _csr(items, cells, n_items)


@cached_njit(nogil=True)
def _discs_by_cell(centres, reach, cell_um, n_cols, n_rows):
    """CSR (start, discs) of the discs per grid cell: each disc listed in every cell that its
    bounding box (centre +- reach) overlaps."""
    cells, discs = [np.int64(0)] * 0, [np.int64(0)] * 0
    for d in range(centres.shape[0]):
        cx, cy, rr = centres[d, 0], centres[d, 1], reach[d]
        c0, c1 = int((cx - rr) / cell_um), int((cx + rr) / cell_um)
        r0, r1 = int((cy - rr) / cell_um), int((cy + rr) / cell_um)
        for r in range(max(r0, 0), min(r1, n_rows - 1) + 1):
            for c in range(max(c0, 0), min(c1, n_cols - 1) + 1):
                cells.append(np.int64(r * n_cols + c))
                discs.append(np.int64(d))
    return _csr(cells, discs, n_cols * n_rows)


@cached_njit(nogil=True, error_model="numpy")
def _edge_blocked(e, segments, edge_cells, disc_cells, centres, reach):
    """Whether edge e passes closer than reach[d] to some centre[d], testing the discs listed
    in the grid cells that the edge passes through (every disc that can block it: a point of
    the edge within reach of a centre lies in the disc's box). ``edge_cells``: the CSR of
    :func:`_cells_by_item` for the edges; ``disc_cells``: :func:`_discs_by_cell`'s."""
    edge_start, cells = edge_cells
    disc_start, discs = disc_cells
    ax, ay, dx, dy, length2 = segments[e, 0], segments[e, 1], segments[e, 2], segments[e, 3], \
        segments[e, 4]
    for k in range(edge_start[e], edge_start[e + 1]):
        cell = cells[k]
        for j in range(disc_start[cell], disc_start[cell + 1]):
            d = discs[j]
            if disc_reaches_segment(ax, ay, dx, dy, length2, centres[d, 0], centres[d, 1],
                                    reach[d]):
                return True
    return False


@cached_njit(nogil=True)
def _edges_blocked(segments, edge_cells, disc_cells, centres, reach):
    """Bool mask of the edges that some disc blocks (:func:`_edge_blocked` for every edge)."""
    out = np.zeros(segments.shape[0], np.bool_)
    for e in range(segments.shape[0]):
        out[e] = _edge_blocked(e, segments, edge_cells, disc_cells, centres, reach)
    return out


def _edge_segments(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per edge a row (ax, ay, dx, dy, dx^2 + dy^2): what the disc test reads, computed once
    with the arithmetic that it did per candidate (so the same bits)."""
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    return np.ascontiguousarray(np.column_stack([a[:, 0], a[:, 1], dx, dy, dx * dx + dy * dy]))


@cached_njit(nogil=True)
def _astar(xy, indptr, indices, weights, edge_ids, segments, edge_cells, disc_cells, centres,
           reach, start_nodes, start_costs, goal_nodes, goal_costs, goal_xy):
    """A* on the roadmap with virtual start and goal among discs; returns the node sequence
    (may be empty). An edge is tested against the discs (:func:`_edge_blocked`) when the
    search would first improve a node through it, and only then: the search is the one over
    the edges that no disc blocks, with a few hundred edge tests instead of every edge's."""
    state = np.zeros(segments.shape[0], np.int8)  # per edge: 0 untested, 1 open, 2 blocked
    n = xy.shape[0]
    goal = n
    g = np.full(n + 1, np.inf)
    parent = np.full(n + 1, -2, np.int64)  # -1: linked to the virtual start
    closed = np.zeros(n + 1, np.bool_)
    goal_link = np.full(n, np.inf)
    for k in range(goal_nodes.shape[0]):
        goal_link[goal_nodes[k]] = goal_costs[k]
    heap = [(0.0, np.int64(0))]
    heap.pop()
    for k in range(start_nodes.shape[0]):
        u = start_nodes[k]
        if start_costs[k] < g[u]:
            g[u] = start_costs[k]
            parent[u] = -1
            h = math.hypot(xy[u, 0] - goal_xy[0], xy[u, 1] - goal_xy[1])
            heapq.heappush(heap, (g[u] + h, np.int64(u)))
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
        for e in range(indptr[u], indptr[u + 1]):
            v = indices[e]
            if closed[v]:
                continue
            cost = g[u] + weights[e]
            if cost < g[v]:
                edge = edge_ids[e]
                if state[edge] == 0:
                    blocked = _edge_blocked(edge, segments, edge_cells, disc_cells, centres,
                                            reach)
                    state[edge] = 2 if blocked else 1
                if state[edge] == 2:
                    continue
                g[v] = cost
                parent[v] = u
                h = math.hypot(xy[v, 0] - goal_xy[0], xy[v, 1] - goal_xy[1])
                heapq.heappush(heap, (cost + h, np.int64(v)))
    return parent_chain(parent, goal)


def medial_mask(clearance_um: np.ndarray, threshold_um: float) -> np.ndarray:
    """The free pixels on the medial axis: the clearance is a ridge there (no lower than
    both neighbours along some direction, higher than one), at least ``threshold_um``. In a
    corridor they are its centre line, however narrow."""
    c = np.pad(clearance_um, 1, constant_values=0.0)
    here = c[1:-1, 1:-1]
    ridge = np.zeros(here.shape, bool)
    rows, cols = here.shape
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        before = c[1 - dr:1 - dr + rows, 1 - dc:1 - dc + cols]
        after = c[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols]
        ridge |= (here >= before) & (here >= after) & ((here > before) | (here > after))
    return ridge & (here >= threshold_um)


def grow_prm_star_roadmap(clearance_um: np.ndarray, resolution_um: float, radius_um: float,
                          milestones: int, rng: np.random.Generator, medial_fraction: float = 0.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Milestones (V, 2) um and undirected edges (E, 2) of an OMPL PRM* roadmap over S_f.

    ``medial_fraction``: the share of samples drawn on the medial axis of S_f instead of
    uniformly (0: the paper's uniform PRM*, its draws unchanged)."""
    from ompl import base as ob
    from ompl import geometric as og

    with OmplSpace(clearance_um, resolution_um, radius_um) as problem:
        threshold = problem.threshold_um
        free = MaskPixels(clearance_um >= threshold)
        if len(free) == 0:
            raise ValueError("the map has no free space for an OEM")
        medial = MaskPixels(medial_mask(clearance_um, threshold) if medial_fraction > 0
                            else np.zeros((1, 1), bool))
        if len(medial) == 0:
            medial_fraction = 0.0

        class SeededSampler(ob.ValidStateSampler):
            """Uniform valid states drawn from the run's generator (not OMPL's global RNG)."""

            def __init__(self, space_information: Any) -> None:
                super().__init__(space_information)
                self.setName("seeded")

            def sample(self, state: Any) -> bool:
                pixels = free
                if medial_fraction > 0.0 and rng.uniform() < medial_fraction:
                    pixels = medial
                row, col = pixels.row_col(int(rng.integers(len(pixels))))
                jitter = rng.uniform(0.0, resolution_um, 2)
                state_x = col * resolution_um + jitter[0]
                state_y = row * resolution_um + jitter[1]
                state[0] = state_x
                state[1] = state_y
                col, row = int(state_x / resolution_um), int(state_y / resolution_um)
                return bool(clearance_um[row, col] >= threshold)

            def sampleNear(self, state: Any, near: Any, distance: float) -> bool:
                return False

        def allocate(space_information: Any) -> SeededSampler:
            sampler = SeededSampler(space_information)
            problem.keep.append(sampler)
            return sampler

        problem.info.setValidStateSamplerAllocator(allocate)
        planner = og.PRMstar(problem.info)
        problem.setup.setPlanner(planner)
        problem.setup.setup()
        planner.growRoadmapPtc(ob.PlannerTerminationCondition(
            lambda grown=planner: grown.milestoneCount() >= milestones))
        data = ob.PlannerData(problem.info)
        planner.getPlannerData(data)
        count = data.numVertices()
        xy = np.empty((count, 2))
        edges: list[tuple[int, int]] = []
        for v in range(count):
            state = data.getVertex(v).getState()
            xy[v] = state[0], state[1]
            edges.extend((v, int(w)) for w in data.getEdges(v) if w > v)
        del data, planner, state
    return xy, np.asarray(edges, np.int64).reshape(-1, 2)


class PRMStarPlanner:
    """The paper's planner (III-F1): a PRM* roadmap grown once a run, queried among discs.

    ``milestones``: roadmap size; ``connect_neighbours``: milestones that a start or a goal
    is linked to (the nearest visible ones); ``medial_fraction``: the share of milestones
    sampled on the medial axis of the free space (0, the paper's: all uniform), which
    puts milestones into passages too narrow for uniform samples to find; ``grid_repair``:
    when the roadmap finds no path, or one longer than ``REPAIR_STRETCH`` times the
    straight line, also ask grid A* on the same map and keep the shorter (so no path is
    longer than that stretch over grid A*'s, and a query that the grid solves is solved).
    """

    REPAIR_STRETCH = 1.1

    def __init__(self, milestones: int = 3000, connect_neighbours: int = 12,
                 medial_fraction: float = 0.0, grid_repair: bool = False) -> None:
        if milestones < 2 or connect_neighbours < 1 or not 0.0 <= medial_fraction <= 1.0:
            raise ValueError(f"prm_star: milestones >= 2, connect_neighbours >= 1 and "
                             f"0 <= medial_fraction <= 1, got {milestones}, "
                             f"{connect_neighbours} and {medial_fraction}")
        self.milestones = int(milestones)
        self.connect_neighbours = int(connect_neighbours)
        self.medial_fraction = float(medial_fraction)
        self.grid_repair = bool(grid_repair)
        self.last_failure: str | None = None  # "start", "goal" or "graph" after a failed plan

    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None:
        self.free = FreeSpace(world)
        self.radius_um = self.free.radius_um
        self.node_xy, self.edges = grow_prm_star_roadmap(
            self.free.clearance_um, self.free.resolution_um, self.radius_um, self.milestones, rng,
            self.medial_fraction)
        self._tree = cKDTree(self.node_xy)
        a, b = self.node_xy[self.edges[:, 0]], self.node_xy[self.edges[:, 1]]
        self._edge_segments = _edge_segments(a, b)
        self._edge_length = np.linalg.norm(b - a, axis=1)
        width_um, height_um = world.size_um
        self._cell_um = 200.0  # about a disc's reach: fewest candidates a query (150-300 alike)
        self._grid_cols = int(width_um / self._cell_um) + 1
        self._grid_rows = int(height_um / self._cell_um) + 1
        self._cell_start, self._cell_edges = _grid_edges(a, b, self._cell_um, self._grid_cols,
                                                         self._grid_rows)
        self._cells_of_edges = _cells_by_item((self._cell_start, self._cell_edges),
                                              len(self.edges))
        # CSR adjacency of the undirected roadmap, each entry naming its edge.
        n = len(self.node_xy)
        src = np.concatenate([self.edges[:, 0], self.edges[:, 1]])
        dst = np.concatenate([self.edges[:, 1], self.edges[:, 0]])
        ids = np.concatenate([np.arange(len(self.edges))] * 2)
        order = np.lexsort((dst, src))
        self._indptr = np.searchsorted(src[order], np.arange(n + 1)).astype(np.int64)
        self._indices = dst[order].astype(np.int64)
        self._edge_ids = ids[order].astype(np.int64)
        self._weights = self._edge_length[self._edge_ids]
        self._grid: Any = None
        if self.grid_repair:  # imported here: loading its kernels costs set-up otherwise
            from twin.planning.grid_astar import GridAStarPlanner

            self._grid = GridAStarPlanner()
            self._grid.prepare(world, rng)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load) every kernel of a query now, with a throw-away disc: a first call
        on a worker would hold the GIL while numba compiles. No state changes."""
        disc = Discs(self.node_xy[:1].copy(), np.array([1.0]))
        if len(self.node_xy) > 1:
            ends = np.ascontiguousarray(self.node_xy[:2])
            self.free.segment_clear(ends[0], ends[1], disc)
            self.free.segments_clear(ends[:1], ends[1:], disc, self.radius_um)
            self.free.shortcut(ends, disc)
        one, cost = np.zeros(1, np.int64), np.zeros(1)
        self._search(disc, one, cost, one, cost, self.node_xy[0])

    # ---- blocking by discs ----
    def _disc_grid(self, discs: Discs) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray], np.ndarray]:
        """(centres, the discs per grid cell, reach): the discs inflated by the OEM radius."""
        centres = np.ascontiguousarray(np.asarray(discs.xy_um, float).reshape(-1, 2))
        reach = np.asarray(discs.radius_um, float) + self.radius_um
        return centres, _discs_by_cell(centres, reach, self._cell_um, self._grid_cols,
                                       self._grid_rows), reach

    def blocked_edges(self, discs: Discs) -> np.ndarray:
        """Bool mask of roadmap edges that the discs (inflated by the OEM radius) block."""
        centres, disc_cells, reach = self._disc_grid(discs)
        return _edges_blocked(self._edge_segments, self._cells_of_edges, disc_cells, centres,
                              reach)

    def _search(self, discs: Discs, start_nodes: np.ndarray, start_costs: np.ndarray,
                goal_nodes: np.ndarray, goal_costs: np.ndarray, goal_um: np.ndarray) -> np.ndarray:
        """A* over the roadmap's edges that the discs leave open (tested as it goes)."""
        centres, disc_cells, reach = self._disc_grid(discs)
        return _astar(self.node_xy, self._indptr, self._indices, self._weights, self._edge_ids,
                      self._edge_segments, self._cells_of_edges, disc_cells, centres, reach,
                      start_nodes, start_costs, goal_nodes, goal_costs, goal_um)

    def _links(self, point: np.ndarray, discs: Discs, is_start: bool) -> tuple[np.ndarray, np.ndarray]:
        k = min(self.connect_neighbours, len(self.node_xy))
        distances, nodes = self._tree.query(point, k=k)
        nodes, distances = np.atleast_1d(nodes), np.atleast_1d(distances)
        ends = np.repeat(np.asarray(point, float)[None, :], len(nodes), axis=0)
        milestones = np.ascontiguousarray(self.node_xy[nodes])
        if is_start:
            # An OEM pushed close to a wall or into a disc may still leave it: ask only
            # that it gets no closer.
            keep = self.free.segments_clear(ends, milestones, self.free.discs_apart_from(point, discs),
                                            self.free.start_radius(point))
        else:  # traced from the milestone, so that the goal itself must be in free space
            keep = self.free.segments_clear(milestones, ends, discs, self.radius_um)
        return nodes[keep].astype(np.int64), distances[keep].astype(float)

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        """A collision-free polyline (k, 2) um from start to goal, or None if none was found."""
        path = self._plan_on_roadmap(start_um, goal_um, obstacles)
        if self._grid is None:
            return path
        straight = float(np.hypot(*(np.asarray(goal_um, float) - np.asarray(start_um, float))))
        if path is not None and path_length_um(path) <= self.REPAIR_STRETCH * straight:
            return path
        repaired = self._grid.plan(start_um, goal_um, obstacles)
        if repaired is None:
            if path is None:
                self.last_failure = self._grid.last_failure
            return path
        if path is None or path_length_um(repaired) < path_length_um(path):
            self.last_failure = None
            return repaired
        return path

    def _plan_on_roadmap(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs
                         ) -> np.ndarray | None:
        start = np.asarray(start_um, float)
        goal = np.asarray(goal_um, float)
        self.last_failure = self.free.end_off_the_map(start, goal)
        if self.last_failure is not None:
            return None
        if self.free.segment_clear(start, goal, obstacles, self.free.start_radius(start)):
            return np.stack([start, goal])
        start_nodes, start_costs = self._links(start, obstacles, is_start=True)
        goal_nodes, goal_costs = self._links(goal, obstacles, is_start=False)
        if len(start_nodes) == 0:
            self.last_failure = "start"
            return None
        if len(goal_nodes) == 0:
            self.last_failure = "goal"
            return None
        nodes = self._search(obstacles, start_nodes, start_costs, goal_nodes, goal_costs, goal)
        if len(nodes) == 0:
            self.last_failure = "graph"
            return None
        path = np.vstack([start, self.node_xy[nodes], goal])
        return self.free.shortcut(path, obstacles)
