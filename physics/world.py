"""The simulated world behind the simulated devices.

``KinematicWorld`` is the paper's simulation (IV-A): an OEM is wherever the
light pattern that holds it is. A pattern holds the OEM whose centre lies
within the pattern's radius when the pattern is shown; with the field off, or
with no pattern over it, an OEM stays put. The world is advanced lazily to the
clock's now whenever a device touches it (light patterns are piecewise
constant between updates, so the kinematic case needs no integration).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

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
        self.patterns_xy_um = np.asarray(xy_um, float).reshape(-1, 2)
        self.patterns_theta_rad = np.asarray(theta_rad, float).reshape(-1)
        self.patterns_radius_um = float(radius_um)
        if not self.field_on or len(self.patterns_xy_um) == 0 or len(self.oem_xy_um) == 0:
            return
        delta = self.oem_xy_um[:, None, :] - self.patterns_xy_um[None, :, :]
        gaps = np.sqrt((delta**2).sum(axis=2))
        nearest_oem = gaps.argmin(axis=0)
        held = gaps[nearest_oem, np.arange(len(nearest_oem))] <= self.patterns_radius_um
        if len(np.unique(nearest_oem[held])) == int(held.sum()):
            # The common case: every pattern holds a distinct OEM.
            oems = nearest_oem[held]
            step = self.patterns_xy_um[held] - self.oem_xy_um[oems]
            self.travelled_um[oems] += np.sqrt((step**2).sum(axis=1))
            self.oem_xy_um[oems] = self.patterns_xy_um[held]
            self.oem_theta_rad[oems] = self.patterns_theta_rad[held]
            return
        # Contested OEMs: the closest pattern wins, each OEM follows one pattern.
        for p in np.argsort(gaps.min(axis=0), kind="stable"):
            oem = int(np.argmin(gaps[:, p]))
            if gaps[oem, p] <= self.patterns_radius_um:
                step = self.patterns_xy_um[p] - self.oem_xy_um[oem]
                self.travelled_um[oem] += float(np.hypot(step[0], step[1]))
                self.oem_xy_um[oem] = self.patterns_xy_um[p]
                self.oem_theta_rad[oem] = self.patterns_theta_rad[p]
                gaps[oem, :] = np.inf

    def set_field(self, on: bool) -> None:
        self.field_on = bool(on)

    def advance_to(self, t_s: float) -> None:
        """Nothing to integrate: OEMs move only when a pattern is shown."""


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
    rows, cols = np.nonzero(labels == largest)
    placed: list[np.ndarray] = [] if existing_xy_um is None else list(existing_xy_um)
    chosen: list[np.ndarray] = []
    for _ in range(count * 400):
        if len(chosen) == count:
            break
        k = int(rng.integers(len(rows)))
        xy = np.array([(cols[k] + 0.5) * resolution_um, (rows[k] + 0.5) * resolution_um])
        if any(b.x0_um <= xy[0] <= b.x1_um and b.y0_um <= xy[1] <= b.y1_um for b in keep_out):
            continue
        if placed and np.min(np.linalg.norm(np.asarray(placed) - xy, axis=1)) < min_gap_um:
            continue
        placed.append(xy)
        chosen.append(xy)
    if len(chosen) < count:
        raise ValueError(f"could place only {len(chosen)} of {count} discs of radius {radius_um} um")
    return np.asarray(chosen).reshape(-1, 2)
