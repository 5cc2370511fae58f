"""Wall-clock operation on the twin: each module's achieved rate and lag.

    python bench/realtime_lag.py [--scenario paper-on-device] [--perception vision]
                                 [--seconds 60] [--fifo]

Runs the scenario with ``--realtime`` for the given wall seconds (after set-up:
rig, calibration, renderer) and prints, for every module, the achieved rate
against its configured rate and the p50 / p99 / max lag of its starts, then the
targets of issue 10 for kinematics (>= 490 Hz, p99 < 2 ms, max < 10 ms),
perception (>= 8 Hz) and path-finding (2 Hz). ``--fifo`` runs the control
thread at real-time priority (SCHED_FIFO, as ``oemtwin run --fifo``); it says
so when it lacks the privilege. The interlock's lag and frame-gap bounds are
lifted here (a trip would end the measurement early); it says when a run
tripped anyway.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

from scenarios import load_scenario
from twin.run import run_scenario


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-on-device")
    parser.add_argument("--perception", choices=("truth", "vision"), default="vision")
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--fifo", action="store_true", help="SCHED_FIFO real-time priority")
    parser.add_argument("--out", type=Path, default=None, help="keep the run's record here")
    args = parser.parse_args()
    scenario = load_scenario(args.scenario)
    scenario = scenario.model_copy(update={
        "perception": args.perception,
        "realtime": scenario.realtime.model_copy(update={"max_lag_periods": 1e6,
                                                         "frame_gap_periods": 1e6}),
    })
    with tempfile.TemporaryDirectory() as scratch:
        record = run_scenario(scenario, args.seed, args.out or Path(scratch) / "run", realtime=True,
                              time_limit_s=args.seconds, fifo=args.fifo)
    timing = record["_timing"]
    rates = {name: getattr(scenario.modules, name).rate_hz
             for name in ("kinematics", "perception", "task", "pathfinding", "stage_planning")}
    print(f"{scenario.name}, perception {args.perception}, {timing['run_wall_s']:.1f} wall s "
          f"(set-up {timing['setup_wall_s']:.1f} s), {os.cpu_count()} cores, control thread at "
          f"{timing['control_thread_priority']} priority")
    print(f"{'module':16s} {'rate Hz':>8s} {'of':>6s} {'p50 lag ms':>11s} {'p99 lag ms':>11s} "
          f"{'max lag ms':>11s} {'p50 compute ms':>15s} {'p99 compute ms':>15s} {'missed':>7s}")
    for name, t in timing["modules"].items():
        configured = rates.get(name)
        print(f"{name:16s} {t['achieved_rate_hz']:8.2f} {configured or float('nan'):6.1f} "
              f"{t['p50_lag_s'] * 1e3:11.3f} {t['p99_lag_s'] * 1e3:11.3f} {t['max_lag_s'] * 1e3:11.3f} "
              f"{t['p50_compute_s'] * 1e3:15.3f} {t['p99_compute_s'] * 1e3:15.3f} "
              f"{t['missed_starts']:7d}")
    k = timing["modules"]["kinematics"]
    p = timing["modules"]["perception"]
    f = timing["modules"]["pathfinding"]
    print(f"kinematics: {k['achieved_rate_hz']:.1f} Hz (target >= 490: "
          f"{k['achieved_rate_hz'] / 490:.3f}x), p99 lag {k['p99_lag_s'] * 1e3:.2f} ms (target < 2: "
          f"{2e-3 / max(k['p99_lag_s'], 1e-9):.2f}x), max {k['max_lag_s'] * 1e3:.2f} ms (target < 10; "
          f"at {k['max_lag_at_s']:.3f} s)")
    print(f"perception: {p['achieved_rate_hz']:.2f} Hz (target >= 8: {p['achieved_rate_hz'] / 8:.3f}x); "
          f"path-finding: {f['achieved_rate_hz']:.2f} Hz (target 2)")
    if "aborted" in record:
        print(f"the run was aborted: {record['aborted']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
