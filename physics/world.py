"""The simulated world behind the simulated devices.

``KinematicWorld`` is the paper's simulation (IV-A): an OEM is wherever the
light pattern that holds it is. A pattern holds the OEM whose centre lies
within the pattern's radius when the pattern is shown; with the field off, or
with no pattern over it, an OEM stays put. The world is advanced lazily to the
clock's now whenever a device touches it (light patterns are piecewise
constant between updates, so the kinematic case needs no integration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from numerics.compiled import cached_njit
from numerics.pixels import MaskPixels
from physics.device_map import DeviceMap, KeepOut


@dataclass
class KinematicWorld:
    device: DeviceMap
    oem_xy_um: np.ndarray  # (n, 2) true OEM centres, device frame
    oem_theta_rad: np.ndarray  # (n,)
    oem_diameter_um: float
    field_on: bool = True
    patterns_xy_um: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    patterns_theta_rad: np.ndarray = field(default_factory=lambda: np.zeros(0))
    patterns_radius_um: float = 0.0
    travelled_um: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        self.travelled_um = np.zeros(len(self.oem_xy_um))

    def show_patterns(self, xy_um: np.ndarray, theta_rad: np.ndarray, radius_um: float) -> None:
        """Project light patterns (device frame); each captures the OEM under it."""
        xy = np.asarray(xy_um, float).reshape(-1, 2)
        self.show_pattern_sequence(np.zeros(1), np.array([len(xy)]), xy, theta_rad, radius_um)

    def show_pattern_sequence(self, times_s: np.ndarray, counts: np.ndarray, xy_um: np.ndarray,
                              theta_rad: np.ndarray, radius_um: float) -> None:
        """Pattern sets shown one after another (set k: ``counts[k]`` consecutive rows); the
        times do not matter here, as nothing moves between shows."""
        xy = np.ascontiguousarray(xy_um, float).reshape(-1, 2)
        theta = np.ascontiguousarray(theta_rad, float).reshape(-1)
        counts = np.asarray(counts, np.int64)
        if self.field_on and len(self.oem_xy_um):
            _capture_sequence(counts, xy, theta, float(radius_um), self.oem_xy_um,
                              self.oem_theta_rad, self.travelled_um)
        last = len(xy) - int(counts[-1]) if len(counts) else len(xy)
        self.patterns_xy_um = xy[last:].copy()
        self.patterns_theta_rad = theta[last:].copy()
        self.patterns_radius_um = float(radius_um)

    def set_field(self, on: bool) -> None:
        self.field_on = bool(on)

    def advance_to(self, t_s: float) -> None:
        """Nothing to integrate: OEMs move only when a pattern is shown."""


@cached_njit()
def _capture_sequence(counts: np.ndarray, xy: np.ndarray, theta: np.ndarray, radius: float,
                      oem_xy: np.ndarray, oem_theta: np.ndarray, travelled: np.ndarray) -> None:
    start = 0
    for count in counts:
        if count > 0:
            _capture(xy[start:start + count], theta[start:start + count], radius, oem_xy,
                     oem_theta, travelled)
        start += count


@cached_njit()
def _capture(pattern_xy: np.ndarray, pattern_theta: np.ndarray, radius: float, oem_xy: np.ndarray,
             oem_theta: np.ndarray, travelled: np.ndarray) -> None:
    """Each pattern captures the OEM nearest to it within ``radius`` (it jumps to the
    pattern); when two patterns reach for one OEM, the closest pattern wins and each OEM
    follows one pattern."""
    n, c = oem_xy.shape[0], pattern_xy.shape[0]
    gaps = np.empty((n, c))
    for i in range(n):
        for p in range(c):
            dx, dy = oem_xy[i, 0] - pattern_xy[p, 0], oem_xy[i, 1] - pattern_xy[p, 1]
            gaps[i, p] = math.sqrt(dx * dx + dy * dy)
    nearest = np.empty(c, np.int64)
    nearest_gap = np.empty(c)
    taken = np.zeros(n, np.bool_)
    distinct = True
    for p in range(c):
        best = 0
        for i in range(1, n):
            if gaps[i, p] < gaps[best, p]:
                best = i
        nearest[p], nearest_gap[p] = best, gaps[best, p]
        if nearest_gap[p] <= radius:
            distinct = distinct and not taken[best]
            taken[best] = True
    if distinct:  # the common case: every pattern holds a distinct OEM
        for p in range(c):
            if nearest_gap[p] <= radius:
                oem = nearest[p]
                sx, sy = pattern_xy[p, 0] - oem_xy[oem, 0], pattern_xy[p, 1] - oem_xy[oem, 1]
                travelled[oem] += math.sqrt(sx * sx + sy * sy)
                oem_xy[oem, 0], oem_xy[oem, 1] = pattern_xy[p, 0], pattern_xy[p, 1]
                oem_theta[oem] = pattern_theta[p]
        return
    for p in stable_order(nearest_gap):
        oem = 0
        for i in range(1, n):
            if gaps[i, p] < gaps[oem, p]:
                oem = i
        if gaps[oem, p] <= radius:
            sx, sy = pattern_xy[p, 0] - oem_xy[oem, 0], pattern_xy[p, 1] - oem_xy[oem, 1]
            travelled[oem] += math.hypot(sx, sy)
            oem_xy[oem, 0], oem_xy[oem, 1] = pattern_xy[p, 0], pattern_xy[p, 1]
            oem_theta[oem] = pattern_theta[p]
            gaps[oem, :] = np.inf


@cached_njit()
def stable_order(values: np.ndarray) -> np.ndarray:
    """``np.argsort(values, kind="stable")`` of a short 1-D array (ties keep their order).
    An insertion sort: numba compiles numpy's stable argsort in about 1.6 s more, which every
    process pays on a cold cache, for the few patterns of one show."""
    order = np.empty(values.shape[0], np.int64)
    for p in range(values.shape[0]):
        k = p
        while k > 0 and values[order[k - 1]] > values[p]:
            order[k] = order[k - 1]
            k -= 1
        order[k] = p
    return order


def place_discs(
    clearance_um: np.ndarray,
    resolution_um: float,
    count: int,
    radius_um: float,
    keep_out: list[KeepOut],
    rng: np.random.Generator,
    existing_xy_um: np.ndarray | None = None,
    min_gap_um: float = 0.0,
) -> np.ndarray:
    """Sample ``count`` disc centres (um) in free space reachable from the largest free region.

    Raises ValueError when the free space cannot hold them.
    """
    free = (clearance_um >= radius_um + resolution_um).astype(np.uint8)
    labels_count, labels, stats, _ = cv2.connectedComponentsWithStats(free, connectivity=8)
    if labels_count <= 1:
        raise ValueError(f"no free space for discs of radius {radius_um} um")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    pixels = MaskPixels(labels == largest)
    placed: list[np.ndarray] = [] if existing_xy_um is None else list(existing_xy_um)
    chosen: list[np.ndarray] = []
    for _ in range(count * 400):
        if len(chosen) == count:
            break
        row, col = pixels.row_col(int(rng.integers(len(pixels))))
        xy = np.array([(col + 0.5) * resolution_um, (row + 0.5) * resolution_um])
        if any(b.x0_um <= xy[0] <= b.x1_um and b.y0_um <= xy[1] <= b.y1_um for b in keep_out):
            continue
        if placed and np.min(np.linalg.norm(np.asarray(placed) - xy, axis=1)) < min_gap_um:
            continue
        placed.append(xy)
        chosen.append(xy)
    if len(chosen) < count:
        raise ValueError(f"could place only {len(chosen)} of {count} discs of radius {radius_um} um")
    return np.asarray(chosen).reshape(-1, 2)
