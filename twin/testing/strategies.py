"""Hypothesis strategies for planning problems on grids (the planner-testing kit).

    @given(planning_problems())
    def test_my_planner(problem): ...

``grid_maps()`` draws occupancy grids (True free) of four kinds -- scattered blocks,
a wall with one narrow door, a maze, rooms -- and ``planning_problems()`` turns one into
a clearance map in um with a start and a goal in free space (both far enough from walls
for an OEM of the drawn radius). Examples shrink toward small, empty maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hypothesis import strategies as st

from twin.mapping import LabeledMap
from twin.planning.grid_paths import GridGraph


@dataclass(frozen=True)
class PlanningProblem:
    free_cells: np.ndarray  # bool (rows, cols) of the grid the map was drawn from
    cell_um: float
    clearance_um: np.ndarray  # float32 per map pixel
    resolution_um: float
    radius_um: float
    start_um: np.ndarray
    goal_um: np.ndarray
    optimal_length_um: float | None  # the grid oracle's, between the two cells; None: unreachable


def _maze(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """A perfect maze on odd cells (randomised depth-first search)."""
    free = np.zeros((rows, cols), bool)
    stack = [(1, 1)]
    free[1, 1] = True
    while stack:
        r, c = stack[-1]
        options = [(r + dr, c + dc, dr, dc) for dr, dc in ((0, 2), (2, 0), (0, -2), (-2, 0))
                   if 0 < r + dr < rows - 1 and 0 < c + dc < cols - 1 and not free[r + dr, c + dc]]
        if not options:
            stack.pop()
            continue
        nr, nc, dr, dc = options[int(rng.integers(len(options)))]
        free[r + dr // 2, c + dc // 2] = free[nr, nc] = True
        stack.append((nr, nc))
    return free


@st.composite
def grid_maps(draw: st.DrawFn, max_cells: int = 24) -> np.ndarray:
    kind = draw(st.sampled_from(["blocks", "door", "maze", "rooms"]))
    rows, cols = draw(st.integers(5, max_cells)), draw(st.integers(5, max_cells))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "blocks":
        return rng.uniform(size=(rows, cols)) >= draw(st.floats(0.0, 0.35))
    if kind == "door":
        free = np.ones((rows, cols), bool)
        wall = int(rng.integers(1, cols - 1))
        free[:, wall] = False
        free[int(rng.integers(rows)), wall] = True
        return free
    if kind == "maze":
        return _maze(rng, rows | 1, cols | 1)
    free = np.ones((rows, cols), bool)
    for r in range(4, rows, 5):
        free[r, :] = False
        free[r, rng.integers(cols, size=2)] = True
    for c in range(4, cols, 5):
        free[:, c] = False
        free[rng.integers(rows, size=2), c] = True
    return free


@st.composite
def planning_problems(draw: st.DrawFn, cell_um: float = 100.0, pixels_per_cell: int = 5,
                      max_cells: int = 24) -> PlanningProblem:
    free = draw(grid_maps(max_cells=max_cells))
    radius_um = draw(st.floats(5.0, 0.3 * cell_um))
    resolution_um = cell_um / pixels_per_cell
    pixels = np.kron(np.pad(free, 1, constant_values=False), np.ones((pixels_per_cell,) * 2, bool))
    clearance = LabeledMap.from_obstacles(~pixels, resolution_um).clearance_um
    cells = np.argwhere(free)
    if len(cells) == 0:
        free = free.copy()
        free[0, 0] = True
        cells = np.argwhere(free)
    start_cell = cells[draw(st.integers(0, len(cells) - 1))]
    goal_cell = cells[draw(st.integers(0, len(cells) - 1))]

    def centre(cell: np.ndarray) -> np.ndarray:  # (x, y) um, the padding shifts by one cell
        return (np.array([cell[1], cell[0]], float) + 1.5) * cell_um

    path = GridGraph(free).shortest(tuple(start_cell), tuple(goal_cell))
    return PlanningProblem(free, cell_um, clearance, resolution_um, radius_um,
                           centre(start_cell), centre(goal_cell),
                           None if path is None else path.length * cell_um)
