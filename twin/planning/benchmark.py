"""Planners x maps x repeats: an OMPL benchmark log, its SQLite database, a Markdown summary.

    instances = [movingai_instance("maze-32-32-2-even-1.scen"), scenario_instance(sc, seed=0)]
    summary = run_benchmark([("prm_star", "prm_star", {})], instances, repeats=3, out_dir=out)

An experiment a map; a run of a planner is one query of one repeat (each repeat prepares
the planner afresh with seed = the repeat's index). The log follows OMPL's benchmark
log format and the database is made from it by OMPL's own reader
(``ompl.tools.readBenchmarkLog``, then ``computeViews``, as ``ompl_benchmark_statistics.py``
does), so Planner Arena loads it: tables ``experiments``, ``plannerConfigs``, ``enums``,
``runs``, ``progress``. Run properties (snake_case): ``solved``, ``time`` (query, s),
``status`` (OMPL's status enum), ``path_length`` (um), ``optimal_length`` (um, the
``.scen`` optimum), ``length_ratio``, ``query``, ``repetition``, ``prepare_time`` (s).
Times are wall-clock measurements; everything else repeats exactly.
"""

from __future__ import annotations

import contextlib
import io
import math
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from twin.mapping import LabeledMap
from twin.planning.planner import Discs, PlanningWorld, path_length_um, plan_one
from twin.planning.registry import make_planner

# OMPL's ompl::base::PlannerStatus, in order (the log's enum)
STATUS = ("Unknown status", "Invalid start", "Invalid goal", "Unrecognized goal type", "Timeout",
          "Approximate solution", "Exact solution", "Crash", "Abort", "Infeasible")
_STATUS_OF_FAILURE = {"start": 1, "goal": 2}
EXACT = STATUS.index("Exact solution")

PROPERTIES = (("solved", "BOOLEAN"), ("time", "REAL"), ("status", "ENUM"),
              ("path_length", "REAL"), ("optimal_length", "REAL"), ("length_ratio", "REAL"),
              ("query", "INTEGER"), ("repetition", "INTEGER"), ("prepare_time", "REAL"))


@dataclass(frozen=True)
class Query:
    start_um: np.ndarray
    goal_um: np.ndarray
    optimal_um: float | None


@dataclass(frozen=True)
class Instance:
    """One benchmark map with its queries."""

    name: str
    world: PlanningWorld
    queries: list[Query]
    setup: str  # what the log's setup block says about it


@dataclass(frozen=True)
class PlannerConfig:
    label: str  # the planner's name in the log (unique)
    spec: str
    options: dict[str, Any]


@dataclass
class Run:
    solved: bool
    time_s: float
    status: int
    path_length_um: float
    optimal_um: float | None
    query: int
    repetition: int
    prepare_s: float

    @property
    def length_ratio(self) -> float:
        if not self.solved or not self.optimal_um:
            return math.nan
        return self.path_length_um / self.optimal_um

    def values(self) -> list[Any]:
        return [int(self.solved), self.time_s, self.status, self.path_length_um,
                math.nan if self.optimal_um is None else self.optimal_um, self.length_ratio,
                self.query, self.repetition, self.prepare_s]


def movingai_instance(scen_path: Path, cell_um: float = 100.0, pixels_per_cell: int = 10,
                      radius_um: float = 20.0, max_queries: int | None = None) -> Instance:
    """A MovingAI ``.scen`` file and its ``.map`` (beside it) as a clearance map in um: a cell
    of ``cell_um`` at ``pixels_per_cell`` map pixels, padded by one blocked cell; queries at
    cell centres, with the file's octile optimum (in cells) times ``cell_um``."""
    from twin.testing.movingai import read_map, read_scen
    from twin.testing.strategies import cell_centre_um, clearance_of

    scen_path = Path(scen_path)
    rows = read_scen(scen_path)[:max_queries]
    if not rows:
        raise ValueError(f"{scen_path}: no queries")
    map_path = scen_path.parent / rows[0].map_name
    free = read_map(map_path)
    clearance = clearance_of(free, pixels_per_cell, cell_um)
    world = PlanningWorld(clearance, cell_um / pixels_per_cell, radius_um)
    queries = [Query(cell_centre_um(np.array(q.start_rc), cell_um),
                     cell_centre_um(np.array(q.goal_rc), cell_um), q.optimal_length * cell_um)
               for q in rows]
    setup = (f"MovingAI {map_path.name} ({free.shape[1]} x {free.shape[0]} cells), "
             f"{scen_path.name}: {len(queries)} queries; cell {cell_um} um at {pixels_per_cell} "
             f"px, OEM clearance radius {radius_um} um")
    return Instance(scen_path.stem, world, queries, setup)


def scenario_instance(name: str, obstacles: np.ndarray, resolution_um: float, radius_um: float,
                      queries: int, seed: int) -> Instance:
    """A scenario's device map with ``queries`` start-goal pairs drawn (with ``seed``) in the
    free space that an OEM of ``radius_um`` can reach (no optimum known)."""
    labeled = LabeledMap.from_obstacles(obstacles, resolution_um)
    region = labeled.free_region(radius_um)
    cells = np.argwhere(region)
    rng = np.random.default_rng(seed)
    picks = cells[rng.integers(len(cells), size=(queries, 2))]
    jitter = rng.uniform(0.0, resolution_um, (queries, 2, 2))
    xy = picks[:, :, ::-1] * resolution_um + jitter
    world = PlanningWorld(labeled.clearance_um, resolution_um, radius_um)
    rows, cols = obstacles.shape
    setup = (f"scenario {name}, seed {seed}: {cols} x {rows} px at {resolution_um} um, "
             f"OEM clearance radius {radius_um} um, {queries} queries in free space")
    return Instance(f"{name}-seed{seed}", world, [Query(a, b, None) for a, b in xy], setup)


def _one_planner(config: PlannerConfig, instance: Instance, repeats: int,
                 progress: Callable[[str], None]) -> list[Run]:
    runs = []
    for repetition in range(repeats):
        planner = make_planner(config.spec, config.options)
        started = time.perf_counter()
        planner.prepare(instance.world, np.random.default_rng(repetition))
        prepare_s = time.perf_counter() - started
        for k, query in enumerate(instance.queries):
            started = time.perf_counter()
            path = plan_one(planner, query.start_um, query.goal_um, Discs.empty())
            took_s = time.perf_counter() - started
            if path is None:
                status = _STATUS_OF_FAILURE.get(getattr(planner, "last_failure", None) or "", 0)
            else:
                status = EXACT
            runs.append(Run(path is not None, took_s, status, path_length_um(path),
                            query.optimal_um, k, repetition, prepare_s))
        progress(f"{instance.name}: {config.label} repeat {repetition + 1}/{repeats} "
                 f"({sum(r.solved for r in runs[-len(instance.queries):])}/"
                 f"{len(instance.queries)} solved)")
    return runs


def _log_value(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if math.isinf(value) else repr(value))
    return str(value)


def write_log(path: Path, instance: Instance, results: dict[str, list[Run]],
              configs: list[PlannerConfig], repeats: int, total_s: float) -> None:
    """One experiment in OMPL's benchmark log format."""
    from importlib.metadata import version

    rows, cols = instance.world.clearance_um.shape
    lines = [f"oemtwin version {version('oemtwin')}",
             f"Experiment {instance.name}",
             "4 experiment properties",
             f"map_width_um REAL = {cols * instance.world.resolution_um}",
             f"map_height_um REAL = {rows * instance.world.resolution_um}",
             f"resolution_um REAL = {instance.world.resolution_um}",
             f"radius_um REAL = {instance.world.radius_um}",
             f"Running on {platform.node() or 'unknown'}",
             f"Starting at {time.strftime('%Y-%m-%d %H:%M:%S')}",
             "<<<|", instance.setup, "|>>>",
             "<<<|", f"{platform.machine()} {platform.processor()} python {sys.version.split()[0]}",
             "|>>>",
             "0 is the random seed",
             "0 seconds per run",
             "0 MB per run",
             f"{repeats * len(instance.queries)} runs per planner",
             f"{total_s!r} seconds spent to collect the data",
             "1 enum types",
             "|".join(("status", *STATUS)),
             f"{len(configs)} planners"]
    for config in configs:
        runs = results[config.label]
        lines.append(config.label)
        settings = [f"planner = {config.spec}"] + [f"{k} = {v}" for k, v in
                                                   sorted(config.options.items())]
        lines.append(f"{len(settings)} common properties")
        lines += settings
        lines.append(f"{len(PROPERTIES)} properties for each run")
        lines += [f"{name} {kind}" for name, kind in PROPERTIES]
        lines.append(f"{len(runs)} runs")
        lines += ["".join(f"{_log_value(v)}; " for v in run.values()) for run in runs]
        lines.append(".")
    path.write_text("\n".join(lines) + "\n")


def log_to_database(logs: list[Path], database: Path) -> None:
    """OMPL's reader makes the database, then its views (as ompl_benchmark_statistics.py)."""
    from ompl.tools import computeViews, readBenchmarkLog

    database.unlink(missing_ok=True)
    with contextlib.redirect_stdout(io.StringIO()):  # it prints a line a file and planner
        readBenchmarkLog(str(database), [str(p) for p in logs], False)
        computeViews(str(database), False)


def _percentile_ms(runs: list[Run], q: float) -> float:
    return float(np.percentile([r.time_s for r in runs], q)) * 1e3


def summary_markdown(instances: list[Instance], results: dict[str, dict[str, list[Run]]],
                     configs: list[PlannerConfig], repeats: int) -> str:
    lines = [f"# Planner benchmark ({repeats} repeat{'s' if repeats > 1 else ''})", "",
             ("| map | planner | solved | query p50 ms | p95 ms | max ms | length / optimum "
             "median | max | prepare s |"),
             "|---|---|---|---|---|---|---|---|---|"]
    for instance in instances:
        for config in configs:
            runs = results[instance.name][config.label]
            solved = sum(r.solved for r in runs)
            ratios = [r.length_ratio for r in runs if not math.isnan(r.length_ratio)]
            median = f"{np.median(ratios):.3f}" if ratios else "-"
            worst = f"{max(ratios):.3f}" if ratios else "-"
            prepare = np.mean([r.prepare_s for r in runs])
            lines.append(f"| {instance.name} | {config.label} | {solved}/{len(runs)} "
                         f"({100 * solved / len(runs):.1f} %) | {_percentile_ms(runs, 50):.2f} | "
                         f"{_percentile_ms(runs, 95):.2f} | {_percentile_ms(runs, 100):.2f} | "
                         f"{median} | {worst} | {prepare:.2f} |")
    lines += ["", ("Length over the `.scen` octile optimum (no corner cutting); any-angle paths "
              "can be shorter than it. Query times are wall-clock, one core.")]
    return "\n".join(lines) + "\n"


def run_benchmark(configs: list[PlannerConfig], instances: list[Instance], repeats: int,
                  out_dir: Path, progress: Callable[[str], None] = lambda line: None) -> str:
    """Run everything; write one OMPL log a map (``<map>.log``, one experiment each),
    ``benchmark.db`` and ``summary.md`` in ``out_dir``; return the summary. A planner that
    cannot be built fails before any run."""
    for config in configs:
        make_planner(config.spec, config.options)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, list[Run]]] = {}
    logs = []
    for instance in instances:
        started = time.perf_counter()
        results[instance.name] = {c.label: _one_planner(c, instance, repeats, progress)
                                  for c in configs}
        log = out_dir / f"{instance.name}.log"
        write_log(log, instance, results[instance.name], configs, repeats,
                  time.perf_counter() - started)
        logs.append(log)
    log_to_database(logs, out_dir / "benchmark.db")
    summary = summary_markdown(instances, results, configs, repeats)
    (out_dir / "summary.md").write_text(summary)
    return summary

