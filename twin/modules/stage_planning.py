"""Stage motion planning (III-G; 0.2 Hz), and the stage moves it makes.

A process rather than a periodic step, because a move blocks: every other
module pauses and the field is off (III-I) until the stage has settled. It
first runs the initial survey (III-I1) when one is needed. Reads: the active
OEMs' paths and waits outside the field, their speeds. Writes: the stage, the
optical axis and operating space (``stage_xy``, ``box``), the stage
generation (observations from before a move are stale) and the pattern
velocities (zero after a move).
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Any

import numpy as np

from hardware.interfaces import PoseSensor, Projector
from twin.engine import Scheduler
from twin.interlock import Fault, SafetyInterlock
from twin.modules.initialisation import Surveys
from twin.modules.kinematics import clear_patterns
from twin.perception.pipeline import VisionPerception
from twin.planning.stage_motion import plan_stage
from twin.state import LoopState


class StagePlanning:
    name = "stage_planning"

    def __init__(self, state: LoopState, scheduler: Scheduler, interlock: SafetyInterlock,
                 projector: Projector, pose_sensor: PoseSensor | None,
                 vision: VisionPerception | None, check_fault: Any = None) -> None:
        self.state = state
        self.scheduler = scheduler
        self.interlock = interlock
        self.projector = projector
        self.pose_sensor = pose_sensor
        self.vision = vision
        self.check_fault = check_fault or (lambda _name: None)
        self.settle_timeout_s = state.scenario.realtime.stage_settle_timeout_s
        self.on_move: Callable[[np.ndarray], None] | None = None  # called as a move starts
        self.surveys = Surveys(state, scheduler, projector, self.settle_move)
        # stage.max_wait_s: the OEM served first, when its service began, and its task's
        # (phase, collected, released) then; it is held in the field until that changes
        self._serving: tuple[int, float, tuple[object, ...]] | None = None

    def settle_move(self, axis_um: np.ndarray) -> Generator[Any, Any, float]:
        """Move the optical axis to ``axis_um`` (map) and wait until the stage has settled;
        returns the move's expected duration (s).

        A stage still busy ``realtime.stage_settle_timeout_s`` after its expected duration
        is a fault.
        """
        duration = self.state.stage.move_to(axis_um)
        started = self.scheduler.now_s()
        yield self.scheduler.wait(duration, priority=0)
        tick_s = 1.0 / self.scheduler.tick_hz
        while self.state.stage.device.is_busy():
            if self.scheduler.now_s() - started > duration + self.settle_timeout_s:
                raise Fault("stage_not_settled", f"the stage is still busy {self.settle_timeout_s} s "
                            f"after its expected {duration:.3f} s move")
            yield self.scheduler.wait(tick_s, priority=0)
        return duration

    def process(self) -> Generator[Any, Any, None]:
        """Stage motion planning (III-G) at its rate; a move pauses all modules, field off."""
        state = self.state
        sc = state.scenario
        period_s = 1.0 / sc.modules.stage_planning.rate_hz
        if self.vision is not None:
            yield from self.surveys.with_vision(self.vision)
            self._start_modules("survey done")
        elif not state.surveyed:
            assert self.pose_sensor is not None
            yield from self.surveys.with_truth(self.pose_sensor)
            self._start_modules("survey done")
        speeds = np.full(state.movers.n_oems, sc.oems.max_speed_mm_s * 1e3)
        k = 0
        while True:
            self.check_fault(self.name)
            target = yield from self.scheduler.compute(self.name, self._planner(speeds))
            if target is not None:
                yield from self._move(target)
            k += 1
            delay_s = k * period_s - self.scheduler.now_s()
            if delay_s <= 0:
                k = int(self.scheduler.now_s() / period_s) + 1
                delay_s = k * period_s - self.scheduler.now_s()
            yield self.scheduler.wait(delay_s, priority=0)

    def _start_modules(self, reason: str) -> None:
        self.interlock.switch_on(reason)
        self.scheduler.paused = False

    def _planner(self, speeds: np.ndarray) -> Any:
        """A snapshot of what the plan reads, and the plan (a function of the snapshot only)."""
        state = self.state
        sc = state.scenario
        paths, path_speeds, waits, oems = [], [], [], []
        now = self.scheduler.now_s()
        for i, task in enumerate(state.harvest.tasks):
            path = state.movers.path_of(i) if task.active else None
            if path is not None:
                paths.append(path)
                path_speeds.append(speeds[i])
                waits.append(now - state.last_inside_s[i])
                oems.append(i)
        serve_first = self._serve_first(oems, waits, now)
        stage_xy = state.stage_xy.copy()
        moving_speed = float(np.hypot(*state.movers.vel[: state.movers.n_oems].T).sum())

        def plan() -> np.ndarray | None:
            return plan_stage(paths, np.asarray(path_speeds), stage_xy, state.space,
                              sc.stage.max_speed_mm_s * 1e3, state.reach_um,
                              sc.stage.candidate_count, sc.stage.min_gain, moving_speed, serve_first,
                              hold=serve_first is not None)

        return plan

    def _serve_first(self, oems: list[int], waits: list[float], now_s: float) -> int | None:
        """stage.max_wait_s: the index (into ``oems``) of the OEM to serve first, or None.

        An OEM that waited longer than max_wait_s outside the field is served, and held in
        the field until its task advances (a new phase, a target collected or released) or
        for max_wait_s again, so that one OEM cannot starve the others in turn.
        """
        max_wait_s = self.state.scenario.stage.max_wait_s
        if max_wait_s <= 0:
            return None
        tasks = self.state.harvest.tasks

        def progress(i: int) -> tuple[object, ...]:
            return tasks[i].phase, tasks[i].collected, tasks[i].released

        if self._serving is not None:
            i, since_s, then = self._serving
            if i in oems and progress(i) == then and now_s - since_s < max_wait_s:
                return oems.index(i)
            self._serving = None
        if waits and max(waits) > max_wait_s:
            k = int(np.argmax(waits))
            self._serving = (oems[k], now_s, progress(oems[k]))
            return k
        return None

    def _move(self, target: np.ndarray) -> Generator[Any, Any, None]:
        """Field off, patterns off, move, settle; then the new field, field on."""
        state = self.state
        now = self.scheduler.now_s()
        self.scheduler.paused = True
        state.stage_generation += 1
        self.interlock.switch_off("stage move")
        clear_patterns(self.projector)
        state.movers.vel[: state.movers.n_oems] = 0.0
        if self.on_move is not None:  # where the axis will be, if the stage gets there exactly
            self.on_move(state.calibration.axis_um(np.asarray(state.stage.odometry_for(target))))
        duration = yield from self.settle_move(target)
        state.stage_xy = state.stage.axis_now_um()
        state.box = state.space.box(state.stage_xy)
        state.stage_moves += 1
        state.events.add(now, "stage_move", to_um=[round(float(v), 3) for v in target],
                         duration_s=round(duration, 6))
        self._start_modules("stage settled")
