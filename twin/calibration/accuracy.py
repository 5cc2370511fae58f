"""How far a calibration is from the rig's truth (III-C), for the twin's records and benches.

Both sides are :class:`LoopCalibration` (the truth read from ``rig_truth.json``
content). Errors: pixel size and stage scale in percent, stage theta in
degrees, the distortion model as the RMS distance between the two
undistortions of a pixel grid over the sensor, and the projector mapping as
the RMS distance (camera px) between the two DMD-to-camera mappings over a
grid of the whole DMD.
"""

from __future__ import annotations

import numpy as np

from twin.calibration.loop import LoopCalibration


def calibration_errors(measured: LoopCalibration, truth: LoopCalibration) -> dict[str, float]:
    w, h = truth.sensor_px
    uu, vv = np.meshgrid(np.linspace(0, w - 1, 33), np.linspace(0, h - 1, 33))
    pixels = np.column_stack([uu.ravel(), vv.ravel()])
    undistortion = measured.undistort_px(pixels) - truth.undistort_px(pixels)
    dw, dh = truth.projector.resolution_px
    du, dv = np.meshgrid(np.linspace(0, dw - 1, 33), np.linspace(0, dh - 1, 19))
    dmd = np.column_stack([du.ravel(), dv.ravel()])
    # only where the camera sees the projected light
    true_px = truth.projector.dmd_to_camera_px(dmd)
    seen = (true_px[:, 0] >= 0) & (true_px[:, 0] <= w - 1) & (true_px[:, 1] >= 0) & (true_px[:, 1] <= h - 1)
    mapping = measured.projector.dmd_to_camera_px(dmd[seen]) - true_px[seen]
    theta = np.degrees(np.angle(np.exp(1j * (measured.stage_theta_rad - truth.stage_theta_rad))))
    return {
        "pixel_size_error_pct": 100.0 * (measured.pixel_size_um / truth.pixel_size_um - 1.0),
        "undistortion_rms_px": float(np.sqrt(np.mean(np.sum(undistortion**2, axis=1)))),
        "stage_scale_error_pct": 100.0 * (measured.stage_scale / truth.stage_scale - 1.0),
        "stage_theta_error_deg": float(theta),
        "projector_rms_px": float(np.sqrt(np.mean(np.sum(mapping**2, axis=1)))),
        "projector_max_px": float(np.hypot(*mapping.T).max()),
    }
