"""Rate of one perception cycle with vision on 2048 x 2048 frames (one core).

    python bench/perception_speed.py [--cycles N]

A cycle: grab (the simulated camera renders the frame), detect OEMs, undistort
their centres onto the map, track, label the frame, stitch it into M through
the undistorting sampling grid, update the clearance around it. Prints the
cycle rate against the 16 Hz target (the paper: about 8 Hz on 24 cores) and
the time of each stage.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np

from scenarios import load_scenario
from twin.perception.labeling import label_obstacles
from twin.run import assemble

TARGET_HZ = 16.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=40)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    scenario = load_scenario("paper-on-device").model_copy(update={"perception": "vision"})
    scheduler, rig, controller, _, _ = assemble(scenario, 0)
    assert rig is not None
    scheduler.run(20.0)  # past the survey: M built, OEMs tracked
    vision = controller.vision
    assert vision is not None
    odometry = np.asarray(rig.stage.get_position_um(), float)
    spent = {"grab": 0.0, "detect": 0.0, "label": 0.0, "track+place": 0.0, "stitch+clearance": 0.0}
    started = time.perf_counter()
    for _ in range(args.cycles):
        t0 = time.perf_counter()
        frame = vision.camera.snap()
        t1 = time.perf_counter()
        detections = vision.detector.detect(frame.image)
        t2 = time.perf_counter()
        label_obstacles(frame.image, vision.bit_depth, vision.calibration.pixel_size_um,
                        vision.labeling)
        t3 = time.perf_counter()
        spent["grab"] += t1 - t0
        spent["detect"] += t2 - t1
        spent["label"] += t3 - t2
    # The whole cycle as the loop runs it (grab, detect and label again inside observe).
    cycle_started = time.perf_counter()
    for _ in range(args.cycles):
        t0 = time.perf_counter()
        observation = vision.observe(odometry)
        t1 = time.perf_counter()
        vision.tracker.update(observation.xy_um, observation.theta_rad, observation.apt, 0.0)
        t2 = time.perf_counter()
        window = vision.stitch(observation)
        vision.stitcher.update_clearance(controller.state.map.clearance_um, window, 500.0)
        t3 = time.perf_counter()
        spent["track+place"] += t2 - t1
        spent["stitch+clearance"] += t3 - t2
    cycle_s = (time.perf_counter() - cycle_started) / args.cycles
    del started, detections
    hz = 1.0 / cycle_s
    print(f"perception cycle on 2048 x 2048 frames, one thread: {cycle_s * 1e3:.1f} ms = {hz:.1f} Hz "
          f"({hz / TARGET_HZ:.2f}x the {TARGET_HZ:.0f} Hz target)")
    for name, seconds in spent.items():
        print(f"  {name:18s} {seconds / args.cycles * 1e3:6.1f} ms")


if __name__ == "__main__":
    main()
