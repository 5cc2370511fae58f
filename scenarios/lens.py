"""OpenCV's lens distortion (k1, k2, p1, p2, k3), shared by the simulated camera (physics) and
the loop's calibration (twin), as :mod:`scenarios.rig`'s projector model is.

:func:`distort_normalised` is ``cv2.projectPoints`` of points (x, y, 1) with no rotation and
no translation, to the bit (its arithmetic in the same order; checked against OpenCV over
millions of points with random coefficients), in one compiled loop: OpenCV's general routine
took 0.3 s for the 600,000 map pixels under one camera field, and the loop computes such a
sampling grid at every new stage position.
"""

from __future__ import annotations

import cv2
import numpy as np

from numerics.compiled import cached_njit


def distort_normalised(xy: np.ndarray, camera_matrix: np.ndarray, dist_coeffs: np.ndarray
                       ) -> np.ndarray:
    """Normalised undistorted points (n, 2) to observed pixels (n, 2)."""
    xy = np.ascontiguousarray(np.asarray(xy, float).reshape(-1, 2))
    k = np.asarray(dist_coeffs, float).ravel()
    if len(k) > 5 and np.any(k[5:]):  # a rational or thin-prism model: OpenCV's own routine
        normal = np.column_stack([xy, np.ones(len(xy))])
        projected, _ = cv2.projectPoints(normal, np.zeros(3), np.zeros(3), camera_matrix, k)
        return projected.reshape(-1, 2)
    k = np.concatenate([k[:5], np.zeros(5 - min(len(k), 5))])
    out = np.empty_like(xy)
    _distort(xy, float(k[0]), float(k[1]), float(k[2]), float(k[3]), float(k[4]),
             float(camera_matrix[0, 0]), float(camera_matrix[1, 1]), float(camera_matrix[0, 2]),
             float(camera_matrix[1, 2]), out)
    return out


@cached_njit(nogil=True, error_model="numpy")
def _distort(xy, k1, k2, p1, p2, k3, fx, fy, cx, cy, out):
    # OpenCV's cvProjectPoints2Internal with R = I, t = 0, z = 1 and no tilt; the terms that it
    # adds or multiplies by exactly 0 or 1 for these models are left out (they change no bit).
    for i in range(xy.shape[0]):
        x, y = xy[i, 0], xy[i, 1]
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        a1 = 2 * x * y
        a2 = r2 + 2 * x * x
        a3 = r2 + 2 * y * y
        cdist = 1 + k1 * r2 + k2 * r4 + k3 * r6
        out[i, 0] = (x * cdist + p1 * a1 + p2 * a2) * fx + cx
        out[i, 1] = (y * cdist + p1 * a3 + p2 * a1) * fy + cy
