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

Between whole frames, :meth:`OemDetector.detect_in_windows` runs the same steps
in windows around predicted centres only, thresholded against the background
envelope of an earlier whole frame from the same stage position (the closing
removes every OEM from it), which it does not recompute.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np

from scenarios.oem_geometry import CogwheelGeometry
from twin.perception.apt import RingCorrelator, RingCounter, apt_vector, ring_kernels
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
    window_oems: float = 2.0  # detect_in_windows: a window's side, in OEM diameters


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


@dataclass(frozen=True)
class Envelope:
    """A full frame's background envelope at the working scale: a pixel darker than
    ``dark_below`` is an object's. It holds no OEMs, and while the stage stays it
    changes only by the sensor's noise, averaged over an OEM's area."""

    dark_below: np.ndarray  # uint8, working scale
    shape_px: tuple[int, int]  # the full-resolution frame's (height, width)


_Found = tuple[float, float, float, float, tuple[float, ...]]  # mse, x, y, theta, apt (working px)
# working pixels added around a window for the bilateral filter's and the opening's reach
_WINDOW_PAD_PX = 4


def _clusters(near: np.ndarray) -> list[list[int]]:
    """The connected groups of a symmetric boolean adjacency matrix, each in increasing
    order, the groups in the order of their smallest members (scipy's
    ``connected_components`` numbers them so; this avoids its validation, which took
    longer than the search on a detector's few dozen blobs)."""
    group_of = np.full(len(near), -1)
    groups: list[list[int]] = []
    for first in range(len(near)):
        if group_of[first] >= 0:
            continue
        group_of[first] = len(groups)
        members, frontier = [first], [first]
        while frontier:
            for k in map(int, np.flatnonzero(near[frontier.pop()] & (group_of < 0))):
                group_of[k] = len(groups)
                members.append(k)
                frontier.append(k)
        groups.append(sorted(members))
    return groups


def _merge_boxes(boxes: list[tuple[int, int, int, int]]) -> list[tuple[int, int, int, int]]:
    """Overlapping boxes (x0, y0, x1, y1) merged into their bounding boxes until none overlap."""
    merged = sorted(boxes)
    changed = True
    while changed:
        changed = False
        out: list[tuple[int, int, int, int]] = []
        for box in merged:
            for k, other in enumerate(out):
                if box[0] < other[2] and other[0] < box[2] and box[1] < other[3] and other[1] < box[3]:
                    out[k] = (min(box[0], other[0]), min(box[1], other[1]),
                              max(box[2], other[2]), max(box[3], other[3]))
                    changed = True
                    break
            else:
                out.append(box)
        merged = sorted(out)
    return merged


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
        self.ring_counter = RingCounter(self.kernels, self.template_apt)
        self.ring_correlator = RingCorrelator(self.kernels)
        self.block_px = int(self.diameter_px * 1.5) | 1
        # Orientation: the annulus between the chamber and the teeth's roots.
        self.ring_inner_px = geometry.chamber_diameter_um / 2 * px_per_um
        self.ring_outer_px = (geometry.outer_diameter_um / 2 - geometry.tooth_depth_um) * px_per_um

    # ---------------------------------------------------------------- stages
    def binarise(self, image: np.ndarray) -> np.ndarray:
        """The thresholded, opened image T_t at the working scale (uint8 0/1)."""
        return self.binarise_with_envelope(image)[0]

    def binarise_with_envelope(self, image: np.ndarray) -> tuple[np.ndarray, Envelope]:
        """:meth:`binarise`, and the frame's background envelope (for :meth:`detect_in_windows`)."""
        s = self.settings
        smooth = self._smooth(image)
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
        envelope = Envelope(cv2.multiply(local_mean, 1.0 - s.threshold_share), image.shape[:2])
        return self._threshold(smooth, envelope.dark_below), envelope

    def _smooth(self, image: np.ndarray) -> np.ndarray:
        """The frame at the working scale, 8 bits, bilateral-filtered."""
        s = self.settings
        if image.ndim != 2:
            raise ValueError(f"a frame must be a single-channel image, got shape {image.shape}")
        small = cv2.resize(image, None, fx=s.scale, fy=s.scale, interpolation=cv2.INTER_AREA)
        if small.dtype != np.uint8:
            small = cv2.convertScaleAbs(small, alpha=255.0 / (2**self.bit_depth - 1))
        return cv2.bilateralFilter(small, s.bilateral_diameter_px, s.bilateral_sigma_level,
                                   s.bilateral_diameter_px)

    def _threshold(self, smooth: np.ndarray, dark_below: np.ndarray) -> np.ndarray:
        dark = cv2.compare(smooth, dark_below, cv2.CMP_LT)
        binary = (dark > 0).astype(np.uint8)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (self.settings.opening_px,) * 2)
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
        seen_boxes: set[tuple[int, int, int, int]] = set()
        for cluster in _clusters(near):
            members = [keep[k] for k in cluster]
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
        window_labels = labels[y0:y1, x0:x1]
        member = window_labels == combo[0]
        for k in combo[1:]:  # (np.isin's set machinery costs more than a few comparisons)
            member |= window_labels == k
        crop = member.astype(np.float32)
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
        wx0, wy0, wx1, wy1 = window
        if (wx1 - wx0) * (wy1 - wy0) <= 400:  # a small window: count each ring's pixels
            return self.ring_counter.errors(crop, window)
        half_k = self.kernels.shape[1] // 2
        padded = cv2.copyMakeBorder(crop, half_k, half_k, half_k, half_k, cv2.BORDER_CONSTANT, 0)
        ring_means = self.ring_correlator.means(padded, rows_needed=half_k + wy1)
        errors = np.zeros((wy1 - wy0, wx1 - wx0), np.float32)
        for k in range(len(self.kernels)):
            errors += (ring_means[k, half_k + wy0:half_k + wy1, half_k + wx0:half_k + wx1]
                       - self.template_apt[k]) ** 2
        return errors / len(self.kernels)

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
        if not (np.isfinite(x) and np.isfinite(y)):
            return 0.0
        # the ring's pixels lie in its square (a pixel's margin); in raster order, as in the crop
        reach = int(np.ceil(self.ring_outer_px)) + 2
        cx, cy = int(np.floor(x)) - origin[0], int(np.floor(y)) - origin[1]
        bx0, by0 = max(cx - reach, 0), max(cy - reach, 0)
        bx1, by1 = min(cx + reach + 1, crop.shape[1]), min(cy + reach + 1, crop.shape[0])
        if bx1 <= bx0 or by1 <= by0:
            return 0.0
        distance = distance[by0:by1, bx0:bx1]
        # each pixel's offset from the centre, as a row and a column that broadcast (the
        # same element-wise arithmetic as over whole grids)
        rel_x = (np.arange(bx0, bx1) + origin[0] - x)[None, :]
        rel_y = (np.arange(by0, by1) + origin[1] - y)[:, None]
        r = np.hypot(rel_x, rel_y)
        ring = (r >= self.ring_inner_px) & (r <= self.ring_outer_px)
        if not ring.any():
            return 0.0
        scores = np.where(ring, distance, -1.0)
        peak = scores.max()
        # The aperture: the centroid of the ring's pixels near the distance maximum.
        near_peak = ring & (distance >= 0.8 * peak)
        return float(np.arctan2(np.broadcast_to(rel_y, ring.shape)[near_peak].mean(),
                                np.broadcast_to(rel_x, ring.shape)[near_peak].mean()))

    # ---------------------------------------------------------------- all
    def detect(self, image: np.ndarray) -> list[Detection]:
        """Every OEM found in ``image`` (full-resolution pixel coordinates), best first."""
        return self.detect_with_envelope(image)[0]

    def detect_with_envelope(self, image: np.ndarray) -> tuple[list[Detection], Envelope]:
        """:meth:`detect`, and the frame's background envelope (for :meth:`detect_in_windows`)."""
        binary, envelope = self.binarise_with_envelope(image)
        return self._select(self._found_in(binary, (0, 0), None)), envelope

    def detect_in_windows(self, image: np.ndarray, centres_px: np.ndarray, envelope: Envelope
                          ) -> list[Detection]:
        """The OEMs found within about one OEM radius of predicted centres, best first.

        ``centres_px``: (k, 2) full-resolution pixels, e.g. the tracked OEMs' last
        positions. Each is searched in a window of ``window_oems`` diameters (overlapping
        windows are searched as one), against the background ``envelope`` of an earlier
        full frame taken from the same stage position (the envelope holds no OEMs: its
        closing removes them). An OEM in a window is found as :meth:`detect` would find
        it in the whole frame, as long as its blob lies within the window; a detection
        whose centre lies closer than ``m_s / 2`` to a window's inner edge is dropped
        (its blob may be cut there).
        """
        s = self.settings
        if image.ndim != 2:
            raise ValueError(f"a frame must be a single-channel image, got shape {image.shape}")
        if image.shape[:2] != envelope.shape_px:
            raise ValueError(f"the envelope is of a {envelope.shape_px} frame, the frame is "
                             f"{image.shape[:2]}")
        step = int(round(1 / s.scale))  # full pixels per working pixel, 2 at half scale
        if abs(step * s.scale - 1) > 1e-9:
            raise ValueError(f"windowed detection needs a scale of 1 / n, got {s.scale}")
        height, width = envelope.dark_below.shape
        half = s.window_oems * self.diameter_px / 2 + _WINDOW_PAD_PX
        boxes = []
        for u, v in np.asarray(centres_px, float).reshape(-1, 2):
            cx, cy = (u + 0.5) * s.scale - 0.5, (v + 0.5) * s.scale - 0.5
            box = (max(int(np.floor(cx - half)), 0), max(int(np.floor(cy - half)), 0),
                   min(int(np.ceil(cx + half)) + 1, width), min(int(np.ceil(cy + half)) + 1, height))
            if box[2] - box[0] > 2 * _WINDOW_PAD_PX and box[3] - box[1] > 2 * _WINDOW_PAD_PX:
                boxes.append(box)
        inset = self.diameter_px / 2 + _WINDOW_PAD_PX
        found: list[_Found] = []
        for x0, y0, x1, y1 in _merge_boxes(boxes):
            smooth = self._smooth(image[y0 * step:y1 * step, x0 * step:x1 * step])
            binary = self._threshold(smooth, envelope.dark_below[y0:y1, x0:x1])
            # centres allowed: away from the window's edges inside the frame
            valid = (x0 + inset if x0 > 0 else -np.inf, y0 + inset if y0 > 0 else -np.inf,
                     x1 - 1 - inset if x1 < width else np.inf,
                     y1 - 1 - inset if y1 < height else np.inf)
            found.extend(self._found_in(binary, (x0, y0), valid))
        return self._select(found)

    def _found_in(self, binary: np.ndarray, offset: tuple[int, int],
                  valid: tuple[float, float, float, float] | None) -> list[_Found]:
        """Every APT match in a binary image whose origin lies at ``offset`` (working pixels):
        (mse, x, y, theta, apt) in working pixels of the whole frame; with ``valid``
        (x0, y0, x1, y1), only centres within it."""
        _count, labels, stats, centroids = components_with_stats(binary)
        found: list[_Found] = []
        for combo, box, merged in self._candidates(stats, centroids):
            for x, y, mse, crop, origin in self._match(labels, combo, box, merged):
                x, y = self._refine_centre(crop, origin, x, y)
                if valid is not None and not (valid[0] <= x + offset[0] <= valid[2]
                                              and valid[1] <= y + offset[1] <= valid[3]):
                    continue
                apt = self._apt_at(crop, origin, x, y)
                found.append((mse, x + offset[0], y + offset[1], self._orientation(crop, origin, x, y),
                              apt))
        return found

    def _select(self, found: list[_Found]) -> list[Detection]:
        """Best first; a weaker match within m_s / 2 of a better one is dropped; full pixels."""
        found = sorted(found, key=lambda row: row[:4])
        kept: list[_Found] = []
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
