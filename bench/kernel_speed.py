"""The kinematics kernel alone, in us a tick, on states captured from a run; against a commit.

    python bench/kernel_speed.py [--against REV] [--seconds 400] [--rounds 6]

Runs ``paper-simulation`` seed 0 for ``--seconds`` simulated s and keeps the inputs of every
50th call of ``twin.steering.kinematics_ticks`` (40 calls, about 2,500 ticks; the map is
shared, not copied). Then times the kernel on fresh copies of those inputs, best of
``--rounds``. With ``--against REV`` it also loads ``twin/steering.py`` as it is at REV
(``git show``), times both in turn on the same states (so that the machine's load falls on
both), prints the ratio, and checks that both leave every array bit for bit the same (every
input that both kernels take, by name; see ``FILLERS`` for inputs that only an older one takes).
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np

REPO = Path(__file__).resolve().parent.parent
CAPTURE_EVERY, CAPTURES = 50, 40


def parameters(kernel: Callable) -> list[str]:
    return list(inspect.signature(getattr(kernel, "py_func", kernel)).parameters)


def capture(seconds: float) -> list[dict[str, Any]]:
    """Inputs of some kernel calls, by parameter name (so that a commit whose kernel takes
    other inputs can still be timed on them: see ``FILLERS``)."""
    from scenarios import load_scenario
    from twin.modules import kinematics
    from twin.run import assemble

    calls: list[dict[str, Any]] = []
    seen = [0]
    kernel = kinematics.kinematics_ticks
    names = parameters(kernel)

    def spy(*args):
        seen[0] += 1
        if seen[0] % CAPTURE_EVERY == 0 and args[0] >= 50 and len(calls) < CAPTURES:
            calls.append({name: a if isinstance(a, np.ndarray) and a.size >= 10**6
                          else a.copy() if isinstance(a, np.ndarray) else a
                          for name, a in zip(names, args, strict=True)})
        return kernel(*args)

    kinematics.kinematics_ticks = spy
    try:
        scheduler, *_ = assemble(load_scenario("paper-simulation"), 0)
        scheduler.run(seconds)
    finally:
        kinematics.kinematics_ticks = kernel
    return calls


# Inputs that a kernel of another commit takes and this tree's does not, made from a call's
# inputs: ``travelled`` (every object's path length, accumulated; removed at the commit after
# 5eea9a4, since no module read it).
FILLERS: dict[str, Callable[[dict[str, Any]], Any]] = {
    "travelled": lambda call: np.zeros(len(call["pos"])),
}


def fresh(calls: list[dict[str, Any]], kernel: Callable) -> list[tuple]:
    """Copies of the captured inputs (the kernel works in place), as ``kernel``'s arguments;
    the map stays shared."""
    def argument(call: dict[str, Any], name: str) -> Any:
        value = call[name] if name in call else FILLERS[name](call)
        return value.copy() if isinstance(value, np.ndarray) and value.size < 10**6 else value

    names = parameters(kernel)
    return [tuple(argument(call, name) for name in names) for call in calls]


def timed_us_per_tick(kernel: Callable, calls: list[dict[str, Any]]
                      ) -> tuple[float, dict[str, list[Any]]]:
    """us a tick of ``kernel`` on fresh copies of ``calls``; what it left in every input that
    this tree's kernel also takes, by name."""
    states = fresh(calls, kernel)
    start = time.perf_counter()
    for state in states:
        kernel(*state)
    elapsed_s = time.perf_counter() - start
    names = parameters(kernel)
    left = {name: [state[k] for state in states] for k, name in enumerate(names)
            if name in calls[0]}
    return elapsed_s / sum(int(call["count"]) for call in calls) * 1e6, left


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
    print(f"{len(calls)} captured calls, {sum(int(call['count']) for call in calls)} ticks of "
          f"{len(calls[0]['pos'])} objects")
    best = {name: np.inf for name in kernels}
    results: dict[str, dict[str, list[Any]]] = {}
    for name, kernel in kernels.items():  # compile (or load) outside the timing
        timed_us_per_tick(kernel, calls[:1])
    for _ in range(args.rounds):
        for name, kernel in kernels.items():
            us, results[name] = timed_us_per_tick(kernel, calls)
            best[name] = min(best[name], us)
    for name in kernels:
        print(f"{name:>12}: {best[name]:6.2f} us a tick")
    if args.against:
        ours, theirs = results["this tree"], results[args.against]
        same = all(np.array_equal(x, y) for name in ours.keys() & theirs.keys()
                   for x, y in zip(ours[name], theirs[name], strict=True)
                   if isinstance(x, np.ndarray))
        print(f"this tree / {args.against}: {best[args.against] / best['this tree']:.2f}x faster; "
              f"results {'bit for bit the same' if same else 'DIFFERENT'}")
        return 0 if same else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
