"""OpenCV's lens distortion (k1, k2, p1, p2, k3), shared by the simulated camera (physics) and
the loop's calibration (twin), as :mod:`scenarios.rig`'s projector model is.

:func:`distort_normalised` is ``cv2.projectPoints`` of points (x, y, 1) with no rotation and
no translation, to the bit (its arithmetic in the same order; checked against OpenCV over
millions of points with random coefficients), in one compiled loop: OpenCV's general routine
took 0.3 s for the 600,000 map pixels under one camera field, and the loop computes such a
sampling grid at every new stage position.

:func:`undistorted_pixel_grid` is ``cv2.undistortPoints`` (its default five fixed-point
steps, ``P`` the camera matrix) of every pixel of a sensor, to the bit likewise
(``tests/test_render.py``), compiled so that the steps run on whole rows at once: OpenCV
takes a point at a time, 0.35 s for a 2048 x 2048 sensor, and every simulated camera (each
run's rig, its calibration's copy, each frame of a data set) starts with such a grid.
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


def pixel_coordinates(width_px: int, height_px: int) -> np.ndarray:
    """Every pixel's own (u, v): (height, width, 2) float32."""
    u, v = np.meshgrid(np.arange(width_px, dtype=np.float32), np.arange(height_px, dtype=np.float32))
    return np.stack([u, v], axis=2)


_UNDISTORT_STEPS = 5  # cv2.undistortPoints without criteria: TermCriteria(COUNT, 5, 0.01)


def undistorted_pixel_grid(width_px: int, height_px: int, camera_matrix: np.ndarray,
                           dist_coeffs: np.ndarray) -> np.ndarray:
    """Where each observed pixel (u, v) lies undistorted: (height, width, 2) float32 pixels,
    ``cv2.undistortPoints(pixels, camera_matrix, dist_coeffs, P=camera_matrix)`` bit for bit."""
    k = np.asarray(dist_coeffs, float).ravel()
    if len(k) > 5 and np.any(k[5:]):  # a rational or thin-prism model: OpenCV's own routine
        grid = cv2.undistortPoints(pixel_coordinates(width_px, height_px).reshape(-1, 1, 2),
                                   camera_matrix, k, P=camera_matrix)
        return grid.astype(np.float32).reshape(height_px, width_px, 2)
    # OpenCV's twelve coefficients, the last seven zero here; the kernel keeps their terms, since
    # a zero times an overflowed inf is nan in OpenCV's arithmetic too.
    twelve = np.zeros(12)
    twelve[:min(len(k), 5)] = k[:5]
    return _undistort_grid(int(width_px), int(height_px),
                           np.ascontiguousarray(camera_matrix, float), twelve, _UNDISTORT_STEPS)


@cached_njit(nogil=True, error_model="numpy")
def _undistort_grid(width, height, p, k, steps):
    # OpenCV's cvUndistortPointsInternal with R = I and P the camera matrix: the tilt matrix
    # of zero tilt is the identity and leaves the (finite) start points as they are; a point
    # whose radial factor turns negative (the polynomial folds) is put back at its start
    # point and left there. Row by row, a step over the whole row at a time, so that the
    # compiler keeps four points in flight (error_model="numpy": IEEE division, as in C).
    fx, fy, cx, cy = p[0, 0], p[1, 1], p[0, 2], p[1, 2]
    ifx, ify = 1.0 / fx, 1.0 / fy
    k0, k1, k2, k3, k4, k5 = k[0], k[1], k[2], k[3], k[4], k[5]
    k6, k7, k8, k9, k10, k11 = k[6], k[7], k[8], k[9], k[10], k[11]
    out = np.empty((height, width, 2), np.float32)
    x, y = np.empty(width), np.empty(width)
    x0, y0 = np.empty(width), np.empty(width)
    folded = np.empty(width)  # 1.0 once a step found a negative radial factor (a flag)
    for row in range(height):
        v = (np.float64(row) - cy) * ify
        for col in range(width):
            x0[col] = x[col] = (np.float64(col) - cx) * ifx
            y0[col] = y[col] = v
            folded[col] = 0.0
        for _ in range(steps):
            for col in range(width):
                xc, yc = x[col], y[col]
                r2 = xc * xc + yc * yc
                icdist = (1 + ((k7 * r2 + k6) * r2 + k5) * r2) / (1 + ((k4 * r2 + k1) * r2 + k0) * r2)
                folded[col] = max(folded[col], 1.0 if icdist < 0 else 0.0)
                delta_x = 2 * k2 * xc * yc + k3 * (r2 + 2 * xc * xc) + k8 * r2 + k9 * r2 * r2
                delta_y = k2 * (r2 + 2 * yc * yc) + 2 * k3 * xc * yc + k10 * r2 + k11 * r2 * r2
                x[col] = (x0[col] - delta_x) * icdist
                y[col] = (y0[col] - delta_y) * icdist
        for col in range(width):
            xc, yc = (x0[col], y0[col]) if folded[col] > 0.0 else (x[col], y[col])
            xx = p[0, 0] * xc + p[0, 1] * yc + p[0, 2]
            yy = p[1, 0] * xc + p[1, 1] * yc + p[1, 2]
            ww = 1.0 / (p[2, 0] * xc + p[2, 1] * yc + p[2, 2])
            out[row, col, 0] = np.float32(xx * ww)
            out[row, col, 1] = np.float32(yy * ww)
    return out
