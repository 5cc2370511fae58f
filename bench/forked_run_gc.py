"""The collector's share of runs forked from a warm process, with and without ``gc.freeze``.

    python bench/forked_run_gc.py [--runs N] [--time-limit-s S]

Imports what the sweeps' fork server imports (``twin.fork_server_preload``, which since
33dc4be freezes the server's objects before each fork), then forks N ``smoke`` runs twice:
once with each child unfreezing them first (the server's objects back in the collector's
generations, as before 33dc4be) and once with them frozen. Prints each run's wall time and the time that its
collections took (``gc.callbacks``), and the ratio of the medians.
"""

from __future__ import annotations

import argparse
import gc
import os
import tempfile
import time
from pathlib import Path

import numpy as np

import twin.fork_server_preload  # noqa: F401  -- the server's imports and compiled kernels
from scenarios import load_scenario
from twin.run import run_scenario


def _forked_run(scenario, seed: int, out: Path, time_limit_s: float, frozen: bool
                ) -> tuple[float, float]:
    """(run wall s, collector s) of one run in a forked child (the preload's fork hook has
    frozen this process's objects; ``frozen`` False unfreezes them in the child)."""
    receive, send = os.pipe()
    pid = os.fork()  # the parent runs no threads: as the fork server does
    if pid == 0:
        if not frozen:
            gc.unfreeze()
        collecting = [0.0, 0.0]

        def clock(phase: str, _info: dict) -> None:
            if phase == "start":
                collecting[1] = time.perf_counter()
            else:
                collecting[0] += time.perf_counter() - collecting[1]

        gc.callbacks.append(clock)
        start = time.perf_counter()
        run_scenario(scenario, seed, out, time_limit_s=time_limit_s)
        os.write(send, f"{time.perf_counter() - start} {collecting[0]}".encode())
        os._exit(0)
    os.close(send)
    os.waitpid(pid, 0)
    with os.fdopen(receive) as answer:
        wall_s, gc_s = (float(v) for v in answer.read().split())
    return wall_s, gc_s


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=6)
    parser.add_argument("--time-limit-s", type=float, default=30.0)
    args = parser.parse_args()
    scenario = load_scenario("smoke")
    base = Path(tempfile.mkdtemp(prefix="oemtwin-forked-gc-"))
    medians = {}
    for frozen in (False, True):
        runs = np.array([_forked_run(scenario, seed % 3, base / f"{frozen}-{seed}",
                                     args.time_limit_s, frozen) for seed in range(args.runs)])
        medians[frozen] = np.median(runs[:, 0])
        label = "frozen  " if frozen else "unfrozen"
        print(f"{label}: runs {np.round(runs[:, 0] * 1e3).astype(int).tolist()} ms, "
              f"collector {np.round(runs[:, 1] * 1e3).astype(int).tolist()} ms")
    print(f"median run, unfrozen / frozen: {medians[False] / medians[True]:.2f}x")


if __name__ == "__main__":
    main()
