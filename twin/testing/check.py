"""``check_planner``: a planner against every invariant of the kit, in the spirit of
Gymnasium's ``check_env``.

    from twin.testing import check_planner
    report = check_planner("grid_astar")                       # a name, a class or a factory
    report = check_planner(MyPlanner, options={"cell_um": 10}, examples=500)
    print(report)       # completeness against the grid oracle, length over the optimum

Each check draws problems with hypothesis and, on the first broken promise, raises
:class:`PlannerCheckFailed` with hypothesis's shrunk counterexample (a map small enough to
read, printed row by row) and what broke. The checks, for a single-OEM planner:

* ``paths``: every path keeps the invariants of ``twin/testing/invariants.py`` among
  moving obstacles;
* ``blocked ends``: a goal inside an obstacle gives None, a start inside one does not
  raise;
* ``determinism``: two planners prepared with the same seed answer the same query alike;
* ``length``: (only with ``max_length_factor``) no path longer than that factor times the
  grid oracle's optimum;

and for a multi-OEM planner ``fleet`` (no two OEMs' discs overlap along the timed paths,
each path keeps the single-OEM promises) and ``determinism``. Completeness (solved over
solvable, the grid oracle deciding what is solvable) is a rate, reported, and a failure
only below ``min_success_rate``.
"""

from __future__ import annotations

import hashlib
import pickle
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hypothesis import HealthCheck, find, settings
from hypothesis import strategies as st
from hypothesis.errors import NoSuchExample

from twin.planning.planner import MultiOEMPlanner, PlanningWorld, path_length_um, plan_one
from twin.planning.registry import make_planner, planner_kind
from twin.testing.invariants import fleet_violations, path_violations
from twin.testing.strategies import FleetProblem, PlanningProblem, fleet_problems, planning_problems

PlannerSource = str | type | Callable[[], Any]


class PlannerCheckFailed(AssertionError):
    """A broken invariant: ``check`` names it, ``counterexample`` is hypothesis's shrunk
    problem, ``problems`` what the planner did wrong on it."""

    def __init__(self, check: str, counterexample: object, problems: list[str]) -> None:
        self.check, self.counterexample, self.problems = check, counterexample, problems
        super().__init__(f"check {check!r} failed: {'; '.join(problems)}\n"
                         f"counterexample: {counterexample!r}")


@dataclass
class CheckReport:
    planner: str
    kind: str
    examples: int = 0
    solvable: int = 0
    solved: int = 0
    length_ratios: list[float] = field(default_factory=list)

    @property
    def success_rate(self) -> float:
        return self.solved / self.solvable if self.solvable else 1.0

    def __str__(self) -> str:
        ratios = np.array(self.length_ratios)
        lengths = (f"length / grid optimum median {np.median(ratios):.3f}, max {ratios.max():.3f}"
                   if len(ratios) else "no lengths measured")
        asked = "solvable" if self.kind == "single" else "OEMs asked"
        return (f"{self.planner} ({self.kind}-OEM): every check passed on {self.examples} distinct "
                f"examples; solved {self.solved} of {self.solvable} {asked} "
                f"({100 * self.success_rate:.1f} %); {lengths}")


def _factory(source: PlannerSource, options: dict[str, Any] | None) -> tuple[Callable[[], Any], str]:
    if isinstance(source, str):
        make_planner(source, options)  # a bad name fails here, once
        return (lambda: make_planner(source, options)), source
    if isinstance(source, type):
        return (lambda: source(**(options or {}))), source.__name__
    return source, getattr(source, "__name__", repr(source))


def _prepared(factory: Callable[[], Any], world: PlanningWorld, seed: int) -> Any | None:
    """A new planner prepared on ``world``; None when the map leaves it no room (a planner
    may refuse a map with ValueError)."""
    planner = factory()
    try:
        planner.prepare(world, np.random.default_rng(seed))
    except ValueError:
        return None
    return planner


def _run(check: str, strategy: st.SearchStrategy[Any], broken: Callable[[Any], list[str]],
         examples: int, seed: int) -> None:
    """Search for an example that ``broken`` finds faults in; raise with it, shrunk.

    Each example is judged once: hypothesis replays examples while it shrinks, and a
    planner that is not deterministic would otherwise answer a replay differently (and
    hypothesis would give up on the search as flaky instead of shrinking)."""
    __tracebackhide__ = True  # pytest shows the counterexample, not the kit's frames
    judged: dict[bytes, list[str]] = {}

    def judge(example: Any) -> list[str]:
        key = hashlib.sha256(pickle.dumps(example)).digest()
        if key not in judged:
            judged[key] = broken(example)
        return judged[key]

    try:
        counterexample = find(strategy, lambda example: bool(judge(example)),
                              settings=settings(max_examples=examples, database=None, deadline=None,
                                                suppress_health_check=list(HealthCheck)),
                              random=random.Random(seed))
    except NoSuchExample:
        return
    raise PlannerCheckFailed(check, counterexample, judge(counterexample))


SINGLE_CHECKS = ("paths", "blocked ends", "determinism")
FLEET_CHECKS = ("fleet", "determinism")


def checks_for(planner: object) -> tuple[str, ...]:
    """The names of the checks that apply to ``planner``'s kind."""
    kind = planner_kind(type(planner))
    if kind is None:
        raise TypeError(f"{type(planner).__name__}: not a planner (it needs prepare() and plan() "
                        f"or plan_all())")
    return FLEET_CHECKS if kind == "multi" else SINGLE_CHECKS


def check_planner(source: PlannerSource, options: dict[str, Any] | None = None,
                  examples: int = 100, seed: int = 0, max_length_factor: float | None = None,
                  min_success_rate: float = 0.0, max_cells: int = 16,
                  checks: tuple[str, ...] | None = None) -> CheckReport:
    """Run the checks (see the module; default: all that apply) with ``examples``
    hypothesis examples each; raise :class:`PlannerCheckFailed` on the first failure, else
    return the report. Completeness is measured by the "paths" and "fleet" checks."""
    __tracebackhide__ = True
    factory, name = _factory(source, options)
    sample = factory()
    applicable = checks_for(sample)
    chosen = applicable if checks is None else checks
    unknown = [c for c in chosen if c not in applicable]
    if unknown:
        raise ValueError(f"{name}: no check {unknown[0]!r} for its kind; it has {applicable}")
    report = CheckReport(name, planner_kind(type(sample)) or "single")
    if isinstance(sample, MultiOEMPlanner):
        _check_fleet(factory, report, examples, seed, max_cells, chosen)
    else:
        _check_single(factory, report, examples, seed, max_length_factor, max_cells, chosen)
    if report.success_rate < min_success_rate:
        raise PlannerCheckFailed("completeness", f"{report.solvable} solvable problems", [
            (f"solved {report.solved} of {report.solvable} ({100 * report.success_rate:.1f} %), "
            f"under the {100 * min_success_rate:.1f} % asked")])
    return report


def _answer(planner: Any, problem: PlanningProblem) -> np.ndarray | None:
    return plan_one(planner, problem.start_um, problem.goal_um, problem.obstacles)


def _check_single(factory: Callable[[], Any], report: CheckReport, examples: int, seed: int,
                  max_length_factor: float | None, max_cells: int, checks: tuple[str, ...]
                  ) -> None:
    generating = [True]  # counts only while hypothesis generates, not while it shrinks

    def paths(problem: PlanningProblem) -> list[str]:
        planner = _prepared(factory, problem.world, seed)
        if planner is None:
            return []
        path = _answer(planner, problem)
        problems = path_violations(path, problem.start_um, problem.goal_um, problem.clearance_um,
                                   problem.resolution_um, problem.radius_um, problem.obstacles)
        ratio = None
        if path is not None and problem.optimal_length_um and len(problem.obstacles) == 0:
            ratio = path_length_um(path) / problem.optimal_length_um
            if max_length_factor is not None and ratio > max_length_factor:
                problems.append(f"length {path_length_um(path):.1f} um is {ratio:.3f} times the "
                                f"grid optimum {problem.optimal_length_um:.1f} um, over the "
                                f"{max_length_factor} allowed")
        if generating[0] and not problems:
            report.examples += 1
            if problem.optimal_length_um is not None and len(problem.obstacles) == 0:
                report.solvable += 1
                report.solved += path is not None
                if ratio is not None:
                    report.length_ratios.append(ratio)
        if problems:
            generating[0] = False
        return problems

    def blocked(problem: PlanningProblem) -> list[str]:
        planner = _prepared(factory, problem.world, seed)
        if planner is None:
            return []
        goal_blocked = problem.world.clearance_at(problem.goal_um) < problem.radius_um
        try:
            path = _answer(planner, problem)
        except Exception as exc:  # noqa: BLE001 -- a planner that raises is what is checked
            return [f"raised {type(exc).__name__}: {exc}"]
        if goal_blocked and path is not None:
            return [f"returned a path to a goal inside an obstacle: {np.round(path, 2).tolist()}"]
        return []

    def deterministic(problem: PlanningProblem) -> list[str]:
        first = _prepared(factory, problem.world, seed)
        second = _prepared(factory, problem.world, seed)
        if first is None or second is None:
            return []
        a, b = _answer(first, problem), _answer(second, problem)
        same = (a is None and b is None) or (a is not None and b is not None
                                             and np.array_equal(a, b))
        if not same:
            return [("two planners prepared with the same seed answered the same query "
                    f"differently: {_short(a)} and {_short(b)}")]
        return []

    if "paths" in checks:
        _run("paths", planning_problems(max_cells=max_cells, moving_obstacles=True), paths,
             examples, seed)
    if "blocked ends" in checks:
        _run("blocked ends", planning_problems(max_cells=max_cells, blocked_end=True), blocked,
             max(10, examples // 5), seed)
    if "determinism" in checks:
        _run("determinism", planning_problems(max_cells=max_cells, moving_obstacles=True),
             deterministic, max(10, examples // 5), seed)


def _check_fleet(factory: Callable[[], Any], report: CheckReport, examples: int, seed: int,
                 max_cells: int, checks: tuple[str, ...]) -> None:
    def fleet(problem: FleetProblem) -> list[str]:
        planner = _prepared(factory, problem.world, seed)
        if planner is None:
            return []
        paths = planner.plan_all(problem.starts_um, problem.goals_um, problem.obstacles)
        problems = fleet_violations(paths, problem.starts_um, problem.goals_um, problem.world,
                                    problem.obstacles)
        if not problems:
            report.examples += 1
            report.solvable += len(paths)
            report.solved += sum(p is not None for p in paths)
        return problems

    def deterministic(problem: FleetProblem) -> list[str]:
        first = _prepared(factory, problem.world, seed)
        second = _prepared(factory, problem.world, seed)
        if first is None or second is None:
            return []
        a = first.plan_all(problem.starts_um, problem.goals_um, problem.obstacles)
        b = second.plan_all(problem.starts_um, problem.goals_um, problem.obstacles)
        same = len(a) == len(b) and all(
            (p is None and q is None) or (p is not None and q is not None
                                          and np.array_equal(p.points_um, q.points_um)
                                          and np.array_equal(p.times_s, q.times_s))
            for p, q in zip(a, b, strict=False))
        return [] if same else ["two planners prepared with the same seed answered differently"]

    if "fleet" in checks:
        _run("fleet", fleet_problems(max_cells=max_cells), fleet, examples, seed)
    if "determinism" in checks:
        _run("determinism", fleet_problems(max_cells=max_cells), deterministic,
             max(10, examples // 5), seed)


def _short(path: np.ndarray | None) -> str:
    return "None" if path is None else str(np.round(path, 2).tolist())
