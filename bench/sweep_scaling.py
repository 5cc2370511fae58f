"""Runs per wall-clock hour of a sweep with 1 and with 2 workers, on local processes and on a
Dask LocalCluster, and the ratio (2 workers / 1 worker; 2.0 is perfect on 2 cores).

    python bench/sweep_scaling.py [--scenario paper-simulation] [--repeats 6]
        [--time-limit-s 200] [--executors local,dask]

Each sweep starts from an empty directory; the wall time includes every run's process start
and set-up (what a user waits for).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _sweep_wall_s(scenario: str, repeats: int, limit_s: float, executor: list[str]) -> float:
    with tempfile.TemporaryDirectory(prefix="oemtwin-scaling-") as root:
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "twin.cli", "sweep", scenario, "--repeats",
                        str(repeats), "--set", f"time_limit_s={limit_s}", "--out",
                        str(Path(root) / "sweep"), "--quiet", *executor],
                       check=True, stdout=subprocess.DEVNULL)
        return time.perf_counter() - started


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-simulation")
    parser.add_argument("--repeats", type=int, default=6)
    parser.add_argument("--time-limit-s", type=float, default=200.0)
    parser.add_argument("--executors", default="local,dask")
    args = parser.parse_args()
    print(f"{args.scenario}, {args.repeats} runs of {args.time_limit_s:g} simulated s")
    for name in args.executors.split(","):
        rates = []
        for workers in (1, 2):
            executor = ["--jobs", str(workers)] if name == "local" else ["--dask", f"local:{workers}"]
            wall_s = _sweep_wall_s(args.scenario, args.repeats, args.time_limit_s, executor)
            rates.append(args.repeats / wall_s * 3600)
            print(f"{name:>5}, {workers} worker{'s' if workers > 1 else ' '}: {wall_s:6.1f} s, "
                  f"{rates[-1]:7.0f} runs per hour", flush=True)
        print(f"{name:>5}: 2 workers / 1 worker = {rates[1] / rates[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
