"""Stage motion planning (III-G): place the projector field where OEMs can travel most.

n_i is the navigable length of trajectory T_i: the part of T_i, from the OEM
onward, that stays inside the projector operating space S_p at stage position
p_s (zero if the OEM is outside). L = sum n_i; S = L / max_i(n_i / s+_i);
the motion-time correction L1 = L - 2 S0 dt_s with dt_s = d(p0, p1) / s+_stage
and S0 the OEMs' current speed.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OperatingSpace:
    """Half sizes (um) of the operating space S_p around the stage position."""

    half_width_um: float
    half_height_um: float

    def box(self, stage_xy_um: np.ndarray) -> np.ndarray:
        x, y = stage_xy_um
        return np.array([x - self.half_width_um, y - self.half_height_um,
                         x + self.half_width_um, y + self.half_height_um])


def navigable_length_um(path: np.ndarray, box: np.ndarray) -> float:
    """Length of the polyline's prefix inside ``box`` (x0, y0, x1, y1); 0 if it starts outside."""
    x0, y0, x1, y1 = box
    if not (x0 <= path[0, 0] <= x1 and y0 <= path[0, 1] <= y1):
        return 0.0
    total = 0.0
    for a, b in itertools.pairwise(path):
        d = b - a
        # Liang-Barsky: the largest t in [0, 1] with a + t d inside the box.
        t_exit = 1.0
        for p, q in ((-d[0], a[0] - x0), (d[0], x1 - a[0]), (-d[1], a[1] - y0), (d[1], y1 - a[1])):
            if p > 0:
                t_exit = min(t_exit, q / p)
        t_exit = max(t_exit, 0.0)
        total += t_exit * float(np.hypot(d[0], d[1]))
        if t_exit < 1.0:
            break
    return total


@dataclass(frozen=True)
class StageScore:
    navigable_um: float  # L
    average_speed_um_s: float  # S


def score(paths: list[np.ndarray], max_speeds_um_s: np.ndarray, box: np.ndarray) -> StageScore:
    lengths = np.array([navigable_length_um(p, box) for p in paths]) if paths else np.zeros(0)
    total = float(lengths.sum())
    if total <= 0:
        return StageScore(0.0, 0.0)
    slowest_s = float(np.max(lengths / max_speeds_um_s))
    return StageScore(total, total / slowest_s)


def point_along(path: np.ndarray, distance_um: float) -> np.ndarray:
    """The point at arc length ``distance_um`` along the polyline (its end if shorter)."""
    for a, b in itertools.pairwise(path):
        segment = float(np.hypot(*(b - a)))
        if distance_um <= segment and segment > 0:
            return a + (b - a) * (distance_um / segment)
        distance_um -= segment
    return path[-1].copy()


def candidate_positions(paths: list[np.ndarray], space: OperatingSpace, count: int) -> np.ndarray:
    """Sampled stage positions: fields placed ahead of each OEM along its path, and between pairs."""
    reach = min(space.half_width_um, space.half_height_um)
    found: list[np.ndarray] = []
    for path in paths:
        for share in (0.0, 0.5, 0.9):
            found.append(point_along(path, share * reach))
    starts = [p[0] for p in paths]
    for i in range(len(starts)):
        for j in range(i + 1, len(starts)):
            gap = np.abs(starts[i] - starts[j])
            if gap[0] < 1.6 * space.half_width_um and gap[1] < 1.6 * space.half_height_um:
                found.append(0.5 * (starts[i] + starts[j]))
    if not found:
        return np.zeros((0, 2))
    return np.asarray(found)[: max(count, 3 * len(paths))]


def plan_stage(paths: list[np.ndarray], max_speeds_um_s: np.ndarray, stage_xy_um: np.ndarray,
               space: OperatingSpace, stage_speed_um_s: float, limits_um: tuple[float, ...],
               candidate_count: int, min_gain: float, current_speed_um_s: float,
               serve_first: int | None = None, hold: bool = False) -> np.ndarray | None:
    """The stage position to move to, or None to stay (III-G).

    A candidate wins on corrected average speed S1 = L1 / max_i(n_i/s+_i) first;
    failing that, on corrected length L1. It must beat the current position by
    the relative margin ``min_gain``. S0 of the correction is
    ``current_speed_um_s``, the measured speed at which the OEMs travel now (the
    sum of their speeds): a move costs the length they would have travelled
    meanwhile, twice. With ``serve_first`` (an index into
    ``paths``), only fields that serve that OEM are candidates, and the current
    position counts as nothing unless it already serves it; the move's cost in the others'
    travel then never vetoes a field that serves it. With ``hold`` as well, a field that
    serves it is left only for another that serves it too.
    """
    if not paths:
        return None
    current = score(paths, max_speeds_um_s, space.box(stage_xy_um))
    must_move = False
    if serve_first is not None:
        if navigable_length_um(paths[serve_first], space.box(stage_xy_um)) <= 0:
            current, must_move = StageScore(0.0, 0.0), True
        elif not hold:
            serve_first = None
    if serve_first is None:
        candidates = candidate_positions(paths, space, candidate_count)
    else:
        candidates = candidate_positions([paths[serve_first]], space, candidate_count)
    x0, y0, x1, y1 = limits_um
    best_speed: tuple[float, np.ndarray | None] = (current.average_speed_um_s * (1 + min_gain), None)
    best_length: tuple[float, np.ndarray | None] = (current.navigable_um * (1 + min_gain), None)
    for candidate in candidates:
        p = np.array([min(max(candidate[0], x0), x1), min(max(candidate[1], y0), y1)])
        s = score(paths, max_speeds_um_s, space.box(p))
        if s.navigable_um <= 0:
            continue
        if serve_first is not None and navigable_length_um(paths[serve_first], space.box(p)) <= 0:
            continue
        dt_s = float(np.hypot(*(p - stage_xy_um))) / stage_speed_um_s
        corrected = s.navigable_um - 2.0 * current_speed_um_s * dt_s  # L1
        if must_move:
            # the waiting OEM is served however far: the others' lost travel does not veto it
            corrected = max(corrected, 1e-6 * s.navigable_um)
        if corrected <= 0:
            continue
        corrected_speed = s.average_speed_um_s * corrected / s.navigable_um
        if corrected_speed > best_speed[0] + 1e-9:
            best_speed = (corrected_speed, p)
        if corrected > best_length[0] + 1e-9:
            best_length = (corrected, p)
    if best_speed[1] is not None:
        return best_speed[1]
    return best_length[1]
