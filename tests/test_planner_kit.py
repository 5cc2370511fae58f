"""The planner-testing kit holds the built-in PRM* to its invariants, and catches a planner
that breaks them with a shrunk counterexample."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, find, given, settings

from twin.planning.pathfinding import PRMStarPlanner
from twin.planning.planner import Discs, PlanningWorld
from twin.testing.invariants import path_violations
from twin.testing.strategies import PlanningProblem, planning_problems


def _violations(problem: PlanningProblem, path: np.ndarray | None) -> list[str]:
    return path_violations(path, problem.start_um, problem.goal_um, problem.clearance_um,
                           problem.resolution_um, problem.radius_um)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(planning_problems(max_cells=14))
def test_every_path_of_the_built_in_prm_star_keeps_the_invariants(problem: PlanningProblem) -> None:
    try:
        finder = PRMStarPlanner(400, 8)
        finder.prepare(PlanningWorld(problem.clearance_um, problem.resolution_um, problem.radius_um),
                       np.random.default_rng(0))
    except ValueError:  # no room at all for an OEM of this radius
        return
    path = finder.plan(problem.start_um, problem.goal_um, Discs.empty())
    assert _violations(problem, path) == []


def test_a_planner_that_goes_straight_through_walls_is_caught_and_shrunk() -> None:
    def straight(problem: PlanningProblem) -> np.ndarray:
        return np.stack([problem.start_um, problem.goal_um])

    counterexample = find(planning_problems(max_cells=14),
                          lambda p: bool(_violations(p, straight(p))),
                          settings=settings(max_examples=500, database=None))
    problems = _violations(counterexample, straight(counterexample))
    assert problems and "under the" in problems[0]
    assert counterexample.free_cells.size <= 60  # shrunk toward a small map


def test_a_planner_that_stops_short_of_the_goal_is_caught() -> None:
    def short(problem: PlanningProblem) -> np.ndarray:
        return np.stack([problem.start_um, problem.start_um + 0.5 * (problem.goal_um - problem.start_um)])

    counterexample = find(planning_problems(max_cells=14),
                          lambda p: any("not at the goal" in v for v in _violations(p, short(p))),
                          settings=settings(max_examples=500, database=None))
    assert np.hypot(*(counterexample.goal_um - counterexample.start_um)) > 0
