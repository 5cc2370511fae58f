"""Planners that are wrong on purpose: the kit's proof that it catches what it should.

    pytest --oemtwin-planner=twin.testing.broken:CornerCutting     # fails, shrunk

Each breaks one promise of ``twin/planning/planner.py`` and is otherwise a working
planner (grid A* or PRM*), so that only the check for that promise can catch it.
"""

from __future__ import annotations

import numpy as np

from twin.planning.grid_astar import GridAStarPlanner
from twin.planning.pathfinding import PRMStarPlanner
from twin.planning.planner import Discs, PlanningWorld


class CornerCutting(GridAStarPlanner):
    """Grid A* whose shortcut checks a segment only at its ends and its middle, and so cuts
    across the corners of obstacles."""

    def __init__(self) -> None:
        super().__init__(shortcut=False)

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        path = super().plan(start_um, goal_um, obstacles)
        if path is None:
            return None

        def looks_clear(a: np.ndarray, b: np.ndarray) -> bool:
            return all(self.free.world.clearance_at(p) >= self.free.radius_um
                       for p in (a, 0.5 * (a + b), b))

        kept, i = [0], 0
        while i < len(path) - 1:
            j = len(path) - 1
            while j > i + 1 and not looks_clear(path[i], path[j]):
                j -= 1
            kept.append(j)
            i = j
        return path[kept]


class WrongEndpoint(GridAStarPlanner):
    """Grid A* that stops at the centre of the goal's cell instead of at the goal."""

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        path = super().plan(start_um, goal_um, obstacles)
        if path is None:
            return None
        row, col = self.cell_of(np.asarray(goal_um, float))
        return np.vstack([path[:-1], self.centre_of(row, col)])


class Nondeterministic(PRMStarPlanner):
    """PRM* whose roadmap is drawn from a generator that all its instances share (a
    module-level generator) instead of the run's: two planners prepared with the same seed
    draw different roadmaps. (Not OS entropy: the kit's search for this bug, and the time
    that it takes, are then the same on every run of the suite.)"""

    _shared = np.random.default_rng(0)

    def __init__(self) -> None:
        super().__init__(milestones=100, connect_neighbours=8)

    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None:
        super().prepare(world, np.random.default_rng(self._shared.integers(2**63)))


class IgnoresMovingObstacles(GridAStarPlanner):
    """Grid A* that plans as if there were no moving obstacles."""

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        return super().plan(start_um, goal_um, Discs.empty())
