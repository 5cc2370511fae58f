"""A stateful test of the whole control loop: hypothesis drives the twin, injecting what
happens on a rig between steps, and checks the loop's promises after every step.

    from twin.testing.loop_machine import loop_machine
    TestLoop = loop_machine("smoke", planner="grid_astar").TestCase   # None: drawn scenarios
    TestLoop.settings = settings(max_examples=5, stateful_step_count=8, deadline=None)

Rules (each a thing that happens on a real rig): the loop runs on for a while; a moving
obstacle lands on an OEM's path; a target is removed; an OEM fails; the stage is
commanded to a new field; the planner's next queries time out (they give no path).
Invariants, after every rule: no OEM inside a static obstacle, every mover within its
maximum speed and acceleration, and the field never on while the stage moves (checked at
every command the loop sends to the field generator and the stage, not only between
steps). At the end the loop runs to its finish or time limit and every OEM has an
outcome: parked, or failed with one of the documented causes. A failure shrinks to the
shortest sequence of these events that still breaks a promise, printed as a replayable
program.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import reject
from hypothesis import strategies as st
from hypothesis.stateful import (
    RuleBasedStateMachine,
    initialize,
    invariant,
    precondition,
    rule,
)

from analysis.metrics import FAILURE_CAUSES
from scenarios import Scenario, load_scenario
from twin.planning.planner import Discs
from twin.testing.strategies import small_scenarios

_SPEED_SLACK = 1e-6  # um/s and um/s^2 of float rounding


class _TimingOut:
    """The scenario's planner, whose next ``count`` queries time out (no path)."""

    def __init__(self, planner: Any) -> None:
        self.planner = planner
        self.count = 0
        self.last_failure: str | None = None

    def prepare(self, world: Any, rng: Any) -> None:
        self.planner.prepare(world, rng)

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
        if self.count > 0:
            self.count -= 1
            self.last_failure = "timeout"
            return None
        path = self.planner.plan(start_um, goal_um, obstacles)
        self.last_failure = getattr(self.planner, "last_failure", None)
        return path


def loop_machine(scenario: str | Scenario | None = "smoke", planner: str | None = None,
                 seed: int | None = 0, time_limit_s: float = 120.0
                 ) -> type[RuleBasedStateMachine]:
    """The state machine class for ``scenario`` (a name, a file, a Scenario, or None: one
    drawn by :func:`small_scenarios` each program) and ``seed`` (None: drawn), run with
    ``planner`` (default: the scenario's), ground-truth perception, ``time_limit_s``."""
    fixed = load_scenario(scenario) if isinstance(scenario, str) else scenario
    scenarios = st.just(fixed) if fixed is not None else small_scenarios()
    seeds = st.just(seed) if seed is not None else st.integers(0, 1000)

    def prepared(base: Scenario) -> Scenario:
        config = base.pathfinding if planner is None else base.pathfinding.model_copy(
            update={"planner": planner})
        return base.model_copy(update={"pathfinding": config, "perception": "truth",
                                       "time_limit_s": time_limit_s})

    class LoopMachine(RuleBasedStateMachine):
        @initialize(drawn=scenarios, run_seed=seeds)
        def assemble_the_loop(self, drawn: Scenario, run_seed: int) -> None:
            from scenarios import ScenarioError
            from twin.run import assemble

            try:
                assembled = assemble(prepared(drawn), run_seed)
            except ScenarioError:  # this seed's device cannot hold what the scenario asks
                reject()
            self.scheduler, self.rig, self.controller, _, _ = assembled
            self.state = self.controller.state
            self.broken: list[str] = []
            self._spy_on_devices()
            self.scheduler.run(0.5)  # the survey and the first plans
            self.state.planner = self.timing_out = _TimingOut(self.state.planner)
            self.finished = False

        # ---- spies on what the loop commands ----
        def _spy_on_devices(self) -> None:
            stage, field = self.controller.devices.stage, self.controller.devices.field
            set_output, set_position = field.set_output, stage.set_position_um
            machine = self

            def field_set_output(on: bool) -> None:
                if on and stage.is_busy():
                    machine.broken.append(f"field switched on at {machine.scheduler.now_s():.3f} s "
                                          "while the stage moves")
                set_output(on)

            def stage_set_position(x_um: float, y_um: float) -> float:
                if field.get_output():
                    machine.broken.append(f"stage commanded at {machine.scheduler.now_s():.3f} s "
                                          "with the field on")
                return set_position(x_um, y_um)

            field.set_output = field_set_output  # type: ignore[method-assign]
            stage.set_position_um = stage_set_position  # type: ignore[method-assign]

        def _active(self) -> list[int]:
            return [i for i, task in enumerate(self.state.harvest.tasks) if task.active]

        # ---- rules: what happens on a rig ----
        @rule(seconds=st.sampled_from([0.5, 2.0, 5.0]))
        def run_on(self, seconds: float) -> None:
            if self.finished:  # every OEM has an outcome: time goes on, the loop is done
                return
            self.scheduler.run(seconds)
            self.finished = self.scheduler.finished.triggered

        @precondition(lambda self: not self.finished and self._active())
        @rule(data=st.data())
        def obstacle_lands_on_a_path(self, data: st.DataObject) -> None:
            movers = self.state.movers
            if movers.n_oems == len(movers.pos):
                return  # no moving obstacles in this scenario
            oem = data.draw(st.sampled_from(self._active()), label="oem")
            path = movers.path_of(oem)
            if path is None or len(path) < 2:
                return
            share = data.draw(st.floats(0.2, 0.8), label="share of the way")
            lands_on = path[0] + share * (path[-1] - path[0])
            obstacle = data.draw(st.integers(movers.n_oems, len(movers.pos) - 1), label="obstacle")
            movers.pos[obstacle] = lands_on
            movers.vel[obstacle] = 0.0

        @precondition(lambda self: not self.finished)
        @rule(data=st.data())
        def a_target_is_removed(self, data: st.DataObject) -> None:
            harvest = self.state.harvest
            target = data.draw(st.integers(0, len(harvest.targets_xy) - 1), label="target")
            harvest.remove_target(target, self.state.oem_xy, self.scheduler.now_s())

        @precondition(lambda self: not self.finished and self._active())
        @rule(data=st.data())
        def an_oem_fails(self, data: st.DataObject) -> None:
            oem = data.draw(st.sampled_from(self._active()), label="oem")
            self.state.fail(oem, "unstable_path_planning", self.scheduler.now_s())

        @precondition(lambda self: not self.finished and not self.scheduler.paused)
        @rule(data=st.data())
        def the_stage_is_commanded(self, data: st.DataObject) -> None:
            x0, y0, x1, y1 = self.state.reach_um
            # inside the reach's bounding box by a tenth: its corners may be off a rotated stage
            u = data.draw(st.floats(0.1, 0.9), label="x share of the reach")
            v = data.draw(st.floats(0.1, 0.9), label="y share of the reach")
            target = np.array([x0 + u * (x1 - x0), y0 + v * (y1 - y0)])
            self.scheduler.env.process(self.controller.stage_planning._move(target))

        @precondition(lambda self: not self.finished)
        @rule(queries=st.integers(1, 6))
        def planner_queries_time_out(self, queries: int) -> None:
            self.timing_out.count = queries

        # ---- invariants ----
        @invariant()
        def no_broken_command(self) -> None:
            assert not self.broken, self.broken[0]

        @invariant()
        def no_oem_inside_a_static_obstacle(self) -> None:
            m, lm = self.state.movers, self.state.map
            n = m.n_oems
            clearance = lm.clearance_at(m.pos[:n])
            # the steering reads the map to a pixel and may leave a wall it was pushed against
            inside = np.nonzero(clearance < m.radius[:n] - 2 * lm.resolution_um)[0]
            assert len(inside) == 0, (f"OEM {int(inside[0])} at {m.pos[inside[0]].round(2)} um "
                                      f"has clearance {clearance[inside[0]]:.1f} um")

        @invariant()
        def speeds_and_accelerations_within_their_maxima(self) -> None:
            m = self.state.movers
            speed = np.hypot(*m.vel.T)
            acceleration = np.hypot(*m.acc.T)
            fast = np.nonzero(speed > m.s_max + _SPEED_SLACK)[0]
            assert len(fast) == 0, f"mover {fast[0]} at {speed[fast[0]]:.3f} um/s"
            harsh = np.nonzero(acceleration > m.a_max + _SPEED_SLACK)[0]
            assert len(harsh) == 0, f"mover {harsh[0]} at {acceleration[harsh[0]]:.3f} um/s^2"

        def teardown(self) -> None:
            if not hasattr(self, "controller"):
                return  # the program was rejected before the loop was assembled
            try:
                if not self.finished:
                    self.scheduler.run(max(time_limit_s - self.scheduler.now_s(), 0.5))
                self.controller.finalise(self.scheduler.now_s())
                for i, task in enumerate(self.state.harvest.tasks):
                    assert not task.active, f"OEM {i} has no outcome at the end"
                    if task.phase.value == "failed":
                        assert task.failure_cause in FAILURE_CAUSES, (
                            f"OEM {i} failed for {task.failure_cause!r}, not a documented cause")
                assert not self.broken, self.broken[0]
            finally:
                self.controller.interlock.shutdown()
                self.controller.close()

    return LoopMachine
