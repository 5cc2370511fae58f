"""Yielding: OEMs planned one by one as the paper plans them, and a head-on deadlock resolved
by one OEM stepping aside (``[pathfinding] planner = "yielding"``).

Each OEM first plans with the single-OEM planner around the query's obstacles and the other
OEMs where they stand (the paper's way). An OEM whose query fails is planned again around
the obstacles alone; the OEMs whose discs lie on that free path block it. When two OEMs
block each other (each on the other's free path: a cyclic wait, for example head-on in a
corridor one OEM wide), the one with the higher index yields: it goes to a refuge, the
nearest free point (by path, among ``refuges`` candidates nearest by distance) that keeps
clear of the other's free path, and the other takes its free path once the first is out of
its way (the shortest such start delay, in steps of ``wait_s``). An OEM blocked by
another that it does not block waits where it is (a timed path that starts later: it holds
still until the next replan), so that a yielding OEM stays in its refuge until the way is
open, then goes on. Not complete (a cycle of three or more is left to the stall rules),
but it never plans through another OEM.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from twin.planning.planner import (
    Discs,
    PlanningWorld,
    TimedPath,
    first_conflict_s,
)


def _distance_to_path(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Each point's (k, 2) distance to the polyline ``path`` (m, 2)."""
    a, b = path[:-1], path[1:]
    d = b - a
    length2 = np.maximum((d**2).sum(axis=1), 1e-12)
    rel = points[:, None, :] - a[None, :, :]
    t = np.clip((rel * d[None]).sum(axis=2) / length2[None], 0.0, 1.0)
    nearest = a[None] + t[..., None] * d[None]
    return np.linalg.norm(points[:, None, :] - nearest, axis=2).min(axis=1)


class YieldingPlanner:
    """The paper's one-by-one planning, and one OEM of a head-on pair stepping aside."""

    def __init__(self, single: str = "prm_star", single_options: dict[str, Any] | None = None,
                 refuges: int = 12, reach_um: float = 3000.0, wait_s: float = 0.5,
                 max_delay_s: float = 60.0) -> None:
        from twin.planning.registry import make_single_planner

        if refuges < 1 or reach_um <= 0 or wait_s <= 0:
            raise ValueError(f"yielding: refuges >= 1, reach_um > 0 and wait_s > 0, got "
                             f"{refuges}, {reach_um} and {wait_s}")
        self.single = make_single_planner("yielding", single, single_options)
        self.refuges, self.reach_um, self.wait_s = int(refuges), float(reach_um), float(wait_s)
        self.max_delay_s = float(max_delay_s)
        self.last_failure: str | None = None

    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None:
        self.world = world
        self.single.prepare(world, rng)
        # where an OEM may stand: cell centres with room for it
        step = 3  # every third cell each way: refuges a few pixels apart suffice
        rows, cols = np.nonzero(world.clearance_um[::step, ::step] >= world.radius_um)
        self._free_um = (np.column_stack([cols, rows]) * step + 0.5) * world.resolution_um

    def plan_all(self, starts_um: np.ndarray, goals_um: np.ndarray, obstacles: Discs
                 ) -> list[TimedPath | None]:
        starts, goals = np.asarray(starts_um, float), np.asarray(goals_um, float)
        world = self.world
        n = len(starts)
        separation = world.radius_um + world.oem_disc_radius_um
        speed = world.max_speed_um_s
        self.last_failure = None

        def around_others(i: int, skip: tuple[int, ...] = ()) -> Discs:
            others = [k for k in range(n) if k != i and k not in skip]
            return obstacles.plus(Discs(starts[others], np.full(len(others),
                                                                world.oem_disc_radius_um)))

        paths: list[np.ndarray | None] = [self.single.plan(starts[i], goals[i], around_others(i))
                                          for i in range(n)]
        free: dict[int, np.ndarray | None] = {}
        blockers: dict[int, set[int]] = {}
        for i in (i for i in range(n) if paths[i] is None):
            free[i] = self.single.plan(starts[i], goals[i], obstacles)
            path = free[i]
            if path is None or len(path) < 2:
                blockers[i] = set()
                continue
            others = [k for k in range(n) if k != i]
            near = _distance_to_path(starts[others].reshape(-1, 2), path) < separation
            blockers[i] = {k for k, on in zip(others, near, strict=True) if on}
        timed: list[TimedPath | None] = [None if p is None else TimedPath.at_speed(p, speed)
                                         for p in paths]
        for i in sorted(blockers):
            if timed[i] is not None:  # already given a way by a pair before
                continue
            mutual = sorted(j for j in blockers[i] if i in blockers.get(j, set()))
            if mutual:
                j = mutual[0]
                passer, yielder = min(i, j), max(i, j)
                passer_path = free[passer]
                assert passer_path is not None
                refuge = self._refuge(starts, yielder, passer, passer_path, separation,
                                      around_others(yielder, skip=(passer,)).plus(Discs(
                                          starts[[passer]], np.array([world.oem_disc_radius_um]))))
                if refuge is None:
                    self.last_failure = "no_refuge"
                    continue
                aside = TimedPath.at_speed(refuge, speed)
                timed[yielder] = aside
                # the passer sets off once the yielder will be out of its way
                for delay in np.arange(0.0, self.max_delay_s + 1e-9, self.wait_s):
                    candidate = TimedPath.at_speed(passer_path, speed, float(delay))
                    if first_conflict_s(candidate, aside, separation) is None:
                        timed[passer] = candidate
                        break
                else:
                    timed[passer] = TimedPath.at_speed(passer_path, speed, self.wait_s)
            elif blockers[i]:  # blocked by one that it does not block: wait for the way
                path = free[i]
                assert path is not None
                timed[i] = TimedPath.at_speed(path, speed, self.wait_s)
            else:
                self.last_failure = getattr(self.single, "last_failure", None)
        return timed

    def _refuge(self, starts: np.ndarray, yielder: int, passer: int, passer_path: np.ndarray,
                separation: float, discs: Discs) -> np.ndarray | None:
        """The shortest path from the yielder to a point that keeps ``separation`` (and a
        radius more) from the passer's path and from the passer's goal, or None."""
        start = starts[yielder]
        gap = np.linalg.norm(self._free_um - start, axis=1)
        near = self._free_um[gap <= self.reach_um]
        if len(near) == 0:
            return None
        clear = _distance_to_path(near, passer_path) >= separation + self.world.radius_um
        candidates = near[clear]
        order = np.argsort(np.linalg.norm(candidates - start, axis=1), kind="stable")
        best: tuple[float, np.ndarray | None] = (np.inf, None)
        # candidates spread out: at most one a cell of an OEM's diameter, the nearest first
        taken: list[np.ndarray] = []
        for point in candidates[order]:
            if len(taken) >= self.refuges:
                break
            if any(np.hypot(*(point - t)) < 2 * self.world.radius_um for t in taken):
                continue
            taken.append(point)
            path = self.single.plan(start, point, discs)
            if path is not None:
                length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
                if length < best[0]:
                    best = (length, path)
        return best[1]
