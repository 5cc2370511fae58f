"""Steps per second of the DEP physics: 10 OEMs in light traps among free debris and cells.

    python bench/physics_speed.py [--seconds S]

Prints physics steps per wall second and the simulated seconds per wall second
that this allows at the default 4 ms step.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from physics.dep import DepParameters, DepWorld, FreeBodies
from physics.device_map import DeviceMap


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    obstacles = np.zeros((400, 600), bool)
    obstacles[:20, :] = obstacles[-20:, :] = obstacles[:, :20] = obstacles[:, -20:] = True
    obstacles[150:250, 280:320] = True  # an etched bar
    device = DeviceMap(obstacles, 6.48)
    oems = np.array([[500.0 + 300 * (k % 5), 600.0 + 1000 * (k // 5)] for k in range(10)])
    free = FreeBodies(rng.uniform([300, 300], [3500, 2300], (30, 2)), rng.uniform(4, 20, 30),
                      rng.uniform(size=30) < 0.3)
    params = DepParameters()
    world = DepWorld(device, oems, np.zeros(10), 200.0, params, rng, rng.uniform(1, 1.6, 10),
                     free=free)
    steps = int(args.seconds / params.step_s)
    # One step first, untimed: it loads the compiled kernels (about a second), which a run
    # pays once at its start, not per step.
    world.show_patterns(oems, np.zeros(10), 125.0)
    world.advance_to(params.step_s)
    started = time.perf_counter()
    for k in range(2, steps + 2):
        t = k * params.step_s
        world.show_patterns(oems + [40.0 * np.sin(0.2 * t), 0.0], np.zeros(10), 125.0)
        world.advance_to(t)
    wall = time.perf_counter() - started
    print(f"DEP physics, 10 OEMs + 30 free bodies: {steps / wall:.0f} steps/s "
          f"({steps / wall * params.step_s:.1f} simulated s per wall s at a {params.step_s * 1e3:.0f} ms step)")


if __name__ == "__main__":
    main()
