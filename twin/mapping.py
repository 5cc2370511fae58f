"""The labeled map M (III-D, III-E): static obstacle raster, its clearance, its free space.

In the paper's simulation the map is given as a binary image; with vision
(later) it is stitched from camera frames by stage odometry. Moving objects
are not rasterised: they stay discs in the object registry, and every user of
M combines the two (the clearance of the union is the minimum of both).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from numerics.distance import distance_to_zero_px
from numerics.pixels import MaskPixels


@dataclass(frozen=True)
class LabeledMap:
    obstacles: np.ndarray  # bool (rows, cols), True = obstacle
    resolution_um: float
    clearance_um: np.ndarray  # float32 distance to the nearest obstacle pixel
    # The clearance that the map gives at two points (nearest-pixel lookups) differs by at most
    # their distance plus this (um); inf: no such promise (a map patched in place as frames
    # arrive). The kinematics' look-ahead ends a trace early where this settles it.
    lipschitz_slack_um: float = math.inf

    @staticmethod
    def from_obstacles(obstacles: np.ndarray, resolution_um: float) -> LabeledMap:
        """The map of an obstacle raster, its clearance the exact Euclidean distance transform."""
        free = np.ascontiguousarray((~obstacles).astype(np.uint8))
        clearance = (distance_to_zero_px(free) * np.float32(resolution_um)).astype(np.float32)
        return LabeledMap(obstacles, float(resolution_um), clearance,
                          exact_transform_slack_um(clearance, resolution_um))

    @property
    def size_um(self) -> tuple[float, float]:
        rows, cols = self.obstacles.shape
        return cols * self.resolution_um, rows * self.resolution_um

    def clearance_at(self, xy_um: np.ndarray) -> np.ndarray:
        xy = np.atleast_2d(xy_um)
        rows, cols = self.obstacles.shape
        c = np.clip((xy[:, 0] / self.resolution_um).astype(int), 0, cols - 1)
        r = np.clip((xy[:, 1] / self.resolution_um).astype(int), 0, rows - 1)
        return self.clearance_um[r, c]

    def free_region(self, radius_um: float, seed_xy_um: np.ndarray | None = None) -> np.ndarray:
        """Bool raster of the free-space component for discs of ``radius_um``.

        The component holding ``seed_xy_um`` (for example, the detected OEMs), else the largest.
        """
        free = (self.clearance_um >= radius_um + self.resolution_um).astype(np.uint8)
        count, labels = cv2.connectedComponents(free, connectivity=8)
        if count <= 1:
            return np.zeros_like(free, bool)
        if seed_xy_um is not None and len(seed_xy_um):
            rows, cols = labels.shape
            c = np.clip((seed_xy_um[:, 0] / self.resolution_um).astype(int), 0, cols - 1)
            r = np.clip((seed_xy_um[:, 1] / self.resolution_um).astype(int), 0, rows - 1)
            seen = labels[r, c]
            seen = seen[seen > 0]
            if len(seen):
                return labels == np.bincount(seen).argmax()
        areas = np.bincount(labels.ravel())
        areas[0] = 0
        return labels == int(areas.argmax())

    def sample_free_points(self, region: np.ndarray, count: int, rng: np.random.Generator,
                           avoid_xy_um: np.ndarray, min_gap_um: float,
                           keep_out_boxes_um: list[tuple[float, float, float, float]]
                           ) -> np.ndarray:
        """``count`` points (um) in ``region``, at least ``min_gap_um`` from each other and from
        ``avoid_xy_um``, outside the keep-out boxes. Raises ValueError if the region is too full."""
        pixels = MaskPixels(region)
        if len(pixels) == 0:
            raise ValueError("the free space is empty")
        taken = [np.asarray(p, float) for p in avoid_xy_um]
        out: list[np.ndarray] = []
        attempts = 0
        while len(out) < count:
            attempts += 1
            if attempts > 500 * max(count, 1):
                raise ValueError(f"could place only {len(out)} of {count} objects in free space")
            row, col = pixels.row_col(int(rng.integers(len(pixels))))
            p = np.array([(col + 0.5) * self.resolution_um, (row + 0.5) * self.resolution_um])
            if any(x0 <= p[0] <= x1 and y0 <= p[1] <= y1 for x0, y0, x1, y1 in keep_out_boxes_um):
                continue
            if taken and float(np.min(np.linalg.norm(np.asarray(taken) - p, axis=1))) < min_gap_um:
                continue
            taken.append(p)
            out.append(p)
        return np.asarray(out).reshape(-1, 2)


def exact_transform_slack_um(clearance_um: np.ndarray, resolution_um: float) -> float:
    """:attr:`LabeledMap.lipschitz_slack_um` of an exact distance transform in float32 um, for
    a trace that allows a millionth of each distance besides (the scale's float32 rounding):
    two points lie up to a pixel's half diagonal from their pixels' centres each, and each
    value, the float32 rounding of an exact distance, of its root and of its scaling, is off
    by less than 2e-7 of itself."""
    largest_um = float(clearance_um.max()) if clearance_um.size else 0.0
    return math.sqrt(2.0) * resolution_um * (1.0 + 1e-6) + 1e-6 * largest_um
