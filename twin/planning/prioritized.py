"""Prioritized planning with start delays: all OEMs at once from a single-OEM planner.

OEMs take their turn in index order. Each plans with the single-OEM planner around the
query's obstacles, the OEMs before it at their goals (where they will rest) and the OEMs
after it at their starts; then it waits at its start for the shortest delay, in steps of
``delay_step_s`` up to ``max_delay_s``, that keeps it ``radius + oem disc radius`` from every
OEM before it along their timed paths (constant speed ``world.max_speed_um_s``). An OEM
that finds no path, or no delay, gets None and counts as resting at its start for the
OEMs after it. Not complete (no prioritized planner is), but never gives two timed paths
that collide.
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


class PrioritizedPlanner:
    """Prioritized planning with start delays over a single-OEM planner (``single``)."""

    def __init__(self, single: str = "prm_star", single_options: dict[str, Any] | None = None,
                 delay_step_s: float = 0.5, max_delay_s: float = 60.0) -> None:
        from twin.planning.registry import make_single_planner

        if not (delay_step_s > 0 and max_delay_s >= 0):
            raise ValueError(f"prioritized: delay_step_s > 0 and max_delay_s >= 0, got "
                             f"{delay_step_s} and {max_delay_s}")
        self.single = make_single_planner("prioritized", single, single_options)
        self.delay_step_s, self.max_delay_s = float(delay_step_s), float(max_delay_s)
        self.last_failure: str | None = None

    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None:
        self.world = world
        self.single.prepare(world, rng)

    def plan_all(self, starts_um: np.ndarray, goals_um: np.ndarray, obstacles: Discs
                 ) -> list[TimedPath | None]:
        starts, goals = np.asarray(starts_um, float), np.asarray(goals_um, float)
        world = self.world
        separation = world.radius_um + world.oem_disc_radius_um
        speed = world.max_speed_um_s
        rest = starts.copy()  # where each OEM ends up: its goal once planned
        timed: list[TimedPath | None] = []
        self.last_failure = None
        delays = np.arange(0.0, self.max_delay_s + 1e-9, self.delay_step_s)
        for i in range(len(starts)):
            others = np.delete(rest, i, axis=0)
            discs = obstacles.plus(Discs(others, np.full(len(others), world.oem_disc_radius_um)))
            path = self.single.plan(starts[i], goals[i], discs)
            if path is None:
                self.last_failure = getattr(self.single, "last_failure", None)
                timed.append(None)
                continue
            earlier = [p for p in timed if p is not None]
            found = None
            for delay in delays:
                candidate = TimedPath.at_speed(path, speed, float(delay))
                if all(first_conflict_s(candidate, p, separation) is None for p in earlier):
                    found = candidate
                    break
            if found is None:
                self.last_failure = "delay"
            else:
                rest[i] = goals[i]
            timed.append(found)
        return timed
