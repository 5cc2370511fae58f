"""The calibration procedure (III-C) on any rig: camera, then stage, then projector.

    content = calibrate_rig(rig_devices, scenario, place_sample, wait_s, progress)

``place_sample("target" | "device")`` puts the dot-grid target or the device
under the objective (the simulated rig swaps them; on a real rig the operator
does, prompted); ``wait_s(seconds)`` lets time pass. The field is off
throughout and the calibration filter is in only for the projector. The
result is the content of a calibration file (:mod:`twin.calibration.file`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from hardware.interfaces import CalibrationFilter, Camera, FieldGenerator, Projector, XYStage
from scenarios.rig import RigParameters
from scenarios.schema import Scenario
from twin.calibration.camera import CalibrationError, CameraCalibration, calibrate_camera
from twin.calibration.file import SCHEMA
from twin.calibration.projector import ProjectorMapping, measure_spots
from twin.calibration.stage import fit_stage_transform, frame_shift_px, undistortion_maps

_STAGE_SEARCH_PX = 40  # around the nominal prediction: 2 % scale and 5 degrees at 400 um
_MIN_ZNCC_PEAK = 0.5


@dataclass(frozen=True)
class RigDevices:
    camera: Camera
    stage: XYStage
    projector: Projector
    field: FieldGenerator
    calibration_filter: CalibrationFilter


def _settle(stage: XYStage, duration_s: float, wait_s: Callable[[float], None]) -> None:
    wait_s(max(duration_s, 0.0))
    for _ in range(10000):
        if not stage.is_busy():
            return
        wait_s(0.01)
    raise CalibrationError("the stage did not finish its move")


def _camera(devices: RigDevices, scenario: Scenario) -> CameraCalibration:
    t = scenario.calibration_target
    nominal = RigParameters.central(scenario).pixel_size_um
    return calibrate_camera(devices.camera.snap().image, t.pitch_um, t.dot_diameter_um, nominal)


def _stage(devices: RigDevices, camera: CameraCalibration, sensor_px: tuple[int, int],
           centre_um: np.ndarray, wait_s: Callable[[float], None]) -> dict[str, float]:
    """s and theta from frames after known translations (III-C2), ZNCC on undistorted frames."""
    map_x, map_y = undistortion_maps(camera.camera_matrix, camera.dist_coeffs, sensor_px)
    x0, y0, x1, y1 = devices.stage.get_limits_um()
    reach = 0.12 * min(sensor_px) * camera.pixel_size_um

    def frame_at(position: np.ndarray) -> np.ndarray:
        _settle(devices.stage, devices.stage.set_position_um(float(position[0]), float(position[1])), wait_s)
        image = cv2.remap(devices.camera.snap().image.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR)
        # flat-field: the fixed vignetting would pull every shift toward zero
        return image - cv2.GaussianBlur(image, (0, 0), 40.0)

    centre = np.clip(centre_um, [x0 + reach, y0 + reach], [x1 - reach, y1 - reach]) \
        if x1 - x0 > 2 * reach and y1 - y0 > 2 * reach else np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    reference = frame_at(centre)
    diagonal = reach / np.sqrt(2)
    moves = [(reach, 0.0), (0.0, reach), (-reach, 0.0), (0.0, -reach), (diagonal, diagonal),
             (-diagonal, diagonal), (diagonal, -diagonal), (-diagonal, -diagonal)]
    stage_um, image_um, peaks = [], [], []
    for move in moves:
        goal = centre + move
        if not (x0 <= goal[0] <= x1 and y0 <= goal[1] <= y1):
            continue
        moved = frame_at(goal)
        # content moves against the field of view: a stage move t shows as a shift -A t / S_p
        dx, dy, peak = frame_shift_px(reference, moved, -np.asarray(move) / camera.pixel_size_um,
                                      _STAGE_SEARCH_PX)
        peaks.append(peak)
        stage_um.append(move)
        image_um.append((-dx * camera.pixel_size_um, -dy * camera.pixel_size_um))
    _settle(devices.stage, devices.stage.set_position_um(float(centre[0]), float(centre[1])), wait_s)
    if peaks and min(peaks) < _MIN_ZNCC_PEAK:
        raise CalibrationError(f"the stage calibration frames match poorly (ZNCC peak {min(peaks):.2f}): "
                               "too little texture in view, or the scene moved")
    try:
        scale, theta, rms = fit_stage_transform(np.array(stage_um), np.array(image_um))
    except ValueError as exc:
        raise CalibrationError(f"stage calibration: {exc}") from None
    return {"stage_scale": scale, "stage_theta_rad": theta, "stage_residual_rms_um": rms,
            "stage_moves": len(stage_um), "stage_min_zncc_peak": float(min(peaks))}


def _projector(devices: RigDevices, scenario: Scenario, camera: CameraCalibration,
               sensor_px: tuple[int, int]) -> tuple[dict[str, Any], ProjectorMapping]:
    """DMD spots seen in undistorted frames (III-C3); the nominal mapping tells them apart."""
    nominal = RigParameters.central(scenario).projector
    principal = camera.camera_matrix[:2, 2]
    resolution = devices.projector.get_resolution_px()

    def undistort(px: np.ndarray) -> np.ndarray:
        return cv2.undistortPoints(px.reshape(-1, 1, 2), camera.camera_matrix, camera.dist_coeffs,
                                   P=camera.camera_matrix).reshape(-1, 2)

    dmd, camera_px = measure_spots(
        devices.projector.show_image, lambda: devices.camera.snap().image, undistort,
        lambda uv: nominal.dmd_to_camera_um(uv) / camera.pixel_size_um + principal, resolution)
    mapping = ProjectorMapping.fit(resolution, dmd, camera_px)
    samples = {"resolution_px": list(resolution), "dmd_px": np.round(dmd, 4).tolist(),
               "camera_px": np.round(camera_px, 4).tolist()}
    return samples, mapping


def calibrate_rig(devices: RigDevices, scenario: Scenario, place_sample: Callable[[str], None],
                  wait_s: Callable[[float], None],
                  progress: Callable[[str], None] = lambda _message: None) -> dict[str, Any]:
    """Measure camera, stage and projector; the content of a calibration file.

    Raises CalibrationError (one line) when a step cannot measure what it needs.
    """
    devices.field.set_output(False)
    devices.calibration_filter.set_in(False)
    height, width = devices.camera.get_shape_px()
    sensor = (width, height)
    x0, y0, x1, y1 = devices.stage.get_limits_um()
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    _settle(devices.stage, devices.stage.set_position_um(float(centre[0]), float(centre[1])), wait_s)
    place_sample("target")
    camera = _camera(devices, scenario)
    progress(f"camera: {camera.dots} dots, pixel size {camera.pixel_size_um:.5f} um, "
             f"reprojection RMS {camera.reprojection_rms_px:.3f} px")
    place_sample("device")
    stage = _stage(devices, camera, sensor, centre, wait_s)
    progress(f"stage: s {stage['stage_scale']:.5f}, theta {np.degrees(stage['stage_theta_rad']):.4f} deg "
             f"over {stage['stage_moves']} moves")
    devices.calibration_filter.set_in(True)
    try:
        samples, mapping = _projector(devices, scenario, camera, sensor)
    finally:
        devices.calibration_filter.set_in(False)
    progress(f"projector: {len(samples['dmd_px'])} spots, fit RMS {mapping.fit_rms_px:.3f} px")
    return {
        "schema": SCHEMA,
        "kind": "measured",
        "sensor_px": [width, height],
        "pixel_size_um": camera.pixel_size_um,
        "camera_matrix": camera.camera_matrix.tolist(),
        "dist_coeffs": camera.dist_coeffs.tolist(),
        "stage_scale": stage["stage_scale"],
        "stage_theta_rad": stage["stage_theta_rad"],
        "projector": samples,
        "quality": {"camera_dots": camera.dots, "reprojection_rms_px": camera.reprojection_rms_px,
                    "target_rotation_rad": camera.target_rotation_rad,
                    "stage_residual_rms_um": stage["stage_residual_rms_um"],
                    "stage_moves": stage["stage_moves"],
                    "stage_min_zncc_peak": stage["stage_min_zncc_peak"],
                    "projector_spots": len(samples["dmd_px"]),
                    "projector_fit_rms_px": mapping.fit_rms_px},
    }
