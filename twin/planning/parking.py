"""Parking slots in an order that never closes the way to an empty one (``areas.parking.order``).

The paper's loop sends an OEM to the nearest free slot. In a parking pocket one OEM wide,
the nearest slot is the pocket's mouth, and an OEM parked there walls in every slot
behind it. Here a slot is given only if, with it and every slot already given occupied
(each a disc that no OEM centre may enter), the OEM can still reach it and every other
free slot stays reachable from where the OEM is: a flood fill over the map's free space
for OEM centres. Among such slots:

* ``"keep_open"``: the nearest wins; a parked OEM closes a disc of two clearance radii.
* ``"deep_first"``, for crowded areas: the one farthest from where OEMs come from (the
  drop-off area's centre) wins, so that the area fills from the back and the last OEMs do
  not thread between rows of parked ones to a far corner; a parked OEM closes a disc of an
  OEM radius and two clearance radii, so that a gap counts as open only where a passing
  OEM keeps the planner's distance with a clearance radius to spare (the diagonal gap
  between slots 500 um apart is then closed); and an OEM standing where no centre may be,
  beside a speck of debris, is filled from the nearest open cell within a clearance radius
  (keep_open finds every slot out of reach there).

If none qualifies, the nearest free slot.
"""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np

SlotChooser = Callable[[np.ndarray, np.ndarray, np.ndarray], int]


def _cell(xy_um: np.ndarray, resolution_um: float, shape: tuple[int, ...]) -> tuple[int, int] | None:
    col, row = int(xy_um[0] // resolution_um), int(xy_um[1] // resolution_um)
    if 0 <= row < shape[0] and 0 <= col < shape[1]:
        return row, col
    return None


def reachable_from(free: np.ndarray, resolution_um: float, start_um: np.ndarray,
                   blocked_um: np.ndarray, blocked_radius_um: float,
                   start_reach_um: float = 0.0) -> np.ndarray:
    """The cells (bool, as ``free``) reachable from ``start_um`` through ``free`` cells
    (8-connected) with discs of ``blocked_radius_um`` around ``blocked_um`` (k, 2) closed.
    A start on a closed cell (an OEM pushed near a speck of debris) starts from the nearest
    open cell within ``start_reach_um`` instead; with none, nothing is reachable."""
    grid = free.astype(np.uint8)
    radius_px = int(np.ceil(blocked_radius_um / resolution_um))
    for x, y in np.asarray(blocked_um, float).reshape(-1, 2):
        centre = (int(x // resolution_um), int(y // resolution_um))
        cv2.circle(grid, centre, radius_px, 0, -1)
    start = _cell(np.asarray(start_um, float), resolution_um, grid.shape)
    if start is not None and not grid[start] and start_reach_um > 0:
        reach = int(np.ceil(start_reach_um / resolution_um))
        r0, c0 = max(start[0] - reach, 0), max(start[1] - reach, 0)
        rows, cols = np.nonzero(grid[r0:start[0] + reach + 1, c0:start[1] + reach + 1])
        gaps = np.hypot(rows + r0 - start[0], cols + c0 - start[1])
        if len(gaps) and gaps.min() <= reach:
            k = int(np.argmin(gaps))  # row-major first of the nearest: deterministic
            start = (int(rows[k] + r0), int(cols[k] + c0))
    if start is None or not grid[start]:
        return np.zeros(free.shape, bool)
    mask = np.zeros((grid.shape[0] + 2, grid.shape[1] + 2), np.uint8)
    cv2.floodFill(grid, mask, (start[1], start[0]), 2, flags=8)
    return grid == 2


def keep_open_chooser(clearance_now: Callable[[], np.ndarray], resolution_um: float,
                      clearance_radius_um: float, slots_xy_um: np.ndarray,
                      deep_from_um: np.ndarray | None = None,
                      closed_radius_um: float | None = None) -> SlotChooser:
    """A chooser ``(free slots, given slots, OEM position) -> slot`` on the map's clearance
    (``clearance_now()``, read at each call: with vision the map grows). A parked OEM closes a
    disc of ``closed_radius_um`` (default two clearance radii) around its slot to the other
    OEMs' centres. Candidates are tried nearest the OEM first, or with ``deep_from_um``
    farthest from that point first."""
    closed = 2 * clearance_radius_um if closed_radius_um is None else closed_radius_um
    # deep_first also starts the fill from the nearest open cell within a clearance radius
    start_reach = 0.0 if deep_from_um is None else clearance_radius_um

    def reaches(region: np.ndarray, xy_um: np.ndarray) -> bool:
        cell = _cell(xy_um, resolution_um, region.shape)
        return cell is not None and bool(region[cell])

    def choose(free: np.ndarray, given: np.ndarray, xy_um: np.ndarray) -> int:
        centres_free = clearance_now() >= clearance_radius_um
        by_distance = free[np.argsort(np.linalg.norm(slots_xy_um[free] - xy_um, axis=1),
                                      kind="stable")]
        candidates = by_distance if deep_from_um is None else free[np.argsort(
            -np.linalg.norm(slots_xy_um[free] - deep_from_um, axis=1), kind="stable")]
        now = reachable_from(centres_free, resolution_um, xy_um, slots_xy_um[given], closed,
                             start_reach)
        for slot in map(int, candidates):
            if not reaches(now, slots_xy_um[slot]):
                continue
            after = reachable_from(centres_free, resolution_um, xy_um,
                                   slots_xy_um[np.append(given, slot)], closed, start_reach)
            if all(reaches(after, slots_xy_um[other]) for other in by_distance if other != slot):
                return slot
        return int(by_distance[0])

    return choose
