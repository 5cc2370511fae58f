"""Detector quality and speed on rendered frames of seeds it was not tuned on.

    python bench/detection_quality.py [SCENARIO] [--first-seed S] [--frames N]
        [--pixel-size true|nominal|search]

Prints precision, recall, median and largest position (px) and orientation
(degrees) errors against the renderer's truth, and milliseconds per frame. The detector is
given each drawn rig's true pixel size (``true``, the default), the scenario's nominal one
(``nominal``: an uncalibrated rig), or searches for it around the nominal one (``search``:
what ``oemtwin detect`` does without a calibration; also prints the estimate's error).
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from analysis.detection import detection_scores, summarise
from hardware.simulated import SimulatedRig
from scenarios import load_scenario
from scenarios.oem_geometry import CogwheelGeometry
from scenarios.schema import central
from twin.perception.detection import OemDetector
from twin.perception.scale_search import detect_at_unknown_scale


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default="paper-on-device")
    parser.add_argument("--first-seed", type=int, default=1000)
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--pixel-size", choices=("true", "nominal", "search"), default="true")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    scenario = load_scenario(args.scenario)
    geometry = CogwheelGeometry.from_config(scenario.oems)
    nominal_um = central(scenario.optics.pixel_size_um)
    frames, wall, scale_errors = [], 0.0, []
    for seed in range(args.first_seed, args.first_seed + args.frames):
        rig = SimulatedRig(scenario, seed, clock_s=lambda: 0.0)
        # each seed's rig may draw its own pixel size
        true_um = rig.optics.camera.pixel_size_um
        gate_px = scenario.oems.outer_diameter_um / 2 / true_um
        image = rig.camera.snap().image
        started = time.perf_counter()
        if args.pixel_size == "search":
            search = detect_at_unknown_scale(image, geometry, nominal_um,
                                             bit_depth=scenario.optics.bit_depth)
            detections = search.detections
            scale_errors.append(100 * abs(search.pixel_size_um / true_um - 1))
        else:
            detector = OemDetector(geometry, true_um if args.pixel_size == "true" else nominal_um,
                                   bit_depth=scenario.optics.bit_depth)
            detections = detector.detect(image)
        wall += time.perf_counter() - started
        frames.append(detection_scores([d.as_dict() for d in detections],
                                       rig.frame_truth()["oems"], gate_px))
    s = summarise(frames)
    if scale_errors:
        print(f"pixel size found within {np.median(scale_errors):.2f} % of the true one "
              f"(median; worst {max(scale_errors):.2f} %), searched around {nominal_um} um")
    print(f"{args.scenario}, seeds {args.first_seed}-{args.first_seed + args.frames - 1}, "
          f"pixel size {args.pixel_size}: "
          f"{s['oems']} OEMs, precision {s['precision']:.2f} %, recall {s['recall']:.2f} %, "
          f"position error median {s['median_position_error_px']:.2f} px (max "
          f"{s['max_position_error_px']:.2f}), orientation error median "
          f"{s['median_orientation_error_deg']:.2f} deg (max {s['max_orientation_error_deg']:.1f}), "
          f"{wall / args.frames * 1e3:.1f} ms a frame")


if __name__ == "__main__":
    main()
