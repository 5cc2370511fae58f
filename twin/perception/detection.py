"""OEM detection in brightfield frames (III-E2): pre-detection, APT template matching, orientation.

Works at ``scale`` of the camera resolution (half by default: an OEM is then
about 62 px across) and reports positions in full-resolution pixels of the
frame it was given (distorted, as the camera sees them).

1. Pre-detection: bilateral filter, adaptive threshold against a Gaussian
   local mean (OpenCV's stack blur) of the frame clipped just above its
   background brightness (so that glare does not darken its surroundings),
   morphological opening; connected
   components far smaller or larger than an OEM's body area ``m_a`` are
   removed. The remaining blobs form clusters (a blob joins a cluster when its
   centroid lies within ``cluster_reach * m_s`` of a member's, ``m_s`` the OEM
   diameter),
   and every combination of blobs in a cluster whose area lies in
   ``[m_a-, m_a+]`` and whose bounding box's longest side lies in
   ``[m_s-, m_s+]`` is a candidate; candidates with the same bounding box are
   duplicates. A blob of two to a few OEMs' area (touching OEMs that the
   opening could not part) is a candidate that may hold several OEMs.
2. APT matching: an APT vector is the mean of a binary image over ``rings``
   concentric annuli of equal area (rotation invariant). The template's vector
   comes from the OEM's body drawn from its geometry; each candidate's vectors
   are computed on its own blobs only (so that a touching neighbour does not
   disturb them) at every position of a window around its bounding box's
   centre, and the position of least mean-squared error is the OEM's centre,
   refined to sub-pixel by a parabola, if that error is at most ``t_apt_d``
   (in a merged blob, every such minimum at least 0.8 ``m_s`` from a better
   one). The centre is then refined by a least-squares circle through the
   teeth's tips.
   Weaker candidates within ``m_s / 2`` of a better one are dropped.
3. Orientation: the maximum of the distance transform of the non-body pixels
   over the annulus between the chamber and the outer rim is the aperture; its
   direction from the centre is ``theta``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse.csgraph import connected_components

from scenarios.oem_geometry import CogwheelGeometry
from twin.perception.components import components_with_stats


@dataclass(frozen=True)
class DetectorSettings:
    scale: float = 0.5
    bilateral_diameter_px: int = 5
    bilateral_sigma_level: float = 30.0
    threshold_offset_level: float = 6.0  # the glare ceiling lies this much above the background
    threshold_share: float = 0.13  # darker than the local background by this share: an object
    opening_px: int = 3
    min_blob_share: float = 0.08  # of m_a: smaller components are noise
    area_bounds: tuple[float, float] = (0.55, 1.35)  # of m_a
    # of m_s; the upper bound leaves room for a piece of debris touching the rim (it extends
    # the box, not the APT match: a damaged OEM with debris measured 1.2 m_s, APT error 0.004)
    size_bounds: tuple[float, float] = (0.75, 1.4)
    # Blobs cluster when their centroids are closer than this share of m_s. The paper
    # says 1/2; the two halves of a ring broken on the side opposite its aperture
    # lie up to about 0.7 m_s apart, so that 1/2 would lose such a damaged OEM.
    cluster_reach: float = 0.75
    max_cluster_blobs: int = 6
    merged_max_oems: float = 4.5  # a blob up to this many OEM areas may hold touching OEMs
    rings: int = 8
    search_px: int = 6  # half window of the APT search, working pixels
    t_apt_d: float = 0.01  # true OEMs score below 0.006 (bench); a cut-off structure scored 0.017


@dataclass(frozen=True)
class Detection:
    x_px: float
    y_px: float
    theta_rad: float
    score: float  # APT mean-squared error: 0 is a perfect match
    apt: tuple[float, ...] = ()  # the APT vector at the found centre (for re-identification)

    def as_dict(self) -> dict[str, float]:
        return {"x_px": round(self.x_px, 3), "y_px": round(self.y_px, 3),
                "theta_rad": round(self.theta_rad, 5), "score": round(self.score, 6)}


def ring_kernels(radius_px: float, rings: int) -> np.ndarray:
    """(rings, k, k) float32 kernels: each annulus of equal area, normalised to a mean."""
    half = int(np.ceil(radius_px))
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
    r = np.hypot(xx, yy)
    edges = radius_px * np.sqrt(np.arange(rings + 1) / rings)
    kernels = np.zeros((rings, 2 * half + 1, 2 * half + 1), np.float32)
    for k in range(rings):
        ring = (r >= edges[k]) & (r < edges[k + 1])
        kernels[k][ring] = 1.0 / max(int(ring.sum()), 1)
    return kernels


def apt_vector(mask: np.ndarray, kernels: np.ndarray) -> np.ndarray:
    """The APT vector of a square mask centred on its middle pixel (same size as the kernels)."""
    size = kernels.shape[1]
    pad = max(size - min(mask.shape), 0) // 2 + 1
    mask = cv2.copyMakeBorder(mask, pad, pad, pad, pad, cv2.BORDER_CONSTANT, 0)
    h, w = mask.shape
    y0, x0 = (h - size) // 2, (w - size) // 2
    window = mask[y0:y0 + size, x0:x0 + size].astype(np.float32)
    return (kernels * window[None]).sum(axis=(1, 2))


class OemDetector:
    """Detects cogwheel OEMs of one geometry in frames of one pixel size."""

    def __init__(self, geometry: CogwheelGeometry, pixel_size_um: float,
                 settings: DetectorSettings | None = None, bit_depth: int = 16) -> None:
        self.geometry = geometry
        self.settings = s = settings or DetectorSettings()
        self.bit_depth = bit_depth
        px_per_um = s.scale / pixel_size_um
        self.diameter_px = geometry.outer_diameter_um * px_per_um  # m_s, working pixels
        self.template = geometry.body_mask(px_per_um)
        self.body_area_px = float(self.template.sum())  # m_a
        self.apt_radius_px = self.template.shape[0] / 2.0
        self.kernels = ring_kernels(self.apt_radius_px, s.rings)
        self.template_apt = apt_vector(self.template, self.kernels)
        self.block_px = int(self.diameter_px * 1.5) | 1
        # Orientation: the annulus between the chamber and the teeth's roots.
        self.ring_inner_px = geometry.chamber_diameter_um / 2 * px_per_um
        self.ring_outer_px = (geometry.outer_diameter_um / 2 - geometry.tooth_depth_um) * px_per_um

    # ---------------------------------------------------------------- stages
    def binarise(self, image: np.ndarray) -> np.ndarray:
        """The thresholded, opened image T_t at the working scale (uint8 0/1)."""
        s = self.settings
        if image.ndim != 2:
            raise ValueError(f"a frame must be a single-channel image, got shape {image.shape}")
        small = cv2.resize(image, None, fx=s.scale, fy=s.scale, interpolation=cv2.INTER_AREA)
        if small.dtype != np.uint8:
            small = cv2.convertScaleAbs(small, alpha=255.0 / (2**self.bit_depth - 1))
        smooth = cv2.bilateralFilter(small, s.bilateral_diameter_px, s.bilateral_sigma_level,
                                     s.bilateral_diameter_px)
        # Glare (scratches) would raise the local mean around it and merge its
        # surroundings into blobs: clip brightness just above the background first.
        # The background is the bright mode: the 90th percentile of the unsaturated pixels
        # (a frame may be half dark outside the device; glare is a small share).
        sample = smooth[::8, ::8]
        sample = sample[sample < 250]
        background = int(np.percentile(sample, 90)) if sample.size else 255
        ceiling = background + 2 * int(s.threshold_offset_level)
        clipped = np.minimum(smooth, np.uint8(min(ceiling, 255)))
        # The local background: a closing wider than an OEM removes every dark object smaller
        # than that (OEMs, debris, structure edges) but keeps large dark regions (outside the
        # device), then a box mean smooths it. A plain local mean is pulled down by dark
        # structures beside an OEM, and the OEM's translucent body then reads as background.
        box = cv2.getStructuringElement(cv2.MORPH_RECT, (self.block_px, self.block_px))
        local_mean = cv2.stackBlur(cv2.morphologyEx(clipped, cv2.MORPH_CLOSE, box),
                                   (self.block_px, self.block_px))
        # dark: below the background's envelope by a share (the translucent body absorbs about
        # a fifth of the light; noise and the envelope's bias stay within a few per cent)
        dark = cv2.compare(smooth, cv2.multiply(local_mean, 1.0 - s.threshold_share), cv2.CMP_LT)
        binary = (dark > 0).astype(np.uint8)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (s.opening_px, s.opening_px))
        return cv2.morphologyEx(binary, cv2.MORPH_OPEN, kernel)

    def _candidates(self, stats: np.ndarray, centroids: np.ndarray
                    ) -> list[tuple[list[int], tuple[int, int, int, int], bool]]:
        """(blobs, bounding box, merged) of every candidate; ``merged``: several OEMs in one blob."""
        s = self.settings
        m_a, m_s = self.body_area_px, self.diameter_px
        area = stats[:, cv2.CC_STAT_AREA]

        def box_of(blobs: tuple[int, ...] | list[int]) -> tuple[int, int, int, int]:
            return (min(int(stats[k, cv2.CC_STAT_LEFT]) for k in blobs),
                    min(int(stats[k, cv2.CC_STAT_TOP]) for k in blobs),
                    max(int(stats[k, cv2.CC_STAT_LEFT] + stats[k, cv2.CC_STAT_WIDTH]) for k in blobs),
                    max(int(stats[k, cv2.CC_STAT_TOP] + stats[k, cv2.CC_STAT_HEIGHT]) for k in blobs))

        candidates: list[tuple[list[int], tuple[int, int, int, int], bool]] = []
        # Touching OEMs that the opening could not part: one blob of a few OEMs' area.
        for k in range(1, len(stats)):
            if s.area_bounds[1] * m_a < area[k] <= s.merged_max_oems * m_a:
                candidates.append(([k], box_of([k]), True))
        keep = [k for k in range(1, len(stats))
                if s.min_blob_share * m_a <= area[k] <= s.area_bounds[1] * m_a]
        if not keep:
            return candidates
        xy = centroids[keep]
        near = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2) < s.cluster_reach * m_s
        n_clusters, cluster_of = connected_components(near, directed=False)
        seen_boxes: set[tuple[int, int, int, int]] = set()
        for c in range(n_clusters):
            members = [keep[k] for k in np.flatnonzero(cluster_of == c)]
            if len(members) > s.max_cluster_blobs:  # keep the largest: combinations explode
                members = sorted(members, key=lambda k: -area[k])[: s.max_cluster_blobs]
            for size in range(1, len(members) + 1):
                for combo in itertools.combinations(members, size):
                    total = int(area[list(combo)].sum())
                    if not (s.area_bounds[0] * m_a <= total <= s.area_bounds[1] * m_a):
                        continue
                    box = box_of(combo)
                    side = max(box[2] - box[0], box[3] - box[1])
                    if not (s.size_bounds[0] * m_s <= side <= s.size_bounds[1] * m_s):
                        continue
                    if box in seen_boxes:
                        continue
                    seen_boxes.add(box)
                    candidates.append((list(combo), box, False))
        return candidates

    def _match(self, labels: np.ndarray, combo: list[int], box: tuple[int, int, int, int],
               merged: bool) -> list[tuple[float, float, float, np.ndarray, tuple[int, int]]]:
        """APT minima of one candidate: [(x, y, mse, its mask crop, crop origin)].

        A candidate of one OEM searches a small window around its box's centre
        and gives at most one minimum; a merged blob searches its whole box and
        gives every minimum at least ``m_s`` * 0.8 from a better one.
        """
        s = self.settings
        half_k = self.kernels.shape[1] // 2
        h, w = labels.shape
        if merged:
            sx0, sy0, sx1, sy1 = box[0], box[1], box[2], box[3]
        else:
            cx, cy = (box[0] + box[2]) // 2, (box[1] + box[3]) // 2
            sx0, sy0, sx1, sy1 = cx - s.search_px, cy - s.search_px, cx + s.search_px + 1, cy + s.search_px + 1
        x0, y0 = max(sx0 - half_k, 0), max(sy0 - half_k, 0)
        x1, y1 = min(sx1 + half_k, w), min(sy1 + half_k, h)
        crop = np.isin(labels[y0:y1, x0:x1], combo).astype(np.float32)
        wx0, wy0 = max(sx0 - x0, 0), max(sy0 - y0, 0)
        wx1, wy1 = min(sx1 - x0, crop.shape[1]), min(sy1 - y0, crop.shape[0])
        errors = np.full(crop.shape, np.inf, np.float32)
        errors[wy0:wy1, wx0:wx1] = self._apt_errors(crop, (wx0, wy0, wx1, wy1))
        window = errors[wy0:wy1, wx0:wx1].copy()
        found = []
        spacing = 0.8 * self.diameter_px
        while window.size:
            iy, ix = np.unravel_index(int(np.argmin(window)), window.shape)
            best = float(window[iy, ix])
            if best > s.t_apt_d:
                break
            ey, ex = iy + wy0, ix + wx0
            dx = _parabola_offset(errors, ey, ex, axis=1)
            dy = _parabola_offset(errors, ey, ex, axis=0)
            found.append((ex + dx + x0, ey + dy + y0, best, crop, (x0, y0)))
            if not merged:
                break
            yy, xx = np.ogrid[0:window.shape[0], 0:window.shape[1]]
            window[(yy - iy) ** 2 + (xx - ix) ** 2 < spacing**2] = np.inf
        return found

    def _apt_errors(self, crop: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
        """MSE between the template's APT vector and the crop's at each position of ``window``."""
        half_k = self.kernels.shape[1] // 2
        padded = cv2.copyMakeBorder(crop, half_k, half_k, half_k, half_k, cv2.BORDER_CONSTANT, 0)
        wx0, wy0, wx1, wy1 = window
        positions = (wx1 - wx0) * (wy1 - wy0)
        if positions <= 400:
            # A small window: every patch against every ring at once (one matrix product).
            size = self.kernels.shape[1]
            patches = np.lib.stride_tricks.sliding_window_view(padded, (size, size))
            patches = patches[wy0:wy1, wx0:wx1].reshape(positions, size * size)
            rings = patches @ self.kernels.reshape(len(self.kernels), -1).T
            errors = ((rings - self.template_apt) ** 2).mean(axis=1)
            return errors.reshape(wy1 - wy0, wx1 - wx0).astype(np.float32)
        errors = np.zeros(crop.shape, np.float32)
        for k, kernel in enumerate(self.kernels):
            ring_mean = cv2.filter2D(padded, cv2.CV_32F, kernel, borderType=cv2.BORDER_CONSTANT)
            errors += (ring_mean[half_k:half_k + crop.shape[0], half_k:half_k + crop.shape[1]]
                       - self.template_apt[k]) ** 2
        return errors[wy0:wy1, wx0:wx1] / len(self.kernels)

    def _refine_centre(self, crop: np.ndarray, origin: tuple[int, int], x: float, y: float
                       ) -> tuple[float, float]:
        """Least-squares circle through the teeth's tips near the APT centre (Kasa's fit).

        A damaged part of the rim only removes points; fewer than a quarter of the
        expected tips keep the APT centre.
        """
        contours, _ = cv2.findContours((crop > 0).astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_NONE)
        if not contours:
            return x, y
        points = np.vstack([c.reshape(-1, 2) for c in contours]).astype(np.float64)
        points += np.asarray(origin, float)
        r_out = self.diameter_px / 2
        depth = self.geometry.tooth_depth_um / self.geometry.outer_diameter_um * self.diameter_px
        r = np.hypot(points[:, 0] - x, points[:, 1] - y)
        tips = points[(r >= r_out - 0.6 * depth) & (r <= r_out + 3.0)]
        if len(tips) < 0.25 * 2 * np.pi * r_out * 0.5:
            return x, y
        # x^2 + y^2 = 2 a x + 2 b y + c
        design = np.column_stack([2 * tips[:, 0], 2 * tips[:, 1], np.ones(len(tips))])
        target = (tips**2).sum(axis=1)
        (a, b, _c), *_ = np.linalg.lstsq(design, target, rcond=None)
        if not (np.isfinite(a) and np.isfinite(b)) or np.hypot(a - x, b - y) > self.settings.search_px:
            return x, y
        return float(a), float(b)

    def _orientation(self, crop: np.ndarray, origin: tuple[int, int], x: float, y: float) -> float:
        body = crop > 0
        free = np.ascontiguousarray((~body).astype(np.uint8))
        distance = cv2.distanceTransform(free, cv2.DIST_L2, 3)
        yy, xx = np.mgrid[0:crop.shape[0], 0:crop.shape[1]]
        rel_x, rel_y = xx + origin[0] - x, yy + origin[1] - y
        r = np.hypot(rel_x, rel_y)
        ring = (r >= self.ring_inner_px) & (r <= self.ring_outer_px)
        if not ring.any():
            return 0.0
        scores = np.where(ring, distance, -1.0)
        peak = scores.max()
        # The aperture: the centroid of the ring's pixels near the distance maximum.
        near_peak = ring & (distance >= 0.8 * peak)
        return float(np.arctan2(rel_y[near_peak].mean(), rel_x[near_peak].mean()))

    # ---------------------------------------------------------------- all
    def detect(self, image: np.ndarray) -> list[Detection]:
        """Every OEM found in ``image`` (full-resolution pixel coordinates), best first."""
        binary = self.binarise(image)
        _count, labels, stats, centroids = components_with_stats(binary)
        found: list[tuple[float, float, float, float, tuple[float, ...]]] = []
        for combo, box, merged in self._candidates(stats, centroids):
            for x, y, mse, crop, origin in self._match(labels, combo, box, merged):
                x, y = self._refine_centre(crop, origin, x, y)
                apt = self._apt_at(crop, origin, x, y)
                found.append((mse, x, y, self._orientation(crop, origin, x, y), apt))
        found.sort(key=lambda row: row[:4])
        kept: list[tuple[float, float, float, float, tuple[float, ...]]] = []
        for mse, x, y, theta, apt in found:
            if all(np.hypot(x - k[1], y - k[2]) >= self.diameter_px / 2 for k in kept):
                kept.append((mse, x, y, theta, apt))
        scale = self.settings.scale
        return [Detection((x + 0.5) / scale - 0.5, (y + 0.5) / scale - 0.5, theta, mse, apt)
                for mse, x, y, theta, apt in kept]

    def search_near(self, image: np.ndarray, x_px: float, y_px: float, reach_px: float,
                    avoid_px: np.ndarray | None = None, relax: float = 3.0) -> Detection | None:
        """Track-guided re-detection: the best APT match within ``reach_px`` of a predicted
        centre (full-resolution pixels), or None.

        Unlike :meth:`detect` it does not need the OEM's blobs to form a candidate of the
        right area and size: every dark pixel around the prediction counts, so an OEM whose
        blob merged with debris against its rim or with a structure's edge band is still
        found, at an APT error up to ``relax`` times ``t_apt_d``. Positions within m_s / 2
        of ``avoid_px`` (other OEMs' detections, (k, 2) full-resolution pixels) are skipped.
        """
        s = self.settings
        h, w = image.shape
        # the crop: the search window, the template's reach and the local mean's block around it
        margin = int(np.ceil((reach_px * s.scale + self.apt_radius_px + self.block_px) / s.scale))
        x0, y0 = max(int(x_px) - margin, 0), max(int(y_px) - margin, 0)
        x1, y1 = min(int(x_px) + margin + 1, w), min(int(y_px) + margin + 1, h)
        if x1 - x0 < 2 * self.block_px or y1 - y0 < 2 * self.block_px:
            return None
        crop = self.binarise(image[y0:y1, x0:x1]).astype(np.float32)
        # working pixels of the crop
        cx, cy = (x_px - x0 + 0.5) * s.scale - 0.5, (y_px - y0 + 0.5) * s.scale - 0.5
        reach = reach_px * s.scale
        wx0, wy0 = max(int(cx - reach), 0), max(int(cy - reach), 0)
        wx1 = min(int(cx + reach) + 1, crop.shape[1])
        wy1 = min(int(cy + reach) + 1, crop.shape[0])
        if wx1 <= wx0 or wy1 <= wy0:
            return None
        # the APT only over the window and the template's reach around it
        half = self.kernels.shape[1] // 2
        sx0, sy0 = max(wx0 - half, 0), max(wy0 - half, 0)
        sub = crop[sy0:wy1 + half, sx0:wx1 + half]
        errors = np.full(crop.shape, np.inf, np.float32)
        errors[wy0:wy1, wx0:wx1] = self._apt_errors(sub, (wx0 - sx0, wy0 - sy0, wx1 - sx0,
                                                          wy1 - sy0))
        yy, xx = np.mgrid[0:crop.shape[0], 0:crop.shape[1]]
        errors[np.hypot(xx - cx, yy - cy) > reach] = np.inf
        for u, v in np.asarray(avoid_px if avoid_px is not None else [], float).reshape(-1, 2):
            au, av = (u - x0 + 0.5) * s.scale - 0.5, (v - y0 + 0.5) * s.scale - 0.5
            errors[np.hypot(xx - au, yy - av) < self.diameter_px / 2] = np.inf
        iy, ix = np.unravel_index(int(np.argmin(errors)), errors.shape)
        best = float(errors[iy, ix])
        if not best <= relax * s.t_apt_d:
            return None
        x = float(ix) + _parabola_offset(errors, int(iy), int(ix), axis=1)
        y = float(iy) + _parabola_offset(errors, int(iy), int(ix), axis=0)
        # the OEM cut out of whatever its blob merged with: the dark pixels within its rim
        body = crop * (np.hypot(xx - x, yy - y) <= self.diameter_px / 2 + 1.0)
        x, y = self._refine_centre(body, (0, 0), x, y)
        theta = self._orientation(body, (0, 0), x, y)
        apt = self._apt_at(body, (0, 0), x, y)
        return Detection((x + 0.5) / s.scale - 0.5 + x0, (y + 0.5) / s.scale - 0.5 + y0, theta,
                         best, apt)

    def _apt_at(self, crop: np.ndarray, origin: tuple[int, int], x: float, y: float
                ) -> tuple[float, ...]:
        half = self.kernels.shape[1] // 2
        padded = cv2.copyMakeBorder(crop, half, half, half, half, cv2.BORDER_CONSTANT, 0)
        cx, cy = int(round(x - origin[0])) + half, int(round(y - origin[1])) + half
        window = padded[cy - half:cy + half + 1, cx - half:cx + half + 1]
        if window.shape != self.kernels.shape[1:]:
            return tuple(float(v) for v in self.template_apt)
        return tuple(float(v) for v in (self.kernels * window[None]).sum(axis=(1, 2)))


def _parabola_offset(values: np.ndarray, row: int, col: int, axis: int) -> float:
    """Sub-pixel offset of a minimum from a parabola through it and its two neighbours."""
    if axis == 1:
        if col == 0 or col == values.shape[1] - 1:
            return 0.0
        a, b, c = values[row, col - 1], values[row, col], values[row, col + 1]
    else:
        if row == 0 or row == values.shape[0] - 1:
            return 0.0
        a, b, c = values[row - 1, col], values[row, col], values[row + 1, col]
    if not (np.isfinite(a) and np.isfinite(c)):  # the edge of the searched window
        return 0.0
    curvature = a - 2 * b + c
    if curvature <= 0:
        return 0.0
    return float(np.clip(0.5 * (a - c) / curvature, -0.5, 0.5))
