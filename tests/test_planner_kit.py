"""The planner-testing kit: the built-in planners pass it, four broken planners are caught
with a shrunk counterexample, and the invariants catch what they promise to."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import find, settings

from twin.planning.planner import Discs, PlanningWorld, TimedPath
from twin.testing import PlannerCheckFailed, broken, check_planner
from twin.testing.invariants import fleet_violations, path_violations
from twin.testing.strategies import PlanningProblem, planning_problems

CI_EXAMPLES = 40  # bench/planner_kit.py runs 10,000


def _violations(problem: PlanningProblem, path: np.ndarray | None) -> list[str]:
    return path_violations(path, problem.start_um, problem.goal_um, problem.clearance_um,
                           problem.resolution_um, problem.radius_um, problem.obstacles)


@pytest.mark.parametrize(("planner", "options"), [
    ("prm_star", {"milestones": 400, "connect_neighbours": 8}),
    ("grid_astar", None),
    ("fmt_star", {"samples": 300}),
    ("prioritized", {"single": "grid_astar"}),
])
def test_a_built_in_planner_passes_every_check_of_the_kit(planner, options) -> None:
    report = check_planner(planner, options, examples=CI_EXAMPLES)
    assert report.examples >= 0.75 * CI_EXAMPLES  # distinct problems (hypothesis may repeat one)
    assert report.solvable > 0 and report.success_rate >= 0.8, str(report)


def test_grid_astar_is_the_oracle_on_the_kit_s_problems() -> None:
    report = check_planner("grid_astar", {"cell_um": 100.0, "shortcut": False},
                           examples=CI_EXAMPLES, max_length_factor=1.0 + 1e-9, min_success_rate=1.0)
    assert report.success_rate == 1.0 and max(report.length_ratios) <= 1.0 + 1e-9


@pytest.mark.parametrize(("planner", "check", "symptom"), [
    (broken.CornerCutting, "paths", "clearance"),
    (broken.WrongEndpoint, "paths", "not at the goal"),
    (broken.Nondeterministic, "determinism", "same seed"),
    (broken.IgnoresMovingObstacles, "paths", "obstacle disc"),
])
def test_a_broken_planner_is_caught_with_a_shrunk_counterexample(planner, check, symptom) -> None:
    with pytest.raises(PlannerCheckFailed) as caught:  # the check that should catch it, alone
        check_planner(planner, examples=200, checks=(check,))
    failure = caught.value
    assert failure.check == check and any(symptom in p for p in failure.problems), failure.problems
    counterexample = failure.counterexample
    assert isinstance(counterexample, PlanningProblem)
    assert counterexample.free_cells.size <= 100  # shrunk toward a small map
    assert "map (one row a line" in str(failure)  # printed for a person to replay
    if check == "paths":  # the counterexample replays: the planner fails it again
        again = planner()
        again.prepare(counterexample.world, np.random.default_rng(0))
        path = again.plan(counterexample.start_um, counterexample.goal_um, counterexample.obstacles)
        assert _violations(counterexample, path)


def test_a_planner_that_goes_straight_through_walls_is_caught_and_shrunk() -> None:
    def straight(problem: PlanningProblem) -> np.ndarray:
        return np.stack([problem.start_um, problem.goal_um])

    counterexample = find(planning_problems(max_cells=14),
                          lambda p: bool(_violations(p, straight(p))),
                          settings=settings(max_examples=500, database=None))
    problems = _violations(counterexample, straight(counterexample))
    assert problems and "under the" in problems[0]
    assert counterexample.free_cells.size <= 60


def test_the_disc_invariant_measures_the_exact_gap_and_spares_a_disc_over_the_start() -> None:
    clearance = np.full((100, 100), 1000.0, np.float32)
    start, goal = np.array([100.0, 500.0]), np.array([900.0, 500.0])
    path = np.stack([start, goal])
    near = Discs(np.array([[500.0, 529.0]]), np.array([10.0]))  # gap 29 < 20 + 10
    assert path_violations(path, start, goal, clearance, 10.0, 20.0, near)
    far = Discs(np.array([[500.0, 531.0]]), np.array([10.0]))
    assert path_violations(path, start, goal, clearance, 10.0, 20.0, far) == []
    over_start = Discs(np.array([[105.0, 500.0]]), np.array([10.0]))
    assert path_violations(path, start, goal, clearance, 10.0, 20.0, over_start) == []


def test_the_fleet_invariant_catches_two_oems_that_meet_and_spares_one_that_waits() -> None:
    world = PlanningWorld(np.full((100, 100), 1000.0, np.float32), 10.0, 20.0, max_speed_um_s=100.0)
    starts = np.array([[100.0, 500.0], [500.0, 100.0]])
    goals = np.array([[900.0, 500.0], [500.0, 900.0]])
    crossing = [TimedPath.at_speed(np.stack([s, g]), 100.0) for s, g in zip(starts, goals, strict=True)]
    problems = fleet_violations(crossing, starts, goals, world)
    assert problems and "OEMs 0 and 1" in problems[0]
    waiting = [crossing[0], TimedPath.at_speed(np.stack([starts[1], goals[1]]), 100.0, start_s=6.0)]
    assert fleet_violations(waiting, starts, goals, world) == []
    jumping = [TimedPath(np.stack([starts[0], goals[0]]), np.zeros(2)), None]
    assert "in no time" in fleet_violations(jumping, starts, goals, world)[0]


def test_the_pytest_plugin_runs_the_kit_s_suite_against_a_named_planner(pytester) -> None:
    # In this process (pytester): a fresh pytest configuration that loads the installed
    # plugins from their entry points as `pytest` on the command line does, without the
    # interpreter's start and imports (about 2.5 s a run).
    good = pytester.runpytest_inprocess("-p", "no:cacheprovider", "-p", "no:xdist",
                                        "--oemtwin-planner=grid_astar", "--oemtwin-examples=20")
    assert good.ret == 0, good.stdout.str() + good.stderr.str()
    good.assert_outcomes(passed=3)  # paths, blocked ends, determinism
    bad = pytester.runpytest_inprocess("-p", "no:cacheprovider", "-p", "no:xdist",
                                       "--oemtwin-planner=twin.testing.broken:WrongEndpoint",
                                       "--oemtwin-examples=50")
    assert bad.ret == 1, bad.stdout.str() + bad.stderr.str()
    assert "counterexample: PlanningProblem(" in bad.stdout.str()
    assert "not at the goal" in bad.stdout.str()
    unknown = pytester.runpytest_inprocess("-p", "no:cacheprovider", "-p", "no:xdist",
                                           "--oemtwin-planner=no_such_planner")
    assert unknown.ret == 4 and "planner 'no_such_planner'" in unknown.stderr.str()


def test_the_example_planner_in_examples_passes_the_kit(monkeypatch) -> None:
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).parents[1] / "examples" / "planners"))
    report = check_planner("via_point:ViaPoint", examples=CI_EXAMPLES)
    assert report.examples >= 0.75 * CI_EXAMPLES and 0 < report.success_rate < 1.0, str(report)
