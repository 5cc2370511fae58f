"""A chrome-on-glass dot-grid distortion target (like Thorlabs' R2L2S3P1) under the camera.

The target lies on the stage in place of the device, its rows along the stage's
axes, parallel to the image plane: a target point ``t`` (um, from the dot at
the target's origin) lies at ``R(stage_rotation) t`` on the device frame, so
the grid appears rotated by the stage's rotation relative to the camera.
Dots are opaque (dark) on the bright glass; their edges are anti-aliased at
the observed pixel, then the PSF blurs the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from physics.optics import CameraModel, rotation


@dataclass(frozen=True)
class DotGridTarget:
    pitch_um: float
    dot_diameter_um: float
    rotation_rad: float  # the target's rows relative to the device frame
    origin_um: tuple[float, float] = (0.0, 0.0)  # a dot centre, device frame

    def levels(self, camera: CameraModel, grid_px: np.ndarray, axis_um: np.ndarray,
               background: int, dot: int, psf_sigma_px: float) -> np.ndarray:
        """uint8 radiance levels of the target seen with the optical axis at ``axis_um``.

        ``grid_px`` is the camera's undistortion grid (observed pixel -> undistorted pixel).
        """
        h, w = grid_px.shape[:2]
        undistorted = grid_px.reshape(-1, 2).astype(np.float64)
        rel = (undistorted - np.asarray(camera.principal_px)) * camera.pixel_size_um
        device = rel @ rotation(camera.rotation_rad).T + np.asarray(axis_um, float)
        t = (device - np.asarray(self.origin_um)) @ rotation(self.rotation_rad)  # R^T per row
        nearest = np.round(t / self.pitch_um) * self.pitch_um
        distance_px = np.hypot(*(t - nearest).T) / camera.pixel_size_um
        radius_px = self.dot_diameter_um / 2 / camera.pixel_size_um
        cover = np.clip(radius_px - distance_px + 0.5, 0.0, 1.0).reshape(h, w)
        frame = (background + (dot - background) * cover).astype(np.float32)
        if psf_sigma_px > 0:
            frame = cv2.GaussianBlur(frame, (0, 0), psf_sigma_px)
        return np.clip(np.round(frame), 0, 255).astype(np.uint8)
