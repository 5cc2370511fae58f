"""The built-in planners on MovingAI benchmarks, held to the grid oracle's optima.

    python bench/movingai_prm.py DIR [--out DIR] [--planner LABEL=SPEC@JSON ...]

Runs ``oemtwin planners bench`` on every ``.scen`` file of DIR (each with its ``.map``) for
the paper's PRM*, PRM* with grid repair and grid A* (or the planners given), 100 um cells
of 10 x 10 pixels, a 20 um clearance radius, and prints the summary and, per planner, the
issue's target: every solvable query solved within 1.10 of the octile optimum.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

from twin.planning.benchmark import PlannerConfig, movingai_instance, run_benchmark

DEFAULT = ["prm_star=prm_star@{}", 'prm_star_repaired=prm_star@{"grid_repair": true}',
           "grid_astar=grid_astar@{}"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--planner", action="append", default=None)
    args = parser.parse_args()
    scens = sorted(args.folder.glob("*.scen")) if args.folder.is_dir() else []
    if not scens:
        print(f"{args.folder}: no .scen files", file=sys.stderr)
        return 2
    configs = []
    for entry in args.planner or DEFAULT:
        label, _, rest = entry.partition("=")
        spec, _, options = rest.partition("@")
        configs.append(PlannerConfig(label, spec, json.loads(options or "{}")))
    instances = [movingai_instance(scen) for scen in scens]
    out = args.out or Path(tempfile.mkdtemp(prefix="movingai-bench-"))
    print(run_benchmark(configs, instances, 1, out), end="")
    import sqlite3

    with sqlite3.connect(out / "benchmark.db") as db:
        for config in configs:
            rows = db.execute("SELECT solved, length_ratio FROM runs JOIN plannerConfigs ON "
                              "runs.plannerid = plannerConfigs.id WHERE plannerConfigs.name = ?",
                              (config.label,)).fetchall()
            solved = sum(bool(s) for s, _ in rows)
            worst = max((r for _, r in rows if r is not None and not math.isnan(r)), default=0.0)
            met = solved == len(rows) and worst <= 1.10
            print(f"{config.label}: solved {solved}/{len(rows)}, worst length / optimum "
                  f"{worst:.3f} -> target (all, <= 1.10) {'met' if met else 'not met'}")
    print(f"(log, database and summary in {out})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
