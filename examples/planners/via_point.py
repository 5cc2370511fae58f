"""An example single-OEM planner for oemtwin: straight, or through one via point.

    pytest --oemtwin-planner=via_point:ViaPoint        (with this folder on PYTHONPATH)
    oemtwin planners check via_point:ViaPoint
    oemtwin run paper-simulation --planner via_point:ViaPoint

It tries the straight segment from start to goal; when that is blocked, ``candidates``
via points drawn (from the run's generator, once, in ``prepare``) over the free map, and
keeps the shortest two-leg path whose legs are both clear. Incomplete on purpose (a maze
needs more than one turn): the kit reports its completeness against the grid oracle,
and holds every path it returns to the invariants.
"""

from __future__ import annotations

import numpy as np

from twin.planning.free_space import FreeSpace
from twin.planning.planner import Discs, PlanningWorld


class ViaPoint:
    def __init__(self, candidates: int = 200) -> None:
        if candidates < 1:
            raise ValueError(f"candidates must be at least 1, got {candidates}")
        self.candidates = candidates
        self.last_failure: str | None = None

    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None:
        """Draw the via points once, where an OEM fits (clearance >= radius + 2 pixels)."""
        self.free = FreeSpace(world)  # segment checks against the map and discs
        rows, cols = np.nonzero(world.clearance_um >= world.radius_um + 2 * world.resolution_um)
        if len(rows) == 0:
            raise ValueError("no room for an OEM on this map")
        picks = rng.integers(len(rows), size=self.candidates)
        self.via_um = (np.stack([cols[picks], rows[picks]], axis=1) + 0.5) * world.resolution_um

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        start, goal = np.asarray(start_um, float), np.asarray(goal_um, float)
        self.last_failure = self.free.end_off_the_map(start, goal)
        if self.last_failure is not None:
            return None
        # The first leg may leave a wall or a disc that the start is already close to.
        first_radius = self.free.start_radius(start)
        leaving = self.free.discs_apart_from(start, obstacles)
        if self.free.segment_clear(start, goal, obstacles, first_radius):
            return np.stack([start, goal])
        order = np.argsort(np.hypot(*(self.via_um - start).T) + np.hypot(*(self.via_um - goal).T),
                           kind="stable")
        for k in order:  # shortest two-leg path first: the first clear one is the best
            via = self.via_um[k]
            if (self.free.segment_clear(start, via, leaving, first_radius)
                    and self.free.segment_clear(via, goal, obstacles)):
                return np.stack([start, via, goal])
        self.last_failure = "graph"
        return None
