"""The planner-testing kit at full strength: 10,000 hypothesis examples a check.

    python bench/planner_kit.py [--examples 10000] [--planner SPEC@JSON ...]

Holds the built-in PRM* and grid A* (or the planners given) to every check of
``twin.testing.check_planner`` and prints each report and its wall time; exits 1 when a
check fails (with hypothesis's shrunk counterexample).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from twin.testing import PlannerCheckFailed, check_planner


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=10_000)
    parser.add_argument("--planner", action="append", default=None)
    args = parser.parse_args()
    failed = False
    for entry in args.planner or ["prm_star@{}", "grid_astar@{}"]:
        spec, _, options = entry.partition("@")
        started = time.perf_counter()
        try:
            report = check_planner(spec, json.loads(options or "{}"), examples=args.examples)
            print(f"{report}  [{time.perf_counter() - started:.0f} s]", flush=True)
        except PlannerCheckFailed as failure:
            failed = True
            print(f"{spec}: {failure}", flush=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
