"""Path-finding (III-F1; 2 Hz): replan every active OEM among moving obstacles and the others.

Reads (snapshot): the moving obstacles' discs, the OEMs' observed positions,
each active OEM's destination. The scenario's planner (``twin/planning/registry.py``)
answers: one query an active OEM for a single-OEM planner (the others are discs), one
query for all of them for a multi-OEM planner. Update: the new paths of the OEMs whose task is
still the one planned for (a plan for an OEM that has failed, or whose
destination changed meanwhile, is dropped), and the query counters.
Offloadable: the queries run on a worker in wall-clock time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.engine import Update
from twin.planning.planner import Discs, MultiOEMPlanner, SingleOEMPlanner
from twin.planning.registry import PlannerError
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
        planner = self.state.planner
        reasons: dict[int, str] = {}  # why each failed query failed, read right after it
        if isinstance(planner, MultiOEMPlanner):
            plans = self._plan_together(planner, snapshot, reasons)
        else:
            plans = self._plan_each(planner, snapshot, reasons)
        failures = {i: f"{reasons.get(i, 'none')}:{snapshot.goals[i][1]}"
                    for i, path in plans.items() if path is None}

        def apply() -> None:
            state = self.state
            for i, path in plans.items():
                state.query_count += 1
                if path is None:
                    state.query_failures += 1
                    state.failure_reasons[failures[i]] = state.failure_reasons.get(failures[i], 0) + 1
                    continue
                task = state.harvest.tasks[i]
                if not task.active or not np.array_equal(task.destination_um, snapshot.goals[i][0]):
                    self.stale_updates += 1  # planned for a task that has changed since
                    continue
                state.movers.set_path(i, None if len(path) == 0 else path)

        return apply

    def _others(self, snapshot: PathfindingSnapshot, oems: list[int]) -> Discs:
        radius = self.state.oem_radius_um
        xy = snapshot.oem_xy[oems].reshape(-1, 2)
        return snapshot.moving.plus(Discs(xy, np.full(len(xy), radius), np.ones(len(xy), bool)))

    def _plan_each(self, planner: SingleOEMPlanner, snapshot: PathfindingSnapshot,
                   reasons: dict[int, str]) -> dict[int, np.ndarray | None]:
        """Each active OEM among the moving obstacles and the other OEMs."""
        everyone = self._others(snapshot, list(range(len(snapshot.oem_xy))))
        oem_rows = len(snapshot.moving)  # the OEMs' discs follow the moving obstacles'
        plans: dict[int, np.ndarray | None] = {}
        for i, (destination, _) in snapshot.goals.items():
            others = np.ones(len(everyone), bool)
            others[oem_rows + i] = False
            discs = Discs(everyone.xy_um[others], everyone.radius_um[others],
                          everyone.is_oem()[others])
            plans[i] = checked_path(planner.plan(snapshot.oem_xy[i], destination, discs),
                                    snapshot.oem_xy[i], destination)
            if plans[i] is None:
                reasons[i] = getattr(planner, "last_failure", None) or "none"
        return plans

    def _plan_together(self, planner: MultiOEMPlanner, snapshot: PathfindingSnapshot,
                       reasons: dict[int, str]) -> dict[int, np.ndarray | None]:
        """The active OEMs at once, among the moving obstacles and the inactive OEMs. An OEM
        that its timed path makes wait holds still (an empty path) until a later replan."""
        active = sorted(snapshot.goals)
        resting = [k for k in range(len(snapshot.oem_xy)) if k not in snapshot.goals]
        starts = snapshot.oem_xy[active].reshape(-1, 2)
        goals = np.array([snapshot.goals[i][0] for i in active]).reshape(-1, 2)
        timed = planner.plan_all(starts, goals, self._others(snapshot, resting))
        if not isinstance(timed, list) or len(timed) != len(active):
            raise PlannerError(f"{type(planner).__name__}.plan_all returned "
                               f"{type(timed).__name__}, not a list of {len(active)} paths")
        plans: dict[int, np.ndarray | None] = {}
        for k, i in enumerate(active):
            path = timed[k]
            if path is None:
                plans[i] = None
                reasons[i] = getattr(planner, "last_failure", None) or "none"
            elif path.times_s[0] > 0.0:
                plans[i] = np.zeros((0, 2))
            else:
                plans[i] = checked_path(path.points_um, starts[k], goals[k])
        return plans

    def step(self, now_s: float) -> Update:
        return self.compute(self.read(now_s))


def checked_path(path: object, start_um: np.ndarray, goal_um: np.ndarray) -> np.ndarray | None:
    """A planner's answer as the loop takes it: None, or a finite (k >= 2, 2) float array
    (anything else is a :class:`PlannerError`, never a silent wrong move)."""
    if path is None:
        return None
    array = np.asarray(path, float)
    if array.ndim != 2 or array.shape[1] != 2 or len(array) < 2 or not np.isfinite(array).all():
        raise PlannerError(f"a planner returned a path of shape {array.shape} from "
                           f"{np.round(start_um, 1).tolist()} to {np.round(goal_um, 1).tolist()}; "
                           f"a path is a finite (k >= 2, 2) array in um, or None")
    return array
