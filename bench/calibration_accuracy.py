"""Calibration accuracy over rigs with randomised true parameters (issue 5's must-show bounds).

    python bench/calibration_accuracy.py [SCENARIO] [--first-seed S] [--rigs N] [--jobs J]

Each seed draws a rig from the scenario's ranges (paper-on-device: pixel size
1.5-1.8 um, camera within 5 degrees of the stage, stage scale within 2 %,
barrel distortion, projector affine plus distortion), calibrates it as
``oemtwin calibrate`` does and compares with its truth. Prints, per error,
the median and the worst over the rigs beside the issue's bound, and the wall
time of one calibration.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

# error -> bound (absolute value), as issue 5 states them
BOUNDS = {"pixel_size_error_pct": 0.2, "reprojection_rms_px": 0.2, "stage_theta_error_deg": 0.05,
          "stage_scale_error_pct": 0.1, "projector_rms_px": 0.5, "undistortion_rms_px": None,
          "projector_max_px": None}


def _one(scenario_name: str, seed: int) -> dict[str, float]:
    import cv2

    from scenarios import load_scenario
    from twin.calibration.accuracy import calibration_errors
    from twin.calibration.file import to_loop_calibration
    from twin.calibration.simulated import calibrate_simulated

    cv2.setNumThreads(1)
    started = time.perf_counter()
    content, truth = calibrate_simulated(load_scenario(scenario_name), seed)
    wall = time.perf_counter() - started
    errors = calibration_errors(to_loop_calibration(content), to_loop_calibration(truth))
    return {**errors, "reprojection_rms_px": content["quality"]["reprojection_rms_px"], "wall_s": wall}


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("scenario", nargs="?", default="paper-on-device")
    parser.add_argument("--first-seed", type=int, default=100)
    parser.add_argument("--rigs", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args()
    seeds = list(range(args.first_seed, args.first_seed + args.rigs))
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=args.jobs, mp_context=context) as pool:
        rows = list(pool.map(_one, [args.scenario] * len(seeds), seeds))
    print(f"{args.scenario}, rigs of seeds {seeds[0]}-{seeds[-1]}:")
    for name, bound in BOUNDS.items():
        values = np.abs([row[name] for row in rows])
        limit = f"bound {bound}" if bound is not None else "no bound"
        verdict = "" if bound is None else ("  ok" if values.max() <= bound else "  EXCEEDED")
        print(f"  {name:24s} median {np.median(values):.5f}  worst {values.max():.5f}  ({limit}){verdict}")
    print(f"  one calibration: {np.median([row['wall_s'] for row in rows]):.1f} s wall (median)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
