"""The stateful loop test (twin/testing/loop_machine.py) with a longer profile than CI's.

    python bench/loop_stateful.py [--examples 200] [--steps 30] [--scenario smoke]
                                  [--planner NAME] [--drawn]

Prints the wall time; a broken promise raises with hypothesis's shrunk program.
"""

from __future__ import annotations

import argparse
import sys
import time

from hypothesis import HealthCheck, settings
from hypothesis.stateful import run_state_machine_as_test

from twin.testing.loop_machine import loop_machine


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=200)
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--scenario", default="smoke")
    parser.add_argument("--planner", default=None)
    parser.add_argument("--drawn", action="store_true",
                        help="draw small scenarios and seeds instead of --scenario")
    args = parser.parse_args()
    started = time.perf_counter()
    scenario, seed = (None, None) if args.drawn else (args.scenario, 0)
    run_state_machine_as_test(loop_machine(scenario, args.planner, seed), settings=settings(
        max_examples=args.examples, stateful_step_count=args.steps, deadline=None,
        database=None, suppress_health_check=list(HealthCheck)))
    where = "drawn small scenarios" if args.drawn else args.scenario
    print(f"{args.examples} programs of up to {args.steps} steps on {where} "
          f"({args.planner or 'its planner'}): every promise kept "
          f"[{time.perf_counter() - started:.0f} s]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
