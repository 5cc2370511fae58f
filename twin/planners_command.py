"""``oemtwin planners``: list the planners, check one with the kit, benchmark several.

    oemtwin planners list
    oemtwin planners check PLANNER [--options JSON] [--examples N]
    oemtwin planners bench --planner P [--planner LABEL=P ...] [--options LABEL=JSON ...]
                           [--scenario NAME ...] [--scen FILE.scen ...] [--repeats R] --out DIR

``check`` exits 0 when every check passes, 1 with the shrunk counterexample otherwise.
``bench`` writes one OMPL benchmark log a map, ``benchmark.db`` (Planner Arena's format)
and ``summary.md``, and prints the summary.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

EXIT_BAD_INPUT = 2


class BadInput(ValueError):
    """A command-line value that cannot be used; one line."""


def add_parser(sub: Any) -> None:
    planners = sub.add_parser("planners", help="path planners: list, check with the kit, benchmark")
    commands = planners.add_subparsers(dest="planners_command", required=True,
                                       parser_class=type(planners))
    commands.add_parser("list", help="the planners that a scenario can name")
    check = commands.add_parser("check", help="run the planner-testing kit's checks on a planner")
    check.add_argument("planner", help="a built-in name or package.module:Class")
    check.add_argument("--options", default="{}", metavar="JSON", help="its constructor options")
    check.add_argument("--examples", type=int, default=100, help="hypothesis examples a check")
    check.add_argument("--seed", type=int, default=0)
    check.add_argument("--min-success", type=float, default=0.0, metavar="RATE",
                       help="fail below this share of solvable problems solved")
    bench = commands.add_parser("bench", help="planners x maps x repeats: OMPL benchmark log, "
                                "Planner Arena database, Markdown summary")
    bench.add_argument("--planner", action="append", required=True, metavar="[LABEL=]PLANNER",
                       help="a planner to run (repeat for more)")
    bench.add_argument("--options", action="append", default=[], metavar="LABEL=JSON",
                       help="constructor options of the planner with that label")
    bench.add_argument("--scenario", action="append", default=[], metavar="NAME",
                       help="a scenario's device map (seed --seed) with --queries random queries")
    bench.add_argument("--seed", type=int, default=0)
    bench.add_argument("--queries", type=int, default=100)
    bench.add_argument("--scen", action="append", default=[], type=Path, metavar="FILE",
                       help="a MovingAI .scen file (its .map beside it)")
    bench.add_argument("--max-queries", type=int, default=None,
                       help="the first N queries of each .scen file")
    bench.add_argument("--cell-um", type=float, default=100.0)
    bench.add_argument("--pixels-per-cell", type=int, default=10)
    bench.add_argument("--radius-um", type=float, default=20.0,
                       help="OEM clearance radius on MovingAI maps (default 20)")
    bench.add_argument("--repeats", type=int, default=1)
    bench.add_argument("--out", type=Path, required=True)


def run(args: argparse.Namespace) -> int:
    from twin.planning.registry import PlannerError

    try:
        if args.planners_command == "list":
            return _list()
        if args.planners_command == "check":
            return _check(args)
        return _bench(args)
    except (BadInput, PlannerError) as exc:
        print(f"oemtwin: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


def _json_object(text: str, what: str) -> dict[str, Any]:
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise BadInput(f"{what}: not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise BadInput(f"{what}: not a JSON object")
    return value


def _list() -> int:
    from twin.planning.registry import BUILT_IN, planner_kind, planner_names, resolve_planner

    for name in planner_names():
        cls = resolve_planner(name)
        origin = "built-in" if name in BUILT_IN else "entry point"
        doc = (cls.__doc__ or "").strip().splitlines()
        print(f"{name:14s} {planner_kind(cls)}-OEM  {origin:11s} {doc[0] if doc else ''}")
    return 0


def _check(args: argparse.Namespace) -> int:
    from twin.planning.registry import make_planner
    from twin.testing import PlannerCheckFailed, check_planner

    if args.examples < 1:
        raise BadInput(f"--examples must be at least 1 (got {args.examples})")
    options = _json_object(args.options, "--options")
    make_planner(args.planner, options)
    try:
        report = check_planner(args.planner, options, examples=args.examples, seed=args.seed,
                               min_success_rate=args.min_success)
    except PlannerCheckFailed as failure:
        print(f"oemtwin: {args.planner}: {failure}", file=sys.stderr)
        return 1
    print(report)
    return 0


def _bench(args: argparse.Namespace) -> int:
    from scenarios import load_scenario
    from twin.planning.benchmark import (
        PlannerConfig,
        movingai_instance,
        run_benchmark,
        scenario_instance,
    )
    from twin.testing.movingai import BenchmarkFileError

    for name, value in (("--repeats", args.repeats), ("--queries", args.queries),
                        ("--cell-um", args.cell_um), ("--pixels-per-cell", args.pixels_per_cell),
                        ("--radius-um", args.radius_um)):
        if value <= 0:
            raise BadInput(f"{name} must be positive (got {value})")
    if not args.scenario and not args.scen:
        raise BadInput("planners bench: name at least one map (--scenario NAME or --scen FILE)")
    configs = []
    for entry in args.planner:
        label, _, spec = entry.rpartition("=")
        configs.append(PlannerConfig(label or spec, spec, {}))
    labels = [c.label for c in configs]
    if len(set(labels)) != len(labels):
        raise BadInput(f"--planner: labels must differ (got {labels}); name them LABEL=PLANNER")
    for entry in args.options:
        label, _, text = entry.partition("=")
        if label not in labels:
            raise BadInput(f"--options {entry!r}: no planner labelled {label!r} (have {labels})")
        index = labels.index(label)
        configs[index] = PlannerConfig(label, configs[index].spec,
                                       _json_object(text, f"--options {label}"))
    instances = []
    for name in args.scenario:
        from hardware.simulated import device_map_of

        scenario = load_scenario(name)
        device = device_map_of(scenario, args.seed)
        instances.append(scenario_instance(scenario.name, device.obstacles, device.resolution_um,
                                           scenario.oems.clearance_radius_um, args.queries,
                                           args.seed))
    for path in args.scen:
        try:
            instances.append(movingai_instance(path, args.cell_um, args.pixels_per_cell,
                                               args.radius_um, args.max_queries))
        except (BenchmarkFileError, OSError, ValueError) as exc:
            raise BadInput(str(exc) if isinstance(exc, BenchmarkFileError) else
                           f"{path}: {exc}") from None
    summary = run_benchmark(configs, instances, args.repeats, args.out,
                            progress=lambda line: print(f"oemtwin: {line}", file=sys.stderr,
                                                        flush=True))
    print(summary, end="")
    return 0
