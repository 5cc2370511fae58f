"""The calibration that the control loop uses (III-C): camera, stage and their relation to the map.

Frames: camera pixels as observed (distorted), undistorted pixels, stage
odometry (um) and the map (um, "the camera reference frame" of III-D: its
axes are the camera's at zero rotation, its origin where the odometry's is).
The optical axis sits at ``stage_to_map @ odometry`` on the map; an
undistorted pixel ``uv`` shows the map point
``axis + R(camera_rotation) (uv - principal) * pixel_size``.

``LoopCalibration.nominal`` takes the values that the scenario states for
its rig. Measured calibrations (``oemtwin calibrate``, issue 5) replace them.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scenarios.schema import Scenario


def _rotation(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class LoopCalibration:
    camera_matrix: np.ndarray  # 3 x 3
    dist_coeffs: np.ndarray  # OpenCV order (k1, k2, p1, p2, k3)
    pixel_size_um: float
    camera_rotation_rad: float
    stage_scale: float
    stage_theta_rad: float
    sensor_px: tuple[int, int]  # (width, height)

    @staticmethod
    def nominal(scenario: Scenario) -> LoopCalibration:
        o, st = scenario.optics, scenario.stage
        f = float(o.sensor_width_px)
        cx, cy = (o.sensor_width_px - 1) / 2.0, (o.sensor_height_px - 1) / 2.0
        return LoopCalibration(
            camera_matrix=np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]),
            dist_coeffs=np.array([o.distortion_k1, o.distortion_k2, o.distortion_p1,
                                  o.distortion_p2, 0.0]),
            pixel_size_um=o.pixel_size_um, camera_rotation_rad=o.camera_rotation_rad,
            stage_scale=st.odometry_scale, stage_theta_rad=st.odometry_rotation_rad,
            sensor_px=(o.sensor_width_px, o.sensor_height_px))

    @property
    def principal_px(self) -> np.ndarray:
        return self.camera_matrix[:2, 2].copy()

    def axis_um(self, odometry_um: np.ndarray) -> np.ndarray:
        """Where the optical axis lies on the map for a stage odometry reading."""
        return self.stage_scale * _rotation(self.stage_theta_rad) @ np.asarray(odometry_um, float)

    def undistort_px(self, uv_px: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv_px, float).reshape(-1, 1, 2)
        if len(uv) == 0:
            return np.zeros((0, 2))
        return cv2.undistortPoints(uv, self.camera_matrix, self.dist_coeffs,
                                   P=self.camera_matrix).reshape(-1, 2)

    def pixels_to_map_um(self, uv_px: np.ndarray, axis_um: np.ndarray) -> np.ndarray:
        """Observed pixels (n, 2) to map points (n, 2)."""
        rel = (self.undistort_px(uv_px) - self.principal_px) * self.pixel_size_um
        return rel @ _rotation(self.camera_rotation_rad).T + np.asarray(axis_um, float)

    def map_to_pixels(self, xy_um: np.ndarray, axis_um: np.ndarray) -> np.ndarray:
        """Map points (n, 2) to observed pixels (n, 2), through the distortion."""
        xy = np.asarray(xy_um, float).reshape(-1, 2)
        if len(xy) == 0:
            return np.zeros((0, 2))
        uv = (xy - axis_um) @ _rotation(self.camera_rotation_rad) / self.pixel_size_um
        f = self.camera_matrix[0, 0]
        normal = np.column_stack([uv / f, np.ones(len(uv))])
        projected, _ = cv2.projectPoints(normal, np.zeros(3), np.zeros(3), self.camera_matrix,
                                         self.dist_coeffs)
        return projected.reshape(-1, 2)

    def field_um(self) -> tuple[float, float]:
        return self.sensor_px[0] * self.pixel_size_um, self.sensor_px[1] * self.pixel_size_um
