"""Rate of the perception cycle with vision on 2048 x 2048 frames (one core).

    python bench/perception_speed.py [--cycles N]

A whole-frame cycle: grab (the simulated camera renders the frame), detect OEMs
over the whole frame, undistort their centres onto the map, track, label the
frame, stitch it into M through the undistorting sampling grid, update the
clearance around it. A windowed cycle (every frame but one in
``vision.whole_frame_every`` while the stage stays): grab, detect in windows
around the tracked OEMs, track. Prints both, their mean at the scenario's
``whole_frame_every``, the rate against the 16 Hz target (the paper: about 8 Hz
on 24 cores), and the time of each stage.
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
    tracked = np.array([t.xy_um for t in vision.tracker.tracks])
    spent = {"grab": 0.0, "detect, whole frame": 0.0, "label": 0.0, "detect, windows": 0.0}
    for _ in range(args.cycles):
        t0 = time.perf_counter()
        frame = vision.camera.snap()
        t1 = time.perf_counter()
        _found, envelope = vision.detector.detect_with_envelope(frame.image)
        t2 = time.perf_counter()
        label_obstacles(frame.image, vision.bit_depth, vision.calibration.pixel_size_um,
                        vision.labeling)
        t3 = time.perf_counter()
        vision.detector.detect_in_windows(
            frame.image, vision.calibration.map_to_pixels(tracked, vision.calibration.axis_um(odometry)),
            envelope)
        t4 = time.perf_counter()
        spent["grab"] += t1 - t0
        spent["detect, whole frame"] += t2 - t1
        spent["label"] += t3 - t2
        spent["detect, windows"] += t4 - t3
    # The cycles as the loop runs them: a whole frame, then windowed ones.
    whole = {"observe": 0.0, "track+place": 0.0, "stitch+clearance": 0.0}
    windowed = 0.0
    for _ in range(args.cycles):
        t0 = time.perf_counter()
        observation = vision.process(vision.camera.snap(), odometry)  # whole: no tracked OEMs given
        t1 = time.perf_counter()
        vision.tracker.update(observation.xy_um, observation.theta_rad, observation.apt, 0.0)
        t2 = time.perf_counter()
        window = vision.stitch(observation)
        assert window is not None
        vision.stitcher.update_clearance(controller.state.map.clearance_um, window, 500.0)
        t3 = time.perf_counter()
        observation = vision.process(vision.camera.snap(), odometry, tracked)
        vision.tracker.update(observation.xy_um, observation.theta_rad, observation.apt, 0.0)
        t4 = time.perf_counter()
        assert not observation.whole_frame
        whole["observe"] += t1 - t0
        whole["track+place"] += t2 - t1
        whole["stitch+clearance"] += t3 - t2
        windowed += t4 - t3
    whole_s = sum(whole.values()) / args.cycles
    windowed_s = windowed / args.cycles
    every = scenario.vision.whole_frame_every
    mean_s = (whole_s + (every - 1) * windowed_s) / every
    print(f"perception cycle on 2048 x 2048 frames, one thread: whole frame {whole_s * 1e3:.1f} ms, "
          f"windows {windowed_s * 1e3:.1f} ms; one whole in {every}: {mean_s * 1e3:.1f} ms = "
          f"{1 / mean_s:.1f} Hz ({1 / mean_s / TARGET_HZ:.2f}x the {TARGET_HZ:.0f} Hz target; "
          f"every frame whole: {1 / whole_s / TARGET_HZ:.2f}x)")
    for name, seconds in {**spent, **whole}.items():
        print(f"  {name:20s} {seconds / args.cycles * 1e3:6.1f} ms")


if __name__ == "__main__":
    main()
