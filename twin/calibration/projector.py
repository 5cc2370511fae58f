"""Projector calibration (III-C3): where each DMD pixel lights the undistorted camera image.

``measure_spots`` projects small square groups of DMD elements in turn (batches
of spots far enough apart that each is told from its neighbours), with the
calibration filter in and the field off, and finds each spot in the frame as
the intensity-weighted centroid of the light over a dark frame, then
undistorts it with the camera's calibration. ``ProjectorMapping.fit``
interpolates the correspondences to the whole DMD with a least-squares cubic
polynomial (an affine projection with radial distortion is exactly cubic),
and precomputes the inverse (camera to DMD) as a quintic fitted to Newton
solutions on a dense grid, so that each kinematics tick maps its patterns with
two matrix products.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from twin.calibration import polynomial
from twin.calibration.camera import CalibrationError

_FORWARD_DEGREE = 3
_INVERSE_DEGREE = 5


@dataclass(frozen=True)
class ProjectorMapping:
    """DMD pixels (u, v) <-> undistorted camera pixels, fitted to measured correspondences."""

    resolution_px: tuple[int, int]
    forward: np.ndarray  # (terms, 2): normalised DMD -> undistorted camera px
    inverse: np.ndarray  # (terms, 2): normalised camera px -> DMD px
    camera_centre_px: np.ndarray
    camera_half_px: np.ndarray
    fit_rms_px: float

    def _dmd_normal(self, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        half = (np.asarray(self.resolution_px, float) - 1) / 2
        n = (np.asarray(uv_px, float).reshape(-1, 2) - half) / half
        return n[:, 0], n[:, 1]

    def dmd_to_camera_px(self, uv_px: np.ndarray) -> np.ndarray:
        x, y = self._dmd_normal(uv_px)
        return polynomial.terms(x, y, _FORWARD_DEGREE) @ self.forward

    def camera_px_to_dmd(self, px: np.ndarray, groups: np.ndarray | None = None) -> np.ndarray:
        """Undistorted camera px (n, 2) to DMD px; ``groups`` as in :func:`polynomial.evaluate`."""
        n = (np.asarray(px, float).reshape(-1, 2) - self.camera_centre_px) / self.camera_half_px
        return polynomial.evaluate(self.inverse, n[:, 0], n[:, 1], _INVERSE_DEGREE, groups)

    def linear_at_centre(self) -> np.ndarray:
        """d(camera px) / d(DMD px) at the DMD's centre (2 x 2)."""
        half = (np.asarray(self.resolution_px, float) - 1) / 2
        step = 1.0
        centre = half[None, :]
        du = self.dmd_to_camera_px(centre + [step, 0.0]) - self.dmd_to_camera_px(centre - [step, 0.0])
        dv = self.dmd_to_camera_px(centre + [0.0, step]) - self.dmd_to_camera_px(centre - [0.0, step])
        return np.column_stack([du[0], dv[0]]) / (2 * step)

    @staticmethod
    def fit(resolution_px: tuple[int, int], dmd_px: np.ndarray, camera_px: np.ndarray) -> ProjectorMapping:
        """Fit both directions; raises CalibrationError with too few or collinear spots."""
        dmd_px = np.asarray(dmd_px, float).reshape(-1, 2)
        camera_px = np.asarray(camera_px, float).reshape(-1, 2)
        if len(dmd_px) != len(camera_px):
            raise CalibrationError("projector spots and their camera positions differ in number")
        if len(dmd_px) < 2 * polynomial.count(_FORWARD_DEGREE):
            raise CalibrationError(f"too few projector spots found: {len(dmd_px)}, need "
                                   f"{2 * polynomial.count(_FORWARD_DEGREE)}")
        half = (np.asarray(resolution_px, float) - 1) / 2
        n = (dmd_px - half) / half
        if np.ptp(n[:, 0]) < 1.0 or np.ptp(n[:, 1]) < 1.0:
            raise CalibrationError("the projector spots found do not span the DMD")
        forward = polynomial.fit(n[:, 0], n[:, 1], camera_px, _FORWARD_DEGREE)
        residual = polynomial.terms(n[:, 0], n[:, 1], _FORWARD_DEGREE) @ forward - camera_px
        rms = float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))
        # The inverse: Newton solutions of the forward polynomial over a dense DMD grid
        # (beyond the DMD's edge by 10 %, so patterns near the edge map well).
        gu, gv = np.meshgrid(np.linspace(-1.1, 1.1, 45), np.linspace(-1.1, 1.1, 45))
        grid = np.column_stack([gu.ravel(), gv.ravel()])
        camera_grid = polynomial.terms(grid[:, 0], grid[:, 1], _FORWARD_DEGREE) @ forward
        centre = camera_grid.mean(axis=0)
        span = np.ptp(camera_grid, axis=0) / 2
        m = (camera_grid - centre) / span
        inverse = polynomial.fit(m[:, 0], m[:, 1], grid * half + half, _INVERSE_DEGREE)
        return ProjectorMapping(tuple(int(v) for v in resolution_px), forward, inverse, centre,  # type: ignore[arg-type]
                                span, rms)


def spot_grid_px(resolution_px: tuple[int, int], columns: int, rows: int, group_px: int
                 ) -> np.ndarray:
    """Spot centres (n, 2) on a grid over the whole DMD, each the centre of a group of
    ``group_px`` x ``group_px`` elements lying inside the DMD."""
    w, h = resolution_px
    half = (group_px - 1) / 2
    us = np.linspace(half, w - 1 - half, columns)
    vs = np.linspace(half, h - 1 - half, rows)
    # group corners on whole elements: centres at a whole element plus (group - 1) / 2
    us = np.round(us - half) + half
    vs = np.round(vs - half) + half
    uu, vv = np.meshgrid(us, vs)
    return np.column_stack([uu.ravel(), vv.ravel()])


def spot_image(resolution_px: tuple[int, int], centres_px: np.ndarray, group_px: int) -> np.ndarray:
    """The DMD image (rows, columns) bool with a lit group around each centre."""
    w, h = resolution_px
    mask = np.zeros((h, w), bool)
    half = (group_px - 1) / 2
    for u, v in np.asarray(centres_px, float):
        u0, v0 = int(round(u - half)), int(round(v - half))
        mask[v0:v0 + group_px, u0:u0 + group_px] = True
    return mask


def find_spots(lit: np.ndarray, dark: np.ndarray, min_area_px: float) -> np.ndarray:
    """Observed centres (n, 2) of light spots: lit frame minus dark frame, thresholded at half
    the brightest spot, intensity-weighted centroids of components of at least ``min_area_px``."""
    light = cv2.GaussianBlur(lit.astype(np.float32) - dark.astype(np.float32), (0, 0), 1.0)
    peak = float(np.percentile(light, 99.99))
    if peak <= 0:
        return np.zeros((0, 2))
    count, _labels, stats, _ = cv2.connectedComponentsWithStats((light > peak / 2).astype(np.uint8))
    centres = []
    for k in range(1, count):
        x, y, w, h, area = stats[k]
        if area < min_area_px:
            continue
        pad = 3
        y0, x0 = max(y - pad, 0), max(x - pad, 0)
        window = np.clip(light[y0:y + h + pad, x0:x + w + pad] - 0.1 * peak, 0, None)
        yy, xx = np.mgrid[y0:y0 + window.shape[0], x0:x0 + window.shape[1]]
        total = float(window.sum())
        centres.append(((window * xx).sum() / total, (window * yy).sum() / total))
    return np.array(centres, float).reshape(-1, 2)


def measure_spots(show: Callable[[np.ndarray], None], snap: Callable[[], np.ndarray],
                  undistort_px: Callable[[np.ndarray], np.ndarray],
                  predict_camera_px: Callable[[np.ndarray], np.ndarray],
                  resolution_px: tuple[int, int], columns: int = 17, rows: int = 10,
                  group_px: int = 6, batches: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """(DMD centres, undistorted camera px) of every spot found, batch by batch.

    ``show(mask)`` shows a DMD image, ``snap()`` grabs a frame, ``predict_camera_px`` is the
    nominal mapping (DMD -> undistorted camera px) that tells which spot is which; a spot is
    accepted within half the spacing of its batch's spots from its prediction.
    """
    centres = spot_grid_px(resolution_px, columns, rows, group_px)
    index = np.arange(len(centres))
    col, row = index % columns, index // columns
    spacing = float(np.min(np.abs(np.diff(np.unique(centres[:, 0])))))
    predicted_all = predict_camera_px(centres)
    design = np.column_stack([centres, np.ones(len(centres))])
    affine, *_ = np.linalg.lstsq(design, predicted_all, rcond=None)
    scale = float(np.sqrt(abs(np.linalg.det(affine[:2]))))  # camera px per DMD px
    gate_px = 0.5 * batches * spacing * scale
    show(np.zeros((resolution_px[1], resolution_px[0]), bool))
    dark = snap()
    dmd_found, camera_found = [], []
    for bu in range(batches):
        for bv in range(batches):
            members = index[(col % batches == bu) & (row % batches == bv)]
            show(spot_image(resolution_px, centres[members], group_px))
            observed = find_spots(snap(), dark, 0.5 * (group_px * scale) ** 2)
            if len(observed) == 0:
                continue
            undistorted = undistort_px(observed)
            predicted = predicted_all[members]
            for k, p in zip(members, predicted):
                d = np.hypot(*(undistorted - p).T)
                j = int(np.argmin(d))
                if d[j] < gate_px and np.sum(d < gate_px) == 1:
                    dmd_found.append(centres[k])
                    camera_found.append(undistorted[j])
    show(np.zeros((resolution_px[1], resolution_px[0]), bool))
    return np.array(dmd_found).reshape(-1, 2), np.array(camera_found).reshape(-1, 2)
