"""Path-finding (III-F1; 2 Hz): replan every active OEM among moving obstacles and the others.

Reads (snapshot): the moving obstacles' discs, the OEMs' observed positions,
each active OEM's destination. Update: the new paths of the OEMs whose task is
still the one planned for (a plan for an OEM that has failed, or whose
destination changed meanwhile, is dropped), and the query counters.
Offloadable: the queries run on a worker in wall-clock time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.engine import Update
from twin.planning.pathfinding import Discs
from twin.state import LoopState


@dataclass(frozen=True)
class PathfindingSnapshot:
    moving: Discs
    oem_xy: np.ndarray
    goals: dict[int, tuple[np.ndarray, str]]  # active OEM -> (destination um, phase)


class PathfindingModule:
    name = "pathfinding"

    def __init__(self, state: LoopState) -> None:
        self.state = state
        self.stale_updates = 0

    def read(self, now_s: float) -> PathfindingSnapshot:
        m = self.state.movers
        n_oems = m.n_oems
        goals = {i: (task.destination_um.copy(), task.phase.value)
                 for i, task in enumerate(self.state.harvest.tasks) if task.active}
        return PathfindingSnapshot(Discs(m.pos[n_oems:].copy(), m.radius[n_oems:].copy()),
                                   self.state.oem_xy.copy(), goals)

    def compute(self, snapshot: PathfindingSnapshot) -> Update:
        pathfinder = self.state.pathfinder
        moving, oem_xy = snapshot.moving, snapshot.oem_xy
        n_oems = len(oem_xy)
        radius = self.state.oem_radius_um
        blocked_moving = pathfinder.blocked_edges(moving)
        # How many OEM discs block each edge, and which edges each OEM blocks: an OEM is
        # not an obstacle to itself.
        blocked_by_oem = [pathfinder.blocked_edge_ids(Discs(oem_xy[k:k + 1], np.array([radius])))
                          for k in range(n_oems)]
        oem_count = np.zeros(len(blocked_moving), np.int64)
        for ids in blocked_by_oem:
            oem_count[ids] += 1
        # Open for OEM i: blocked by no moving obstacle and by no OEM but i itself.
        open_all = ~(blocked_moving | (oem_count > 0))
        plans: dict[int, np.ndarray | None] = {}
        failures: dict[int, str | None] = {}
        for i, (destination, phase) in snapshot.goals.items():
            others = [k for k in range(n_oems) if k != i]
            discs = Discs(np.vstack([moving.xy_um, oem_xy[others]]),
                          np.concatenate([moving.radius_um, np.full(len(others), radius)]))
            own = blocked_by_oem[i]
            open_edges = open_all.copy()
            open_edges[own[(oem_count[own] == 1) & ~blocked_moving[own]]] = True
            plans[i] = pathfinder.plan(oem_xy[i], destination, discs, open_edges)
            if plans[i] is None:
                failures[i] = f"{pathfinder.last_failure}:{phase}"

        def apply() -> None:
            state = self.state
            for i, path in plans.items():
                state.query_count += 1
                if path is None:
                    state.query_failures += 1
                    state.failure_kinds[failures[i]] = state.failure_kinds.get(failures[i], 0) + 1
                    continue
                task = state.harvest.tasks[i]
                if not task.active or not np.array_equal(task.destination_um, snapshot.goals[i][0]):
                    self.stale_updates += 1  # planned for a task that has changed since
                    continue
                state.movers.set_path(i, path)

        return apply

    def step(self, now_s: float) -> Update:
        return self.compute(self.read(now_s))
