"""The calibration that the control loop uses (III-C): camera, stage and projector.

Frames: camera pixels as observed (distorted), undistorted pixels, stage
odometry (um), DMD pixels, and the map (um): "the camera reference frame" of
III-D, with the camera's axes and its origin where the odometry's is. The
optical axis sits at ``A @ odometry`` on the map with ``A = s R(theta)``; an
undistorted pixel ``uv`` shows the map point ``axis + (uv - principal) *
pixel_size``; the projector mapping takes DMD pixels to undistorted pixels.

Sources: ``nominal`` (what the scenario states: its values, or its ranges'
centres), a calibration file (``oemtwin calibrate``, or the simulated rig's
``rig_truth.json``), or a measurement made before the run.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from scenarios.lens import distort_normalised
from scenarios.rig import RigParameters
from scenarios.schema import Scenario
from twin.calibration.projector import ProjectorMapping


def _rotation(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class LoopCalibration:
    camera_matrix: np.ndarray  # 3 x 3
    dist_coeffs: np.ndarray  # OpenCV order (k1, k2, p1, p2, k3)
    pixel_size_um: float
    stage_scale: float
    stage_theta_rad: float
    sensor_px: tuple[int, int]  # (width, height)
    projector: ProjectorMapping
    kind: str = "nominal"  # nominal | measured | rig_truth

    @staticmethod
    def nominal(scenario: Scenario) -> LoopCalibration:
        """What the scenario states for its rig (the centres of ranges); exact only for a
        scenario whose rig is given as values."""
        o = scenario.optics
        rig = RigParameters.central(scenario)
        f = float(o.sensor_width_px)
        principal = np.array([(o.sensor_width_px - 1) / 2.0, (o.sensor_height_px - 1) / 2.0])
        g = rig.projector
        w, h = g.resolution_px
        uu, vv = np.meshgrid(np.linspace(0, w - 1, 17), np.linspace(0, h - 1, 11))
        dmd = np.column_stack([uu.ravel(), vv.ravel()])
        scale, theta = rig.stage_to_camera
        return LoopCalibration(
            camera_matrix=np.array([[f, 0.0, principal[0]], [0.0, f, principal[1]], [0.0, 0.0, 1.0]]),
            dist_coeffs=np.array([*rig.distortion, 0.0]), pixel_size_um=rig.pixel_size_um,
            stage_scale=scale, stage_theta_rad=theta,
            sensor_px=(o.sensor_width_px, o.sensor_height_px),
            projector=ProjectorMapping.fit(g.resolution_px, dmd,
                                           g.dmd_to_camera_um(dmd) / rig.pixel_size_um + principal))

    @property
    def principal_px(self) -> np.ndarray:
        return self.camera_matrix[:2, 2].copy()

    @property
    def stage_to_map(self) -> np.ndarray:
        return self.stage_scale * _rotation(self.stage_theta_rad)

    def axis_um(self, odometry_um: np.ndarray) -> np.ndarray:
        """Where the optical axis lies on the map for a stage odometry reading."""
        return self.stage_to_map @ np.asarray(odometry_um, float)

    def odometry_um(self, axis_um: np.ndarray) -> np.ndarray:
        """The stage odometry that puts the optical axis at ``axis_um`` on the map."""
        return np.linalg.solve(self.stage_to_map, np.asarray(axis_um, float))

    def undistort_px(self, uv_px: np.ndarray) -> np.ndarray:
        uv = np.asarray(uv_px, float).reshape(-1, 1, 2)
        if len(uv) == 0:
            return np.zeros((0, 2))
        return cv2.undistortPoints(uv, self.camera_matrix, self.dist_coeffs,
                                   P=self.camera_matrix).reshape(-1, 2)

    def pixels_to_map_um(self, uv_px: np.ndarray, axis_um: np.ndarray) -> np.ndarray:
        """Observed pixels (n, 2) to map points (n, 2)."""
        rel = (self.undistort_px(uv_px) - self.principal_px) * self.pixel_size_um
        return rel + np.asarray(axis_um, float)

    def map_to_pixels(self, xy_um: np.ndarray, axis_um: np.ndarray) -> np.ndarray:
        """Map points (n, 2) to observed pixels (n, 2), through the distortion."""
        xy = np.asarray(xy_um, float).reshape(-1, 2)
        if len(xy) == 0:
            return np.zeros((0, 2))
        uv = (xy - axis_um) / self.pixel_size_um
        return distort_normalised(uv / self.camera_matrix[0, 0], self.camera_matrix,
                                  self.dist_coeffs)

    def map_to_dmd_px(self, xy_um: np.ndarray, axis_um: np.ndarray,
                      groups: np.ndarray | None = None) -> np.ndarray:
        """Map points (n, 2) to the DMD pixels that light them (``groups``: the row counts of
        the ticks that the points belong to, when several ticks are mapped at once)."""
        undistorted = (np.asarray(xy_um, float).reshape(-1, 2) - np.asarray(axis_um, float)
                       ) / self.pixel_size_um + self.principal_px
        return self.projector.camera_px_to_dmd(undistorted, groups)

    def dmd_frame(self) -> tuple[float, float]:
        """(rotation rad of the DMD's u axis on the map, um on the map per DMD pixel)."""
        linear = self.projector.linear_at_centre()
        return (float(np.arctan2(linear[1, 0], linear[0, 0])),
                float(np.sqrt(abs(np.linalg.det(linear)))) * self.pixel_size_um)

    def projector_reach_um(self, inset_um: float) -> tuple[float, float]:
        """Half-sizes (um) of the largest axis-aligned box centred on the optical axis whose
        points, ``inset_um`` inside, the DMD lights; the projector's operating space (III-H)."""
        w, h = self.projector.resolution_px
        corners = self.projector.dmd_to_camera_px(np.array([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]],
                                                           float)) - self.principal_px
        outer = np.abs(corners).min(axis=0) * self.pixel_size_um  # the box through the nearest corner
        edge = np.linspace(-1.0, 1.0, 41)
        margin_px = inset_um / self.dmd_frame()[1]
        limit = np.array([w - 1, h - 1]) - margin_px

        def fits(half: np.ndarray) -> bool:
            box = np.concatenate([np.column_stack([edge * half[0], np.full(41, s * half[1])])
                                  for s in (-1, 1)] +
                                 [np.column_stack([np.full(41, s * half[0]), edge * half[1]])
                                  for s in (-1, 1)])
            dmd = self.map_to_dmd_px(box, np.zeros(2))
            return bool(np.all((dmd >= margin_px - 1e-6) & (dmd <= limit + 1e-6)))

        def largest(direction: np.ndarray) -> np.ndarray:
            low, high = 0.0, 1.0  # bisect the share of ``direction`` that fits
            for _ in range(40):
                mid = (low + high) / 2
                low, high = (mid, high) if fits(direction * mid) else (low, mid)
            return direction * low

        # each half-size on its own, then both together (a turned DMD cuts the corners)
        half = largest(np.array([outer[0], 0.0])) + largest(np.array([0.0, outer[1]]))
        half = largest(half)
        return float(half[0]), float(half[1])

    def field_um(self) -> tuple[float, float]:
        return self.sensor_px[0] * self.pixel_size_um, self.sensor_px[1] * self.pixel_size_um
