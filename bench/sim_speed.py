"""Simulated seconds per wall second of one run on one core, and where the time goes.

    python bench/sim_speed.py [SCENARIO] [--seed N] [--time-limit-s T] [--perception truth|vision]

Prints the ratio (issue 11's targets: >= 50x for paper-simulation, >= 30x for
paper-on-device on the DEP twin, >= 5x with vision; the project's goal 100x) and the
wall time of each module from timing.json. To compare two commits side by side, use
bench/compare_commits.py.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

from scenarios import load_scenario
from twin.run import run_scenario


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("scenario", nargs="?", default="paper-simulation")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--time-limit-s", type=float, default=None)
    parser.add_argument("--perception", choices=("truth", "vision"), default=None)
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    if args.perception is not None:
        scenario = scenario.model_copy(update={"perception": args.perception})
    # Warm numba's on-disk cache so compile time is not counted as simulation time.
    run_scenario(load_scenario("smoke"), 0, time_limit_s=5.0)
    record = run_scenario(scenario, args.seed, time_limit_s=args.time_limit_s)
    timing = record["_timing"]
    wall = timing["run_wall_s"]
    print(f"{scenario.name} ({scenario.perception}) seed {args.seed}: {timing['sim_time_s']:.1f} simulated s in {wall:.1f} "
          f"wall s = {timing['sim_s_per_wall_s']:.1f}x real time (setup {timing['setup_wall_s']:.1f} s)")
    print(f"{'module':<16}{'calls':>10}{'wall s':>10}{'share':>8}{'us/call':>10}")
    for name, row in sorted(timing["modules"].items(), key=lambda kv: -kv[1]["wall_s"]):
        per_call = 1e6 * row["wall_s"] / row["calls"] if row["calls"] else 0.0
        print(f"{name:<16}{row['calls']:>10}{row['wall_s']:>10.2f}{row['wall_s'] / wall:>8.1%}"
              f"{per_call:>10.1f}")
    engine = wall - sum(row["wall_s"] for row in timing["modules"].values())
    print(f"{'engine+other':<16}{'':>10}{engine:>10.2f}{engine / wall:>8.1%}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
