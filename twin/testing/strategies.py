"""Hypothesis strategies for planning problems (the planner-testing kit).

    @given(planning_problems())
    def test_my_planner(problem): ...

``grid_maps()`` draws occupancy grids (True free) of five kinds -- the paper's bars and
blobs, scattered blocks, a wall with one narrow door, a maze, rooms -- and
``movingai_maps(paths)`` draws maps read from MovingAI ``.map`` files. ``planning_problems()``
turns a grid into a clearance map in um (``pixels_per_cell`` map pixels a cell) with a
start and a goal at cell centres in free space, optional moving obstacles (discs on and
near the straight line between them, none covering either end) and the grid oracle's
optimal length; ``blocked_end=True`` puts the goal (or the start) inside an obstacle
instead, for the error paths. ``fleet_problems()`` draws several OEMs' starts and goals on
one map; ``small_scenarios()`` draws valid small scenarios for whole-loop tests. Examples
shrink toward small, empty maps and few obstacles.

The radius of the OEM is at most a quarter cell, so that a corridor one cell wide is
passable for a planner that keeps two map pixels of margin: what the oracle calls
solvable is solvable.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
from hypothesis import strategies as st

from scenarios import Scenario, load_scenario
from scenarios.loader import parse_scenario
from twin.mapping import LabeledMap
from twin.planning.grid_paths import GridGraph
from twin.planning.planner import Discs, PlanningWorld
from twin.testing.movingai import read_map

MAP_KINDS = ("bars", "blocks", "door", "maze", "rooms")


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
    obstacles: Discs = field(default_factory=Discs.empty)

    @property
    def world(self) -> PlanningWorld:
        return PlanningWorld(self.clearance_um, self.resolution_um, self.radius_um)

    def __repr__(self) -> str:  # what a person needs to replay a counterexample
        rows = ["".join("." if f else "@" for f in row) for row in self.free_cells]
        discs = [((round(float(xy[0]), 2), round(float(xy[1]), 2)), round(float(r), 2))
                 for xy, r in zip(self.obstacles.xy_um, self.obstacles.radius_um, strict=True)]
        return (f"PlanningProblem(cell_um={self.cell_um}, radius_um={self.radius_um:.3f}, "
                f"start_um={self.start_um.tolist()}, goal_um={self.goal_um.tolist()}, "
                f"optimal_length_um={self.optimal_length_um}, discs={discs}, map (one row a line,"
                f" '@' blocked, padded by one blocked cell):\n" + "\n".join(rows) + ")")


@dataclass(frozen=True)
class FleetProblem:
    world: PlanningWorld
    starts_um: np.ndarray  # (n, 2)
    goals_um: np.ndarray  # (n, 2)
    free_cells: np.ndarray
    obstacles: Discs = field(default_factory=Discs.empty)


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


def _bars_and_blobs(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """The paper's static obstacles on a grid: a few straight bars and round blobs."""
    blocked = np.zeros((rows, cols), np.uint8)
    for _ in range(int(rng.integers(0, 3))):
        r, c = int(rng.integers(rows)), int(rng.integers(cols))
        length = int(rng.integers(2, max(3, max(rows, cols) // 2)))
        if rng.uniform() < 0.5:
            blocked[r, c:c + length] = 1
        else:
            blocked[r:r + length, c] = 1
    for _ in range(int(rng.integers(0, 4))):
        centre = (int(rng.integers(cols)), int(rng.integers(rows)))
        cv2.circle(blocked, centre, int(rng.integers(1, 3)), 1, -1)
    return blocked == 0


@st.composite
def grid_maps(draw: st.DrawFn, max_cells: int = 24, kinds: Sequence[str] = MAP_KINDS) -> np.ndarray:
    kind = draw(st.sampled_from(list(kinds)))
    rows, cols = draw(st.integers(5, max_cells)), draw(st.integers(5, max_cells))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "bars":
        return _bars_and_blobs(rng, rows, cols)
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


def movingai_maps(paths: Sequence[str | Path]) -> st.SearchStrategy[np.ndarray]:
    """Maps read from MovingAI ``.map`` files (read once each, drawn whole)."""
    maps = [read_map(Path(p)) for p in paths]
    return st.sampled_from(maps)


def clearance_of(free_cells: np.ndarray, pixels_per_cell: int, cell_um: float) -> np.ndarray:
    """The clearance map (um) of a grid padded by one blocked cell, ``pixels_per_cell`` a cell."""
    pixels = np.kron(np.pad(free_cells, 1, constant_values=False),
                     np.ones((pixels_per_cell,) * 2, bool))
    return LabeledMap.from_obstacles(~pixels, cell_um / pixels_per_cell).clearance_um


def cell_centre_um(cell: np.ndarray, cell_um: float) -> np.ndarray:
    """(x, y) um of a grid cell (row, col); the padding shifts by one cell."""
    return (np.array([cell[1], cell[0]], float) + 1.5) * cell_um


@st.composite
def obstacle_discs(draw: st.DrawFn, start_um: np.ndarray, goal_um: np.ndarray, radius_um: float,
                   cell_um: float, max_discs: int = 4) -> Discs:
    """Discs on and near the segment start-goal, none within reach of either end."""
    count = draw(st.integers(0, max_discs))
    xy, radii = [], []
    for _ in range(count):
        t = draw(st.floats(0.1, 0.9))
        offset = np.array(draw(st.tuples(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5)))) * cell_um
        r = draw(st.floats(2.0, 0.4 * cell_um))
        centre = start_um + t * (goal_um - start_um) + offset
        reach = r + radius_um
        if min(np.hypot(*(centre - start_um)), np.hypot(*(centre - goal_um))) > reach + 1.0:
            xy.append(centre)
            radii.append(r)
    return Discs(np.array(xy, float).reshape(-1, 2), np.array(radii, float))


@st.composite
def planning_problems(draw: st.DrawFn, cell_um: float = 100.0, pixels_per_cell: int = 10,
                      max_cells: int = 24, moving_obstacles: bool = False,
                      blocked_end: bool = False,
                      maps: st.SearchStrategy[np.ndarray] | None = None) -> PlanningProblem:
    free = draw(maps if maps is not None else grid_maps(max_cells=max_cells))
    radius_um = draw(st.floats(5.0, 0.25 * cell_um))
    clearance = clearance_of(free, pixels_per_cell, cell_um)
    cells = np.argwhere(free)
    if len(cells) == 0:
        free = free.copy()
        free[0, 0] = True
        clearance = clearance_of(free, pixels_per_cell, cell_um)
        cells = np.argwhere(free)
    start_cell = cells[draw(st.integers(0, len(cells) - 1))]
    goal_cell = cells[draw(st.integers(0, len(cells) - 1))]
    start, goal = cell_centre_um(start_cell, cell_um), cell_centre_um(goal_cell, cell_um)
    if blocked_end:
        # the padding's blocked ring always exists: a point deep inside a blocked cell
        walls = np.argwhere(np.pad(~free, 1, constant_values=True))
        wall = walls[draw(st.integers(0, len(walls) - 1))]
        inside = (np.array([wall[1], wall[0]], float) + 0.5) * cell_um
        if draw(st.booleans()):
            goal = inside
        else:
            start = inside
        return PlanningProblem(free, cell_um, clearance, cell_um / pixels_per_cell, radius_um,
                               start, goal, None)
    path = GridGraph(free).shortest(tuple(start_cell), tuple(goal_cell))
    problem = PlanningProblem(free, cell_um, clearance, cell_um / pixels_per_cell, radius_um,
                              start, goal, None if path is None else path.length * cell_um)
    if moving_obstacles:
        problem = replace(problem, obstacles=draw(obstacle_discs(start, goal, radius_um, cell_um)))
    return problem


@st.composite
def fleet_problems(draw: st.DrawFn, max_oems: int = 4, cell_um: float = 100.0,
                   pixels_per_cell: int = 10, max_cells: int = 16) -> FleetProblem:
    """Up to ``max_oems`` OEMs on one map, starts and goals at distinct free cell centres."""
    free = draw(grid_maps(max_cells=max_cells))
    cells = np.argwhere(free)
    count = draw(st.integers(1, max_oems))
    if len(cells) < 2 * count:
        free = np.ones_like(free)
        cells = np.argwhere(free)
    picks = draw(st.lists(st.integers(0, len(cells) - 1), min_size=2 * count,
                          max_size=2 * count, unique=True))
    centres = np.array([cell_centre_um(cells[k], cell_um) for k in picks])
    radius = draw(st.floats(5.0, 0.2 * cell_um))
    world = PlanningWorld(clearance_of(free, pixels_per_cell, cell_um), cell_um / pixels_per_cell,
                          radius, max_speed_um_s=100.0)
    return FleetProblem(world, centres[:count], centres[count:], free)


@st.composite
def small_scenarios(draw: st.DrawFn, base: str = "smoke") -> Scenario:
    """Valid small scenarios: ``base`` with 1-3 OEMs, 1-3 targets, 0-12 moving obstacles,
    0-2 bars and 0-4 blobs (each validated by the scenario schema as a file would be)."""
    data = load_scenario(base).model_dump(mode="json")
    data["oems"]["count"] = draw(st.integers(1, 3))
    data["targets"]["count"] = draw(st.integers(1, 3))
    data["moving_obstacles"]["count"] = draw(st.integers(0, 12))
    data["map"]["static_bars"] = draw(st.integers(0, 2))
    data["map"]["static_blobs"] = draw(st.integers(0, 4))
    data["name"] = f"{base}-drawn"
    return parse_scenario(data, f"a drawn {base} scenario")
