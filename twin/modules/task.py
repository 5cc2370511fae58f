"""The harvesting task (IV; ~8 Hz): pick-ups, releases, parking, and the stall rules.

Reads: the OEMs' observed positions, their paths' remaining lengths, whether
each is inside the projector field. Writes (on the control thread, it is
light): the task board's transitions and failures (:mod:`twin.task`); it ends
the run when no OEM is active.
"""

from __future__ import annotations

import numpy as np

from twin.engine import Scheduler
from twin.state import LoopState
from twin.task import OemTask, Phase, classify_stall


class TaskModule:
    name = "task"

    def __init__(self, state: LoopState, scheduler: Scheduler) -> None:
        self.state = state
        self.scheduler = scheduler
        self.dt_s = 1.0 / state.scenario.modules.task.rate_hz

    def step(self, now_s: float) -> None:
        state = self.state
        sc = state.scenario
        harvest = state.harvest
        for i, task in enumerate(harvest.tasks):
            if not task.active:
                continue
            xy = state.oem_xy[i]
            if task.phase is Phase.TO_TARGET:
                if np.linalg.norm(xy - harvest.targets_xy[task.target]) <= sc.targets.capture_radius_um:
                    harvest.pick_up(i, now_s)
                    harvest.next_after_cargo_change(i, state.oem_xy[i], now_s)
                    continue
            elif task.phase is Phase.TO_DROPOFF:
                if harvest.dropoff.contains(xy):
                    harvest.release(i, now_s)
                    harvest.next_after_cargo_change(i, state.oem_xy[i], now_s)
                    continue
            elif (task.phase is Phase.TO_PARKING
                  and np.linalg.norm(xy - task.destination_um) <= sc.failure.park_tolerance_um
                  and np.hypot(*state.movers.vel[i]) < 0.01 * state.movers.s_max[i]):
                harvest.park(i, now_s)
                # held (areas.parking.hold): the mover stays where it parked, its trap lit
                state.movers.enabled[i] = state.trapped(i)
                state.movers.set_path(i, None)
                state.events.add(now_s, "parked", oem=i, slot=task.slot)
                continue
            self._watch_progress(i, task, now_s)
        if not harvest.any_active:
            state.end_s = now_s
            self.scheduler.finish()

    def _watch_progress(self, i: int, task: OemTask, now_s: float) -> None:
        """Failure rules of :mod:`twin.task`."""
        state = self.state
        if state.inside_field(i):
            state.last_inside_s[i] = now_s
        rules = state.scenario.failure
        remaining = (state.movers.remaining_um(i) if state.movers.path_len[i] > 0
                     else float(np.linalg.norm(state.oem_xy[i] - task.destination_um)))
        if remaining < task.best_remaining_um - rules.progress_um:
            task.best_remaining_um = remaining
            task.last_progress_s = now_s
            task.travelled_since_progress_um = 0.0
            task.outside_since_progress_s = 0.0
            return
        task.travelled_since_progress_um += float(np.hypot(*state.movers.vel[i])) * self.dt_s
        if not state.inside_field(i):
            task.outside_since_progress_s += self.dt_s
        stalled_s = now_s - task.last_progress_s
        outside = task.outside_since_progress_s > 0.5 * stalled_s
        if (outside and stalled_s > rules.fov_wait_timeout_s) or (
                not outside and stalled_s > rules.stall_timeout_s):
            state.fail(i, classify_stall(task, now_s, rules.unstable_travel_um), now_s)


def fail_unfinished(state: LoopState, end_s: float) -> None:
    """At the time limit every unfinished OEM fails by the classification rules."""
    for i, task in enumerate(state.tasks):
        if task.active:
            state.fail(i, classify_stall(task, end_s, state.scenario.failure.unstable_travel_um), end_s)
    if state.end_s is None:
        state.end_s = end_s
