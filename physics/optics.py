"""The true optics of the simulated rig: camera model and projector mapping.

Frames: device (um); camera pixels (u, v) with u along the camera's x axis and
v along its y axis (row index), origin at the first pixel's centre; DMD pixels
likewise. The camera follows OpenCV's pinhole-plus-distortion model with the
focal length fixed at the sensor width in pixels (the normalised coordinates
then run over about +-0.5), so that ``camera_matrix`` and ``dist_coeffs`` are
what ``cv2.calibrateCamera`` would estimate. A microscope is telecentric
enough that the device plane maps to the undistorted image by a similarity:
rotation by ``rotation_rad`` and scale ``1 / pixel_size_um``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np

from scenarios.lens import distort_normalised, pixel_coordinates, undistorted_pixel_grid
from scenarios.rig import ProjectorGeometry, read_only


def rotation(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class CameraModel:
    pixel_size_um: float
    rotation_rad: float
    width_px: int
    height_px: int
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    @property
    def focal_px(self) -> float:
        return float(self.width_px)

    @property
    def principal_px(self) -> tuple[float, float]:
        return (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0

    # The arrays below are computed once (the renderer maps every body through them each
    # frame) and are read-only.
    @functools.cached_property
    def camera_matrix(self) -> np.ndarray:
        cx, cy = self.principal_px
        f = self.focal_px
        return read_only(np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]))

    @functools.cached_property
    def dist_coeffs(self) -> np.ndarray:
        return read_only(np.array([self.k1, self.k2, self.p1, self.p2, 0.0]))

    @functools.cached_property
    def _rotation(self) -> np.ndarray:
        return read_only(rotation(self.rotation_rad))

    @functools.cached_property
    def _principal(self) -> np.ndarray:
        return read_only(np.asarray(self.principal_px))

    @property
    def field_um(self) -> tuple[float, float]:
        return self.width_px * self.pixel_size_um, self.height_px * self.pixel_size_um

    def device_to_undistorted_px(self, xy_um: np.ndarray, centre_um: np.ndarray) -> np.ndarray:
        """Device points (n, 2) to undistorted pixels with the optical axis at ``centre_um``."""
        rel = (np.asarray(xy_um, float).reshape(-1, 2) - np.asarray(centre_um, float))
        uv = rel @ self._rotation / self.pixel_size_um  # R^T applied to rows
        return uv + self._principal

    def undistorted_to_device_um(self, uv_px: np.ndarray, centre_um: np.ndarray) -> np.ndarray:
        rel = (np.asarray(uv_px, float).reshape(-1, 2) - self._principal) * self.pixel_size_um
        return rel @ self._rotation.T + np.asarray(centre_um, float)

    def distort_px(self, uv_px: np.ndarray) -> np.ndarray:
        """Undistorted to distorted (observed) pixels, by OpenCV's model."""
        uv = np.asarray(uv_px, float).reshape(-1, 2)
        if len(uv) == 0:
            return uv.copy()
        cx, cy = self.principal_px
        f = self.focal_px
        normal = np.column_stack([(uv[:, 0] - cx) / f, (uv[:, 1] - cy) / f])
        return distort_normalised(normal, self.camera_matrix, self.dist_coeffs)

    def undistort_px(self, uv_px: np.ndarray) -> np.ndarray:
        """Observed pixels to undistorted pixels (OpenCV's iterative inverse)."""
        uv = np.asarray(uv_px, float).reshape(-1, 1, 2)
        if len(uv) == 0:
            return uv.reshape(0, 2)
        out = cv2.undistortPoints(uv, self.camera_matrix, self.dist_coeffs, P=self.camera_matrix,
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9))
        return out.reshape(-1, 2)

    def device_to_pixel(self, xy_um: np.ndarray, centre_um: np.ndarray) -> np.ndarray:
        return self.distort_px(self.device_to_undistorted_px(xy_um, centre_um))

    def in_frame(self, uv_px: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        uv = np.asarray(uv_px, float).reshape(-1, 2)
        return ((uv[:, 0] >= -0.5 + margin_px) & (uv[:, 0] <= self.width_px - 0.5 - margin_px)
                & (uv[:, 1] >= -0.5 + margin_px) & (uv[:, 1] <= self.height_px - 0.5 - margin_px))

    def sees(self, xy_um: np.ndarray, centre_um: np.ndarray) -> np.ndarray:
        """Which device points (n, 2) the camera images onto its sensor (bool (n,)).

        The distortion polynomial folds points far outside the field back into
        it, so a point must also lie near the sensor before distortion.
        """
        return self.near_sensor(xy_um, centre_um) & self.in_frame(self.device_to_pixel(xy_um, centre_um))

    def near_sensor(self, xy_um: np.ndarray, centre_um: np.ndarray) -> np.ndarray:
        """Device points whose undistorted image lies within a quarter field of the sensor,
        where the distortion model holds."""
        uv = self.device_to_undistorted_px(xy_um, centre_um)
        return ((uv[:, 0] > -0.25 * self.width_px) & (uv[:, 0] < 1.25 * self.width_px)
                & (uv[:, 1] > -0.25 * self.height_px) & (uv[:, 1] < 1.25 * self.height_px))

    def undistortion_grid_px(self) -> np.ndarray:
        """For every observed pixel, its undistorted position: (h, w, 2) float32, read-only.

        The renderer draws in undistorted coordinates and samples through this grid. A
        function of the model alone, kept for the last two models asked (a run's rig and its
        calibration's copy are the same camera: 4 million points undistorted once).
        """
        return _undistortion_grid_px(self)


@functools.lru_cache(maxsize=2)
def _undistortion_grid_px(camera: CameraModel) -> np.ndarray:
    if np.any(camera.dist_coeffs):
        out = undistorted_pixel_grid(camera.width_px, camera.height_px, camera.camera_matrix,
                                     camera.dist_coeffs)
    else:
        out = pixel_coordinates(camera.width_px, camera.height_px)
    out.setflags(write=False)
    return out


class ProjectorModel(ProjectorGeometry):
    """The true projector: DMD pixels onto the device through the camera frame
    (:class:`scenarios.rig.ProjectorGeometry`), at the stage's current optical axis."""

    def dmd_to_device_um(self, uv_px: np.ndarray, axis_um: np.ndarray, camera_rotation_rad: float
                         ) -> np.ndarray:
        rel = self.dmd_to_camera_um(uv_px)
        return rel @ rotation(camera_rotation_rad).T + np.asarray(axis_um, float)

    def dmd_grid_for_camera(self, camera: CameraModel) -> np.ndarray:
        """For every observed camera pixel, the DMD pixel that lights it: (h, w, 2) float32.

        Independent of the stage (the projector is fixed to the camera); the renderer
        samples DMD images through it.
        """
        undistorted = camera.undistortion_grid_px().reshape(-1, 2).astype(np.float64)
        rel = (undistorted - np.asarray(camera.principal_px)) * camera.pixel_size_um
        dmd = self.camera_um_to_dmd(rel)
        return dmd.reshape(camera.height_px, camera.width_px, 2).astype(np.float32)
