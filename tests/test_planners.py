"""Planners as plug-ins: the registry, the scenario's choice, the interface's errors, and
paper-simulation end to end with each built-in planner."""

from __future__ import annotations

import json
import textwrap

import numpy as np
import pytest

from scenarios import load_scenario, scenario_sha256
from tests.conftest import oemtwin
from twin.mapping import LabeledMap
from twin.planning.planner import (
    Discs,
    MultiOEMPlanner,
    PlanningWorld,
    first_conflict_s,
    path_length_um,
)
from twin.planning.registry import BUILT_IN, PlannerError, make_planner, planner_names
from twin.testing.invariants import path_violations


def _world() -> PlanningWorld:
    obstacles = np.zeros((200, 300), bool)
    obstacles[:, :3] = obstacles[:, -3:] = obstacles[:3, :] = obstacles[-3:, :] = True
    obstacles[:150, 140:160] = True  # a wall to go around
    return PlanningWorld(LabeledMap.from_obstacles(obstacles, 10.0).clearance_um, 10.0, 60.0)


@pytest.mark.parametrize("name", sorted(BUILT_IN))
def test_each_built_in_planner_goes_around_a_wall_and_repeats_itself(name) -> None:
    world = _world()
    start, goal = np.array([700.0, 500.0]), np.array([2300.0, 500.0])
    answers = []
    for _ in range(2):
        planner = make_planner(name)
        planner.prepare(world, np.random.default_rng(3))
        if isinstance(planner, MultiOEMPlanner):
            timed = planner.plan_all(start[None], goal[None], Discs.empty())[0]
            path = None if timed is None else timed.points_um
        else:
            path = planner.plan(start, goal, Discs.empty())
        assert path is not None
        assert path_violations(path, start, goal, world.clearance_um, 10.0, 60.0) == []
        assert path[:, 1].max() > 1500.0  # over the top of the wall
        answers.append(path)
    assert np.array_equal(*answers)
    assert path_length_um(answers[0]) < 1.2 * (2 * 1500 - 1000 + 1600)


def _fake_distribution(tmp_path, monkeypatch, name: str, target: str) -> None:
    """A package that registers ``name`` under the oemtwin.planners entry-point group."""
    info = tmp_path / "fake_planners-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: fake-planners\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(f"[oemtwin.planners]\n{name} = {target}\n")
    (tmp_path / "fake_planners.py").write_text(textwrap.dedent("""
        from twin.planning.grid_astar import GridAStarPlanner

        class Coarse(GridAStarPlanner):
            def __init__(self, cell_um=80.0):
                super().__init__(cell_um=cell_um)
        """))
    monkeypatch.syspath_prepend(str(tmp_path))


def test_planners_come_by_name_by_module_path_and_by_entry_point(tmp_path, monkeypatch) -> None:
    assert type(make_planner("grid_astar")).__name__ == "GridAStarPlanner"
    by_path = make_planner("twin.planning.grid_astar:GridAStarPlanner", {"cell_um": 5.0})
    assert by_path.cell_um_option == 5.0  # type: ignore[union-attr]
    _fake_distribution(tmp_path, monkeypatch, "coarse", "fake_planners:Coarse")
    assert "coarse" in planner_names()
    assert make_planner("coarse").cell_um_option == 80.0  # type: ignore[union-attr]


@pytest.mark.parametrize(("spec", "options", "words"), [
    ("nope", None, "not a built-in name"),
    ("no_such_module:Planner", None, "cannot import no_such_module: ModuleNotFoundError"),
    ("twin.planning.grid_astar:Missing", None, "has no Missing"),
    ("twin.planning.grid_astar:math", None, "is not a class"),
    ("twin.planning.planner:Discs", None, "is not a planner"),
    ("grid_astar", {"cell_size": 5}, "unexpected keyword argument 'cell_size'"),
    ("grid_astar", {"cell_um": -1.0}, "cell_um must be positive"),
    ("prioritized", {"single": "prioritized"}, "not a single-OEM planner"),
])
def test_a_planner_that_cannot_be_built_is_one_line(spec, options, words) -> None:
    with pytest.raises(PlannerError) as caught:
        make_planner(spec, options)
    message = str(caught.value)
    assert words in message and "\n" not in message


def test_the_planner_choice_enters_the_scenario_hash_only_when_it_is_not_the_default() -> None:
    paper = load_scenario("paper-simulation")
    default = paper.model_copy(update={"pathfinding": paper.pathfinding.model_copy(
        update={"planner": "prm_star", "planner_options": {}})})
    other = paper.model_copy(update={"pathfinding": paper.pathfinding.model_copy(
        update={"planner": "grid_astar"})})
    assert scenario_sha256(default) == scenario_sha256(paper) != scenario_sha256(other)


def test_a_scenario_with_a_planner_that_cannot_be_built_exits_2_before_running(tmp_path) -> None:
    from importlib import resources

    text = resources.files("scenarios").joinpath("smoke.toml").read_text()
    scenario = tmp_path / "smoke-planner.toml"
    scenario.write_text(text.replace("roadmap_milestones = 600", 'roadmap_milestones = 600\n'
                                     'planner = "grid_astar"\nplanner_options = { cell_size = 3 }'))
    out = tmp_path / "run"
    result = oemtwin("run", str(scenario), "--out", str(out), "--quiet")
    assert result.returncode == 2
    assert result.stderr.strip().count("\n") == 0 and "cell_size" in result.stderr
    assert not out.exists()  # nothing half-written


class _ReturnsGarbage:
    def prepare(self, world, rng):
        pass

    def plan(self, start_um, goal_um, obstacles):
        return np.array([1.0, 2.0, 3.0])


def test_a_planner_that_breaks_the_interface_mid_run_is_named() -> None:
    from twin.modules.pathfinding import checked_path

    with pytest.raises(PlannerError, match=r"a path is a finite \(k >= 2, 2\) array"):
        checked_path(_ReturnsGarbage().plan(None, None, None), np.zeros(2), np.ones(2))


@pytest.mark.parametrize("name", ["grid_astar", "fmt_star", "rrt_star", "prioritized"])
def test_paper_simulation_runs_end_to_end_with_each_built_in_planner(tmp_path, name) -> None:
    out = tmp_path / name
    result = oemtwin("run", "paper-simulation", "--planner", name, "--time-limit-s", "8",
                      "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    record = json.loads((out / "result.json").read_text())
    assert record["pathfinding"]["planner"] == name
    assert record["pathfinding"]["queries"] > 0
    assert record["metrics"]["pathfinding_success_rate"] > 80.0


def _write_benchmark(folder) -> tuple:
    """A MovingAI-format map (a wall with a door) and its scenario, written by the project."""
    from twin.planning.grid_paths import GridGraph
    from twin.testing.movingai import Query, write_map, write_scen

    free = np.ones((12, 16), bool)
    free[:, 7] = False
    free[9, 7] = True
    write_map(folder / "door.map", free)
    graph = GridGraph(free)
    pairs = [((1, 1), (2, 14)), ((10, 2), (0, 15)), ((5, 5), (6, 9)), ((0, 0), (11, 15))]
    queries = [Query(0, "door.map", 16, 12, (s[1], s[0]), (g[1], g[0]),
                     graph.shortest(s, g).length) for s, g in pairs]
    write_scen(folder / "door.map.scen", queries)
    return folder / "door.map.scen", queries


def test_planners_bench_writes_an_ompl_log_a_planner_arena_database_and_a_summary(tmp_path) -> None:
    import sqlite3

    from ompl.tools import readBenchmarkLog

    scen, _queries = _write_benchmark(tmp_path)
    out = tmp_path / "bench"
    result = oemtwin("planners", "bench", "--planner", "grid_astar", "--planner",
                      "exact=grid_astar", "--options", 'exact={"cell_um": 100.0, "shortcut": false}',
                      "--planner", "prm_star", "--options", 'prm_star={"milestones": 500}',
                      "--scen", str(scen), "--scenario", "smoke", "--queries", "5",
                      "--repeats", "2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert (out / "summary.md").read_text() == result.stdout
    with sqlite3.connect(out / "benchmark.db") as db:
        tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        assert {"experiments", "plannerConfigs", "enums", "runs", "progress"} <= tables
        experiments = [col[1] for col in db.execute("PRAGMA table_info(experiments)")]
        assert experiments[:12] == ["id", "name", "totaltime", "timelimit", "memorylimit",
                                    "runcount", "version", "hostname", "cpuinfo", "date", "seed",
                                    "setup"]
        runs = [col[1] for col in db.execute("PRAGMA table_info(runs)")]
        assert runs[3:] == ["solved", "time", "status", "path_length", "optimal_length",
                            "length_ratio", "query", "repetition", "prepare_time"]
        counts = dict(db.execute("SELECT plannerConfigs.name, COUNT(*) FROM runs JOIN "
                                 "plannerConfigs ON runs.plannerid = plannerConfigs.id "
                                 "GROUP BY plannerConfigs.name"))
        assert counts == {"grid_astar": 2 * (4 + 5), "exact": 2 * (4 + 5), "prm_star": 2 * (4 + 5)}
        # the raw grid path is the .scen optimum, to 1e-6 (in cells of 100 um)
        exact = db.execute("SELECT path_length, optimal_length FROM runs JOIN plannerConfigs ON "
                           "runs.plannerid = plannerConfigs.id JOIN experiments ON "
                           "runs.experimentid = experiments.id WHERE plannerConfigs.name = "
                           "'exact' AND experiments.name = 'door.map'").fetchall()
        assert len(exact) == 8 and all(abs(a - b) / 100.0 < 1e-6 for a, b in exact)
    # OMPL's own reader parses the log again
    readBenchmarkLog(str(tmp_path / "again.db"), [str(out / "door.map.log")], False)
    assert "| door.map | exact | 8/8 (100.0 %)" in result.stdout


@pytest.mark.parametrize(("args", "words"), [
    (["--planner", "nope", "--scenario", "smoke"], "planner 'nope'"),
    (["--planner", "grid_astar"], "name at least one map"),
    (["--planner", "grid_astar", "--scen", "missing.scen"], "missing.scen"),
    (["--planner", "grid_astar", "--planner", "grid_astar", "--scenario", "smoke"],
     "labels must differ"),
    (["--planner", "grid_astar", "--options", "other={}", "--scenario", "smoke"],
     "no planner labelled 'other'"),
    (["--planner", "grid_astar", "--options", "grid_astar=[1]", "--scenario", "smoke"],
     "not a JSON object"),
])
def test_planners_bench_refuses_bad_input_in_one_line(tmp_path, args, words) -> None:
    result = oemtwin("planners", "bench", *args, "--out", str(tmp_path / "out"))
    assert result.returncode == 2 and words in result.stderr, result.stderr
    assert result.stderr.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_planners_check_and_list_on_the_command_line() -> None:
    listed = oemtwin("planners", "list")
    assert listed.returncode == 0 and all(name in listed.stdout for name in BUILT_IN)
    good = oemtwin("planners", "check", "grid_astar", "--examples", "20")
    assert good.returncode == 0 and "every check passed" in good.stdout
    bad = oemtwin("planners", "check", "twin.testing.broken:IgnoresMovingObstacles",
                   "--examples", "60")
    assert bad.returncode == 1 and "counterexample: PlanningProblem(" in bad.stderr


def _corridor_with_siding() -> PlanningWorld:
    """2.6 mm x 1.4 mm: two halls joined by a corridor one OEM wide (y 540-860 um) through a
    block (x 800-1800), a siding above its middle (x 1100-1500, up to y 1260)."""
    obstacles = np.zeros((140, 260), bool)  # row 0 at y = 0, 10 um a pixel
    obstacles[:10], obstacles[-10:], obstacles[:, :10], obstacles[:, -10:] = True, True, True, True
    obstacles[:, 80:180] = True
    obstacles[54:86, 80:180] = False
    obstacles[86:126, 110:150] = False
    clearance = LabeledMap.from_obstacles(obstacles, 10.0).clearance_um
    return PlanningWorld(clearance, 10.0, 125.0, 100.0, 400.0)


def test_yielding_sends_one_of_two_oems_head_on_in_a_corridor_aside_and_the_other_after_it():
    world = _corridor_with_siding()
    planner = make_planner("yielding")
    planner.prepare(world, np.random.default_rng(0))
    starts = np.array([[1000.0, 700.0], [1600.0, 700.0]])
    goals = np.array([[2150.0, 700.0], [450.0, 700.0]])
    # planned one by one around each other (the paper's way), neither has a path
    for i in (0, 1):
        other = Discs(starts[[1 - i]], np.array([100.0]))
        assert planner.single.plan(starts[i], goals[i], other) is None
    passer, aside = planner.plan_all(starts, goals, Discs.empty())
    assert passer is not None and aside is not None
    assert np.allclose(passer.points_um[[0, -1]], [starts[0], goals[0]])
    assert np.allclose(aside.points_um[0], starts[1])
    refuge = aside.points_um[-1]
    assert world.clearance_at(refuge) >= 125.0
    # the refuge keeps clear of the passer's way, and the two never meet on their timed paths
    gaps = [np.min(np.linalg.norm(passer.position_at(np.linspace(0, 20, 400)) - refuge, axis=1))]
    assert min(gaps) >= 225.0
    assert first_conflict_s(passer, aside, 225.0) is None
    assert passer.times_s[0] > 0  # it waits until the other is out of its way
