"""What every path must satisfy, each promise checked on its own (the planner-testing kit).

    problems = path_violations(path_um, start_um, goal_um, clearance_um, resolution_um,
                               radius_um, obstacles)
    problems = fleet_violations(timed_paths, starts_um, goals_um, world, obstacles)

An empty list: the path starts and ends where asked; every point of it, sampled at a step
of at most a quarter of the OEM radius, lies on the map with a clearance (the map's value
at that pixel) of at least the OEM radius -- or, for an OEM that starts closer to a wall
than that, of at least its clearance at the start (it may leave a wall, not approach one);
every segment keeps at least ``radius_um + r`` from the centre of each obstacle disc of
radius r (exactly, not sampled) that does not already cover the start. For a fleet: each
OEM's path keeps those promises, its times never run backwards, and no two OEMs come
closer than ``world.radius_um + world.oem_disc_radius_um`` at any time.
"""

from __future__ import annotations

import itertools

import numpy as np

from twin.planning.planner import Discs, PlanningWorld, TimedPath, first_conflict_s

_END_TOLERANCE_UM = 1e-6


def path_violations(path_um: np.ndarray | None, start_um: np.ndarray, goal_um: np.ndarray,
                    clearance_um: np.ndarray, resolution_um: float, radius_um: float,
                    obstacles: Discs | None = None) -> list[str]:
    """Each broken promise of ``path_um`` (k, 2) in words; a None path breaks none."""
    if path_um is None:
        return []
    path = np.asarray(path_um, float)
    if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2 or not np.isfinite(path).all():
        return [f"a path is a finite (k >= 2, 2) array, got shape {path.shape}"]
    problems = []
    start, goal = np.asarray(start_um, float), np.asarray(goal_um, float)
    if np.hypot(*(path[0] - start)) > _END_TOLERANCE_UM:
        problems.append(f"starts at {path[0].round(3).tolist()}, not at the start {start.tolist()}")
    if np.hypot(*(path[-1] - goal)) > _END_TOLERANCE_UM:
        problems.append(f"ends at {path[-1].round(3).tolist()}, not at the goal {goal.tolist()}")
    rows, cols = clearance_um.shape

    def clearance(points: np.ndarray) -> np.ndarray:
        c = np.floor(points[:, 0] / resolution_um).astype(int)
        r = np.floor(points[:, 1] / resolution_um).astype(int)
        inside = (0 <= r) & (r < rows) & (0 <= c) & (c < cols)
        out = np.full(len(points), -np.inf)
        out[inside] = clearance_um[r[inside], c[inside]]
        return out

    required = min(radius_um, float(clearance(start.reshape(1, 2))[0]))
    step = radius_um / 4.0
    for k, (a, b) in enumerate(itertools.pairwise(path)):
        n = max(1, int(np.ceil(np.hypot(*(b - a)) / step)))
        points = a + np.linspace(0.0, 1.0, n + 1)[:, None] * (b - a)
        here = clearance(points)
        bad = np.nonzero(here < required)[0]
        if len(bad):
            p = points[bad[0]]
            what = "off the map" if here[bad[0]] == -np.inf else f"clearance {here[bad[0]]:.1f} um"
            problems.append(f"segment {k} passes {p.round(2).tolist()} um: {what}, under the "
                            f"{required:.1f} um it needs")
            break
    if obstacles is not None and len(obstacles):
        problems += _disc_violations(path, start, radius_um, obstacles)
    return problems


def _disc_violations(path: np.ndarray, start: np.ndarray, radius_um: float, obstacles: Discs
                     ) -> list[str]:
    reach = np.asarray(obstacles.radius_um, float) + radius_um
    centres = np.asarray(obstacles.xy_um, float).reshape(-1, 2)
    apart = np.hypot(*(centres - start).T) >= reach
    for k, (a, b) in enumerate(itertools.pairwise(path)):
        d = b - a
        length2 = float(d @ d)
        t = np.zeros(len(centres)) if length2 == 0 else np.clip((centres - a) @ d / length2, 0, 1)
        gaps = np.hypot(*(a + t[:, None] * d - centres).T)
        hit = np.nonzero(apart & (gaps < reach - _END_TOLERANCE_UM))[0]
        if len(hit):
            j = int(hit[0])
            return [(f"segment {k} passes {gaps[j]:.2f} um from the centre of obstacle disc {j} at "
                    f"{centres[j].round(2).tolist()}, under the {reach[j]:.2f} um it needs")]
    return []


def fleet_violations(paths: list[TimedPath | None], starts_um: np.ndarray, goals_um: np.ndarray,
                     world: PlanningWorld, obstacles: Discs | None = None) -> list[str]:
    """Each broken promise of a multi-OEM answer in words (None paths break none, and their
    OEMs rest at their starts)."""
    starts, goals = np.asarray(starts_um, float), np.asarray(goals_um, float)
    if not isinstance(paths, list) or len(paths) != len(starts):
        return [(f"a multi-OEM answer is a list of {len(starts)} paths, got {type(paths).__name__} "
                f"of {len(paths) if hasattr(paths, '__len__') else '?'}")]
    problems = []
    timed = []
    for i, path in enumerate(paths):
        if path is None:
            timed.append(TimedPath(starts[i:i + 1].repeat(2, axis=0), np.zeros(2)))
            continue
        times = np.asarray(path.times_s, float)
        if times.shape != (len(path.points_um),) or np.any(np.diff(times) < 0) or times[0] < 0:
            problems.append(f"OEM {i}: times {times.round(3).tolist()} are not one nondecreasing "
                            f"time >= 0 a point")
            continue
        jumps = (np.diff(times) == 0) & np.any(np.diff(path.points_um, axis=0) != 0, axis=1)
        if jumps.any():
            problems.append(f"OEM {i}: step {int(np.argmax(jumps))} moves in no time")
            continue
        problems += [f"OEM {i}: {p}" for p in path_violations(
            path.points_um, starts[i], goals[i], world.clearance_um, world.resolution_um,
            world.radius_um, obstacles)]
        timed.append(path)
    if problems:
        return problems
    separation = world.radius_um + world.oem_disc_radius_um
    for i, j in itertools.combinations(range(len(timed)), 2):
        at = first_conflict_s(timed[i], timed[j], separation)
        if at is not None:
            gap = np.hypot(*(timed[i].position_at(np.array([at])) - timed[j].position_at(np.array([at])))[0])
            problems.append(f"OEMs {i} and {j} are {gap:.2f} um apart at {at:.3f} s, under the "
                            f"{separation:.2f} um they need")
    return problems
