"""Track-guided re-detection against debris on an OEM's rim, on frames of unseen seeds.

    python bench/redetection.py [--first-seed S] [--frames N]

For each OEM of each rendered ``paper-on-device`` frame in turn, a dark bar of debris (as
the fault ``debris_on_oem`` draws it: three OEM radii long, as dark as the OEM's body)
is laid against its rim; prints how many of those OEMs the full-frame detector still finds,
and how many ``OemDetector.search_near`` finds within 2 px from a prediction 10 px off,
with its mean time per search.
"""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from hardware.simulated import SimulatedRig
from scenarios import load_scenario
from scenarios.oem_geometry import CogwheelGeometry
from twin.perception.detection import OemDetector


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--first-seed", type=int, default=7100)
    parser.add_argument("--frames", type=int, default=5)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    scenario = load_scenario("paper-on-device")
    geometry = CogwheelGeometry.from_config(scenario.oems)
    oems = kept = found = 0
    search_s = 0.0
    for seed in range(args.first_seed, args.first_seed + args.frames):
        rig = SimulatedRig(scenario, seed, clock_s=lambda: 0.0)
        image = rig.camera.snap().image
        pixel_um = rig.optics.camera.pixel_size_um
        radius = scenario.oems.outer_diameter_um / 2 / pixel_um
        detector = OemDetector(geometry, pixel_um, bit_depth=scenario.optics.bit_depth)
        for oem in rig.frame_truth()["oems"]:
            x, y = oem["x_px"], oem["y_px"]
            frame = image.copy()
            patch = frame[int(y - radius):int(y + radius), int(x - radius):int(x + radius)]
            frame[int(y - 1.5 * radius):int(y + 1.5 * radius),
                  int(x + 0.98 * radius):int(x + 3 * radius)] = np.percentile(patch, 10)
            detections = detector.detect(frame)
            oems += 1
            if any(np.hypot(d.x_px - x, d.y_px - y) < radius / 2 for d in detections):
                kept += 1
                continue
            others = np.array([[d.x_px, d.y_px] for d in detections])
            started = time.perf_counter()
            near = detector.search_near(frame, x + 10, y, 2 * radius, others)
            search_s += time.perf_counter() - started
            found += near is not None and np.hypot(near.x_px - x, near.y_px - y) <= 2
    lost = oems - kept
    print(f"seeds {args.first_seed}-{args.first_seed + args.frames - 1}: {oems} OEMs with debris "
          f"on the rim; the detector keeps {kept}, loses {lost}; search_near finds {found} of "
          f"the {lost} within 2 px ({1e3 * search_s / max(lost, 1):.1f} ms a search)")


if __name__ == "__main__":
    main()
