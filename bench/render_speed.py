"""Frames per second of the synthetic brightfield camera (2048 x 2048, one core).

    python bench/render_speed.py [--frames N]

Prints frames per second with the device background cached (the stage still,
the common case) and with a stage move before every frame, and the ratio to
the 50 Hz target.
"""

from __future__ import annotations

import argparse
import time

import cv2

from hardware.simulated import SimulatedRig
from scenarios import load_scenario

TARGET_HZ = 50.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=100)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    rig = SimulatedRig(load_scenario("paper-on-device"), 0, clock_s=lambda: 0.0)
    camera = rig.camera
    camera.snap()  # builds the renderer (undistortion grid, texture, noise bank)
    renderer, scene, axis = camera._renderer, camera.scene(), rig.optics.axis_um()
    assert renderer is not None
    started = time.perf_counter()
    for _ in range(args.frames):
        renderer.render(axis, scene)
    still_hz = args.frames / (time.perf_counter() - started)
    moves = max(args.frames // 5, 1)
    started = time.perf_counter()
    for k in range(moves):
        renderer.render(axis + [(k % 2) * 50.0 + 1.0, 0.0], scene)
    moving_hz = moves / (time.perf_counter() - started)
    h, w = camera.get_shape_px()
    print(f"renderer {w}x{h}, one thread: {still_hz:.1f} frames/s with the stage still "
          f"({still_hz / TARGET_HZ:.2f}x the {TARGET_HZ:.0f} Hz target), "
          f"{moving_hz:.1f} frames/s with a stage move before each frame")


if __name__ == "__main__":
    main()
