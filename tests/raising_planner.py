"""A planner whose queries raise: a run that fails, for the sweep's tests (imported by name in
the runs' own processes, so it lives in a module, not in a test)."""

import numpy as np

from twin.planning.grid_astar import GridAStarPlanner
from twin.planning.planner import Discs


class Raises(GridAStarPlanner):
    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        raise RuntimeError("this planner always raises")
