"""The built-in PRM* path finder on MovingAI benchmarks, held to the grid oracle.

    python bench/movingai_prm.py DIR [--cell-um 100] [--radius-um 20] [--milestones 3000]
                                     [--pixels-per-cell 10]

Each map cell becomes ``cell_um`` square of ``pixels_per_cell``^2 map pixels (blocked outside
the map); every query of each
``.scen`` file is planned from cell centre to cell centre with no moving obstacles.
Prints per scenario file the share of queries solved and the path length over the
``.scen`` optimum (any-angle paths may come out below 1), and the same over all.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from twin.mapping import LabeledMap
from twin.planning.pathfinding import PRMStarPlanner
from twin.planning.planner import Discs, PlanningWorld
from twin.testing.movingai import read_map, read_scen


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", type=Path)
    parser.add_argument("--cell-um", type=float, default=100.0)
    parser.add_argument("--radius-um", type=float, default=20.0)
    parser.add_argument("--milestones", type=int, default=3000)
    parser.add_argument("--pixels-per-cell", type=int, default=10,
                        help="map pixels a cell (the finder checks clearance at the map's resolution)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if not args.folder.is_dir():
        print(f"{args.folder}: not a folder", file=sys.stderr)
        return 2
    solved_all, queries_all, ratios_all = 0, 0, []
    for scen in sorted(args.folder.glob("*.scen")):
        queries = read_scen(scen)
        free = read_map(args.folder / queries[0].map_name)
        started = time.perf_counter()
        k = args.pixels_per_cell
        pixels = np.kron(np.pad(free, 1, constant_values=False), np.ones((k, k), bool))
        resolution_um = args.cell_um / k
        labeled = LabeledMap.from_obstacles(~pixels, resolution_um)
        finder = PRMStarPlanner(args.milestones, 8)
        finder.prepare(PlanningWorld(labeled.clearance_um, resolution_um, args.radius_um),
                       np.random.default_rng(args.seed))
        built_s = time.perf_counter() - started
        ratios, solved = [], 0
        started = time.perf_counter()
        for q in queries:
            # the padding shifts every cell by one
            start = (np.array(q.start_xy, float) + 1.5) * args.cell_um
            goal = (np.array(q.goal_xy, float) + 1.5) * args.cell_um
            path = finder.plan(start, goal, Discs.empty())
            if path is None:
                continue
            solved += 1
            length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) / args.cell_um
            if q.optimal_length > 0:
                ratios.append(length / q.optimal_length)
        query_ms = (time.perf_counter() - started) / max(len(queries), 1) * 1e3
        solved_all += solved
        queries_all += len(queries)
        ratios_all += ratios
        worst = max(ratios) if ratios else float("nan")
        print(f"{scen.name:40s} solved {solved:4d}/{len(queries):4d}  length/optimum median "
              f"{np.median(ratios):.3f} max {worst:.3f}  roadmap {built_s:.1f} s, {query_ms:.1f} ms a query")
    print(f"all: solved {solved_all}/{queries_all}; length/optimum max {max(ratios_all):.3f} "
          "(target: every solvable query, within 1.10)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
