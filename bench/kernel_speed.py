"""The kinematics kernel alone, in us a tick, on states captured from a run; against a commit.

    python bench/kernel_speed.py [--against REV] [--seconds 400] [--rounds 6]

Runs ``paper-simulation`` seed 0 for ``--seconds`` simulated s and keeps the inputs of every
50th call of ``twin.steering.kinematics_ticks`` (40 calls, about 2,500 ticks; the map is
shared, not copied). Then times the kernel on fresh copies of those inputs, best of
``--rounds``. With ``--against REV`` it also loads ``twin/steering.py`` as it is at REV
(``git show``), times both in turn on the same states (so that the machine's load falls on
both), prints the ratio, and checks that both leave every array bit for bit the same.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

REPO = Path(__file__).resolve().parent.parent
CAPTURE_EVERY, CAPTURES = 50, 40


def capture(seconds: float) -> list[tuple]:
    from scenarios import load_scenario
    from twin.modules import kinematics
    from twin.run import assemble

    calls: list[tuple] = []
    seen = [0]
    kernel = kinematics.kinematics_ticks

    def spy(count, *args):
        seen[0] += 1
        if seen[0] % CAPTURE_EVERY == 0 and count >= 50 and len(calls) < CAPTURES:
            calls.append((count, *(a if isinstance(a, np.ndarray) and a.size >= 10**6
                                   else a.copy() if isinstance(a, np.ndarray) else a
                                   for a in args)))
        return kernel(count, *args)

    kinematics.kinematics_ticks = spy
    try:
        scheduler, *_ = assemble(load_scenario("paper-simulation"), 0)
        scheduler.run(seconds)
    finally:
        kinematics.kinematics_ticks = kernel
    return calls


def fresh(calls: list[tuple]) -> list[tuple]:
    """Copies of the captured inputs (the kernel works in place); the map stays shared."""
    return [tuple(a.copy() if isinstance(a, np.ndarray) and a.size < 10**6 else a for a in call)
            for call in calls]


def timed_us_per_tick(kernel: Callable, calls: list[tuple]) -> tuple[float, list[tuple]]:
    states = fresh(calls)
    start = time.perf_counter()
    for state in states:
        kernel(*state)
    return (time.perf_counter() - start) / sum(call[0] for call in calls) * 1e6, states


def kernel_at(rev: str) -> Callable:
    source = subprocess.run(["git", "show", f"{rev}:twin/steering.py"], cwd=REPO, check=True,
                            capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="oemtwin-kernel-")) / f"steering_{rev[:12]}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.kinematics_ticks


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", help="a commit whose twin/steering.py to time beside")
    parser.add_argument("--seconds", type=float, default=400.0)
    parser.add_argument("--rounds", type=int, default=6)
    args = parser.parse_args()
    from twin.steering import kinematics_ticks

    kernels = {"this tree": kinematics_ticks}
    if args.against:
        try:
            kernels = {args.against: kernel_at(args.against), **kernels}
        except subprocess.CalledProcessError as error:
            print(f"kernel_speed: {error.stderr.strip()}", file=sys.stderr)
            return 2
    calls = capture(args.seconds)
    print(f"{len(calls)} captured calls, {sum(call[0] for call in calls)} ticks of "
          f"{calls[0][2].shape[0]} objects")
    best = {name: np.inf for name in kernels}
    results: dict[str, list[tuple]] = {}
    for name, kernel in kernels.items():  # compile (or load) outside the timing
        timed_us_per_tick(kernel, calls[:1])
    for _ in range(args.rounds):
        for name, kernel in kernels.items():
            us, results[name] = timed_us_per_tick(kernel, calls)
            best[name] = min(best[name], us)
    for name in kernels:
        print(f"{name:>12}: {best[name]:6.2f} us a tick")
    if args.against:
        same = all(np.array_equal(x, y) for a, b in zip(*results.values(), strict=True)
                   for x, y in zip(a, b, strict=True) if isinstance(x, np.ndarray))
        print(f"this tree / {args.against}: {best[args.against] / best['this tree']:.2f}x faster; "
              f"results {'bit for bit the same' if same else 'DIFFERENT'}")
        return 0 if same else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
