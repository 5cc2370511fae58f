"""OMPL's single-query planners behind the single-OEM interface: RRT* and FMT*.

Each query is a fresh OMPL problem on the clearance map with that query's discs; it is
seeded from the run's generator and the query itself (the same query, same answer, in
any order and in any process). RRT* stops after ``iterations`` iterations, FMT* after its
``samples`` samples, never on wall time. A straight segment that is clear is returned
without asking OMPL; a start that OMPL would refuse (an OEM pushed closer to a wall or a
disc than the planner's margin) is first moved straight out to the nearest valid state.
Paths are shortcut greedily.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.planning.free_space import FreeSpace
from twin.planning.ompl_space import OmplSpace, seed_ompl, state_valid
from twin.planning.planner import Discs, PlanningWorld

_ESCAPE_DIRECTIONS = 16


class _OmplQueryPlanner:
    """What RRT* and FMT* share: a seeded OMPL problem a query."""

    def __init__(self, shortcut: bool = True) -> None:
        self.shortcut = bool(shortcut)
        self.last_failure: str | None = None

    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None:
        self.world = world
        self.free = FreeSpace(world)
        self._entropy = int(rng.integers(2**63))

    def _seed(self, start: np.ndarray, goal: np.ndarray) -> int:
        words = np.concatenate([start, goal]).astype(np.float64).view(np.uint32)
        return int(np.random.SeedSequence([self._entropy, *words.tolist()]).generate_state(1)[0])

    def _make(self, info: Any) -> Any:
        raise NotImplementedError

    def _terminate(self, planner: Any) -> Any:
        raise NotImplementedError

    def _escape(self, problem: OmplSpace, start: np.ndarray, discs: Discs) -> np.ndarray | None:
        """The nearest valid state that the start sees (itself when it is valid)."""
        clearance = self.free.clearance_um
        centres = np.ascontiguousarray(discs.xy_um, float).reshape(-1, 2)
        reach = discs.radius_um + self.free.radius_um + 0.5 * problem.step_um

        def valid(xy: np.ndarray) -> bool:
            return bool(state_valid(clearance, self.free.resolution_um, problem.threshold_um,
                                    centres, reach, xy[0], xy[1]))

        if valid(start):
            return start
        angles = np.arange(_ESCAPE_DIRECTIONS) * (2 * np.pi / _ESCAPE_DIRECTIONS)
        directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        apart = self.free.discs_apart_from(start, discs)
        radius = self.free.start_radius(start)
        for distance in problem.step_um * np.array([1.0, 2.0, 4.0, 8.0]):
            for direction in directions:
                candidate = start + distance * direction
                if valid(candidate) and self.free.segment_clear(start, candidate, apart, radius):
                    return candidate
        return None

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        start, goal = np.asarray(start_um, float), np.asarray(goal_um, float)
        self.last_failure = self.free.end_off_the_map(start, goal)
        if self.last_failure is not None:
            return None
        if self.free.segment_clear(start, goal, obstacles, self.free.start_radius(start)):
            return np.stack([start, goal])
        seed_ompl(self._seed(start, goal))
        with OmplSpace(self.free.clearance_um, self.free.resolution_um, self.free.radius_um,
                       obstacles) as problem:
            origin = self._escape(problem, start, obstacles)
            if origin is None:
                self.last_failure = "start"
                return None
            planner = self._make(problem.info)
            problem.setup.setPlanner(planner)
            problem.setup.setStartAndGoalStates(problem.state(origin), problem.state(goal))
            problem.setup.setup()
            if not problem.info.isValid(problem.state(goal)):
                self.last_failure = "goal"
                del planner
                return None
            problem.setup.solve(self._terminate(planner))
            solved = problem.setup.haveExactSolutionPath()
            points = None
            if solved:
                found = problem.setup.getSolutionPath()
                points = np.array([(found.getState(k)[0], found.getState(k)[1])
                                   for k in range(found.getStateCount())])
                del found
            problem.setup.clear()
            del planner
        if points is None:
            self.last_failure = "graph"
            return None
        points[0] = origin
        path = points if origin is start else np.vstack([start, points])
        return self.free.shortcut(path, obstacles) if self.shortcut else path


class RRTStarPlanner(_OmplQueryPlanner):
    """OMPL's RRT* (``og.RRTstar``): ``iterations`` per query, ``range_um`` the longest
    extension (None: eight clearance radii; OMPL's own default, a fifth of the map, made
    each motion check on the paper's map 25 times dearer), ``goal_bias`` the share of
    samples at the goal."""

    def __init__(self, iterations: int = 1000, range_um: float | None = None,
                 goal_bias: float = 0.05, shortcut: bool = True) -> None:
        super().__init__(shortcut)
        if iterations < 1 or not 0.0 <= goal_bias <= 1.0 or (range_um is not None and range_um <= 0):
            raise ValueError(f"rrt_star: iterations >= 1, 0 <= goal_bias <= 1 and a positive "
                             f"range_um, got {iterations}, {goal_bias}, {range_um}")
        self.iterations, self.range_um, self.goal_bias = int(iterations), range_um, goal_bias

    def _make(self, info: Any) -> Any:
        from ompl import geometric as og

        planner = og.RRTstar(info)
        planner.setGoalBias(self.goal_bias)
        planner.setRange(self.range_um if self.range_um is not None else 8.0 * self.free.radius_um)
        return planner

    def _terminate(self, planner: Any) -> Any:
        from ompl import base as ob

        limit = self.iterations
        return ob.PlannerTerminationCondition(lambda: planner.numIterations() >= limit)


class FMTStarPlanner(_OmplQueryPlanner):
    """OMPL's FMT* (``og.FMT``): one batch of ``samples`` states per query (not extended:
    a query that the batch does not solve fails)."""

    def __init__(self, samples: int = 1000, shortcut: bool = True) -> None:
        super().__init__(shortcut)
        if samples < 2:
            raise ValueError(f"fmt_star: samples >= 2, got {samples}")
        self.samples = int(samples)

    def _make(self, info: Any) -> Any:
        from ompl import geometric as og

        planner = og.FMT(info)
        planner.setNumSamples(self.samples)
        # Extended FMT* (OMPL's default) adds samples until it succeeds: on a query without
        # a solution it never stops, and grows without bound.
        planner.setExtendedFMT(False)
        return planner

    def _terminate(self, planner: Any) -> Any:
        from ompl import base as ob

        return ob.PlannerTerminationCondition(lambda: False)  # FMT* ends with its batch
