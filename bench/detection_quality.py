"""Detector quality and speed on rendered frames of seeds it was not tuned on.

    python bench/detection_quality.py [SCENARIO] [--first-seed S] [--frames N]

Prints precision, recall, median and largest position (px) and orientation
(degrees) errors against the renderer's truth, and milliseconds per frame.
"""

from __future__ import annotations

import argparse
import time

import cv2

from analysis.detection import detection_scores, summarise
from hardware.simulated import SimulatedRig
from scenarios import load_scenario
from scenarios.oem_geometry import CogwheelGeometry
from twin.perception.detection import OemDetector


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="paper-on-device")
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=20)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    scenario = load_scenario(args.scenario)
    frames, wall = [], 0.0
    for seed in range(args.first_seed, args.first_seed + args.frames):
        rig = SimulatedRig(scenario, seed, clock_s=lambda: 0.0)
        # each seed's rig may draw its own pixel size: the detector is given the true one
        pixel_size_um = rig.optics.camera.pixel_size_um
        detector = OemDetector(CogwheelGeometry.from_config(scenario.oems), pixel_size_um,
                               bit_depth=scenario.optics.bit_depth)
        gate_px = scenario.oems.outer_diameter_um / 2 / pixel_size_um
        image = rig.camera.snap().image
        started = time.perf_counter()
        found = [d.as_dict() for d in detector.detect(image)]
        wall += time.perf_counter() - started
        frames.append(detection_scores(found, rig.frame_truth()["oems"], gate_px))
    s = summarise(frames)
    print(f"{args.scenario}, seeds {args.first_seed}-{args.first_seed + args.frames - 1}: "
          f"{s['oems']} OEMs, precision {s['precision']:.2f} %, recall {s['recall']:.2f} %, "
          f"position error median {s['median_position_error_px']:.2f} px (max "
          f"{s['max_position_error_px']:.2f}), orientation error median "
          f"{s['median_orientation_error_deg']:.2f} deg (max {s['max_orientation_error_deg']:.1f}), "
          f"{wall / args.frames * 1e3:.1f} ms a frame")


if __name__ == "__main__":
    main()
