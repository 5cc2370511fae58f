"""Kinematics (eqs. 1-2, III-H; ~500 Hz): every movable object one step, then the patterns.

Owns the movable-object arrays and advances them in place (it is the only
writer between the other modules' updates, and the 500 Hz loop cannot afford a
copy); shows the OEMs' light patterns through the projector: those inside the
operating space, of OEMs seen and still active (or parked and held:
``areas.parking.hold``). Runs on the control thread and never waits for another module.

In simulated time the scheduler hands it runs of ticks with nothing else due
in between (:meth:`KinematicsModule.step_ticks`): the kernel advances all of
them in one call, the patterns of every tick are mapped to the DMD at once,
and a projector that takes pattern sequences (the simulated rig's) gets them
with each tick's time. The result is that of one step a tick.
"""

from __future__ import annotations

import numpy as np

from hardware.interfaces import PatternSequenceProjector, Projector
from twin.registry import Movers
from twin.state import LoopState
from twin.steering import kinematics_ticks


class KinematicsModule:
    name = "kinematics"

    def __init__(self, state: LoopState, projector: Projector) -> None:
        self.state = state
        self.projector = projector

    def step(self, now_s: float) -> None:
        xy, theta, lit = self._advance(1)
        uv, pattern_theta = self._to_dmd(xy[lit], theta[lit], None)
        self.projector.show_patterns_px(uv, pattern_theta, self.state.pattern_radius_px)

    def step_ticks(self, now_s: float, count: int, period_s: float) -> None:
        """``count`` steps, the first at ``now_s``, one each ``period_s`` (simulated time;
        nothing else runs between them). A projector without pattern sequences gets each
        tick's patterns in turn, all at the first tick's clock: right only for a device that
        does not integrate anything between shows."""
        xy, theta, lit = self._advance(count)
        counts = lit.sum(axis=1)
        uv, pattern_theta = self._to_dmd(xy[lit], theta[lit], counts)
        radius_px = self.state.pattern_radius_px
        if isinstance(self.projector, PatternSequenceProjector):
            times_s = now_s + period_s * np.arange(count)
            self.projector.show_pattern_sequence_px(times_s, counts, uv, pattern_theta, radius_px)
            return
        ends = np.cumsum(counts)
        for start, end in zip(np.concatenate([[0], ends[:-1]]), ends):
            self.projector.show_patterns_px(uv[start:end], pattern_theta[start:end], radius_px)

    @staticmethod
    def warm_up() -> None:
        """Load the compiled kernel before a wall-clock run, on a throw-away mover: the
        first call costs tens of ms, which the 500 Hz loop cannot lose."""
        m = Movers.build(np.zeros((1, 2)), np.zeros(1), (1.0, 1.0, 1.0, 1.0), 1.0, 1.0, True,
                         np.ones((1, 2)), np.zeros(1), np.ones((1, 2)), (1.0, 1.0, 1.0, 1.0))
        kinematics_ticks(1, 0.002, m.pos, m.theta, m.vel, m.omega, m.acc, m.a_max, m.s_max,
                         m.alpha_max, m.omega_max, m.radius, m.kind, m.enabled, m.bounded,
                         np.array([-1e9, -1e9, 1e9, 1e9]), m.allow_reverse, m.paths, m.path_len,
                         m.path_node, m.path_radius, np.full((4, 4), 10.0, np.float32), 1.0,
                         np.inf, np.zeros((2, 1, 3)), 0, 0.0, 0.0, 0.0, np.zeros((1, 1, 2)),
                         np.zeros((1, 1)))

    def _advance(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance ``count`` ticks; the OEMs' poses after each, (count, n, 2) um and
        (count, n) rad, and which of them are lit, (count, n) bool."""
        state = self.state
        m = state.movers
        mo = state.scenario.moving_obstacles
        xy = np.empty((count, m.n_oems, 2))
        theta = np.empty((count, m.n_oems))
        done = 0
        while done < count:  # the wander draws come in blocks: one kernel call per block
            first, taken = state.wander.take(count - done)
            kinematics_ticks(taken, state.dt_s, m.pos, m.theta, m.vel, m.omega, m.acc, m.a_max,
                             m.s_max, m.alpha_max, m.omega_max, m.radius, m.kind, m.enabled,
                             m.bounded, state.box, m.allow_reverse, m.paths, m.path_len, m.path_node,
                             m.path_radius, state.map.clearance_um, state.map.resolution_um,
                             state.map.lipschitz_slack_um, state.wander.block, first,
                             mo.wander_rate, mo.wander_rate * 1e3, mo.wander_strength_mm_s2 * 1e3,
                             xy[done:done + taken], theta[done:done + taken])
            done += taken
        box = state.box
        lit = ((xy[..., 0] >= box[0]) & (xy[..., 0] <= box[2]) & (xy[..., 1] >= box[1])
               & (xy[..., 1] <= box[3]) & state.oem_seen & m.enabled[: m.n_oems])
        return xy, theta, lit

    def _to_dmd(self, xy_um: np.ndarray, theta_rad: np.ndarray, counts: np.ndarray | None
                ) -> tuple[np.ndarray, np.ndarray]:
        state = self.state
        return (state.calibration.map_to_dmd_px(xy_um, state.stage_xy, counts),
                theta_rad - state.dmd_rotation_rad)


def clear_patterns(projector: Projector) -> None:
    """No light pattern at all (before a stage move)."""
    projector.show_patterns_px(np.zeros((0, 2)), np.zeros(0), 0.0)
