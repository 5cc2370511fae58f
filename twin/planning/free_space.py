"""Collision checks of straight segments against the clearance map and obstacle discs,
shared by the built-in planners.

    free = FreeSpace(world)
    free.segment_clear(a_um, b_um, discs)        # a disc of world.radius_um swept a -> b
    free.shortcut(path_um, discs)                # greedy visibility shortcut of a polyline

A swept disc is clear of the static map when it never gets closer to an obstacle than its
radius (sphere tracing on the clearance map, exact to half a pixel); an OEM that starts
closer to a wall than ``world.radius_um`` may leave it but not approach it. A segment is
clear of a disc of radius r when it keeps ``world.radius_um + r`` from its centre.
"""

from __future__ import annotations

import math

import numpy as np

from numerics.compiled import cached_njit
from twin.planning.planner import Discs, PlanningWorld
from twin.steering import static_capsule_clear


@cached_njit(nogil=True)
def segment_clear_of_map(clear_map, res, ax, ay, bx, by, radius) -> bool:
    """A disc of ``radius`` swept from (ax, ay) to (bx, by) stays in free space."""
    dx, dy = bx - ax, by - ay
    length = math.hypot(dx, dy)
    if length == 0.0:
        return static_capsule_clear(clear_map, res, math.inf, ax, ay, 1.0, 0.0, 0.0, radius)
    return static_capsule_clear(clear_map, res, math.inf, ax, ay, dx / length, dy / length, length,
                                radius)


@cached_njit(nogil=True)
def disc_reaches_segment(ax, ay, dx, dy, length2, cx, cy, reach) -> bool:
    """The segment from (ax, ay) along (dx, dy) (``length2``: dx^2 + dy^2) passes closer than
    ``reach`` to (cx, cy)."""
    ox, oy = cx - ax, cy - ay
    t = 0.0 if length2 == 0.0 else min(max((ox * dx + oy * dy) / length2, 0.0), 1.0)
    ex, ey = ox - t * dx, oy - t * dy
    return ex * ex + ey * ey < reach * reach


@cached_njit(nogil=True)
def _clear_of_discs(ax, ay, bx, by, centres, reach) -> bool:
    """Segment a-b keeps at least reach[d] from every centre[d]."""
    dx, dy = bx - ax, by - ay
    length2 = dx * dx + dy * dy
    for d in range(centres.shape[0]):
        if disc_reaches_segment(ax, ay, dx, dy, length2, centres[d, 0], centres[d, 1], reach[d]):
            return False
    return True


@cached_njit(nogil=True)
def segments_hit_discs(a: np.ndarray, b: np.ndarray, centres: np.ndarray, reach: np.ndarray
                       ) -> np.ndarray:
    """hit[s] is True if segment a[s]-b[s] passes closer than reach[d] to any centre[d]."""
    hit = np.zeros(a.shape[0], np.bool_)
    for s in range(a.shape[0]):
        hit[s] = not _clear_of_discs(a[s, 0], a[s, 1], b[s, 0], b[s, 1], centres, reach)
    return hit


@cached_njit(nogil=True)
def _segments_clear(clear_map, res, a, b, radius, centres, reach) -> np.ndarray:
    """clear[s]: segment a[s]-b[s] clear of the map (:func:`segment_clear_of_map`) and of the
    discs (not :func:`segments_hit_discs`), in one call."""
    clear = np.empty(a.shape[0], np.bool_)
    for s in range(a.shape[0]):
        clear[s] = segment_clear_of_map(clear_map, res, a[s, 0], a[s, 1], b[s, 0], b[s, 1], radius) \
            and _clear_of_discs(a[s, 0], a[s, 1], b[s, 0], b[s, 1], centres, reach)
    return clear


@cached_njit(nogil=True)
def _one_segment_clear(clear_map, res, ax, ay, bx, by, radius, centres, reach) -> bool:
    """:func:`_segments_clear` of the one segment a-b."""
    return segment_clear_of_map(clear_map, res, ax, ay, bx, by, radius) \
        and _clear_of_discs(ax, ay, bx, by, centres, reach)


@cached_njit(nogil=True)
def _shortcut_kept(clear_map, res, path, first_radius, radius, centres, reach) -> np.ndarray:
    """The vertices that :meth:`FreeSpace.shortcut` keeps (indices into ``path``)."""
    kept = np.zeros(max(path.shape[0], 1), np.int64)
    count = 1
    i = 0
    last = path.shape[0] - 1
    while i < last:
        j = last
        r = first_radius if i == 0 else radius
        while j > i + 1 and not _one_segment_clear(clear_map, res, path[i, 0], path[i, 1],
                                                   path[j, 0], path[j, 1], r, centres, reach):
            j -= 1
        kept[count] = j
        count += 1
        i = j
    return kept[:count].copy()


_NO_CENTRES, _NO_REACH = np.zeros((0, 2)), np.zeros(0)


class FreeSpace:
    """Segment checks for a disc of ``world.radius_um`` on ``world``'s clearance map."""

    def __init__(self, world: PlanningWorld) -> None:
        self.world = world
        self.clearance_um = np.ascontiguousarray(world.clearance_um, np.float32)
        self.resolution_um = float(world.resolution_um)
        self.radius_um = float(world.radius_um)

    def on_map(self, xy_um: np.ndarray) -> bool:
        return self.world.clearance_at(xy_um) > -math.inf

    def end_off_the_map(self, start_um: np.ndarray, goal_um: np.ndarray) -> str | None:
        """"start" or "goal" for the first end off the map (a planner's failure), else None."""
        if not self.on_map(start_um):
            return "start"
        return None if self.on_map(goal_um) else "goal"

    def start_radius(self, start_um: np.ndarray) -> float:
        """The clearance a path from ``start_um`` must keep: the radius, or less for an OEM
        already pushed closer to a wall (``world.start_slack_px`` of slack: it may leave, not
        approach; at one pixel the path keeps what the steering's look-ahead, which reads the
        clearance a pixel short, demands of the OEM there)."""
        slack_um = self.world.start_slack_px * self.resolution_um
        return min(self.radius_um, self.world.clearance_at(start_um) - slack_um)

    def discs_apart_from(self, point_um: np.ndarray, discs: Discs) -> Discs:
        """The discs that a path from ``point_um`` must keep clear of: those that do not
        cover it; of those that do (an OEM inside one may leave it), none with
        ``world.start_near_oems = "leave_freely"``, and with ``"no_closer"`` each OEM disc
        (``Discs.oem``) shrunk to reach the point's distance less the start slack (leave,
        not approach; a wandering cell moves on by itself, so it is left freely)."""
        reach = discs.radius_um + self.radius_um
        distance = np.linalg.norm(discs.xy_um - point_um, axis=1)
        outside = distance >= reach
        if self.world.start_near_oems != "no_closer":
            return Discs(discs.xy_um[outside], discs.radius_um[outside])
        slack_um = self.world.start_slack_px * self.resolution_um
        oem = discs.is_oem()
        radius = np.where(outside, discs.radius_um, distance - slack_um - self.radius_um)
        kept = outside | (oem & (radius + self.radius_um > 0))  # reaching nowhere: no bound
        return Discs(discs.xy_um[kept], radius[kept], oem[kept])

    def segments_clear(self, a: np.ndarray, b: np.ndarray, discs: Discs, static_radius_um: float
                       ) -> np.ndarray:
        """Each segment a[s]-b[s] clear of the map (at ``static_radius_um``) and of the discs
        (bool (k,)), in one compiled call."""
        return _segments_clear(self.clearance_um, self.resolution_um, a, b, static_radius_um,
                               *self._reach_of(discs))

    def segment_clear(self, a: np.ndarray, b: np.ndarray, discs: Discs,
                      static_radius_um: float | None = None) -> bool:
        radius = self.radius_um if static_radius_um is None else static_radius_um
        a, b = np.asarray(a, float), np.asarray(b, float)
        return bool(_one_segment_clear(self.clearance_um, self.resolution_um, float(a[0]),
                                       float(a[1]), float(b[0]), float(b[1]), float(radius),
                                       *self._reach_of(discs)))

    def _reach_of(self, discs: Discs) -> tuple[np.ndarray, np.ndarray]:
        """(centres, reach): the discs as the compiled checks take them."""
        if len(discs.xy_um) == 0:
            return _NO_CENTRES, _NO_REACH
        return np.ascontiguousarray(discs.xy_um, float), discs.radius_um + self.radius_um

    def shortcut(self, path: np.ndarray, discs: Discs) -> np.ndarray:
        """Greedy visibility shortcut: from each kept vertex jump to the farthest visible one.
        The first segment may leave a wall that the start is close to."""
        points = np.ascontiguousarray(path, float)
        if len(points) < 2:
            return path[[0]]
        kept = _shortcut_kept(self.clearance_um, self.resolution_um, points,
                              float(self.start_radius(points[0])), self.radius_um,
                              *self._reach_of(discs))
        return path[kept]
