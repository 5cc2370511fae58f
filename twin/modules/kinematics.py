"""Kinematics (eqs. 1-2, III-H; ~500 Hz): every movable object one step, then the patterns.

Owns the movable-object arrays and advances them in place (it is the only
writer between the other modules' updates, and the 500 Hz loop cannot afford a
copy); shows the OEMs' light patterns through the projector: those inside the
operating space, of OEMs seen and still active. Runs on the control thread and
never waits for another module.
"""

from __future__ import annotations

import numpy as np

from hardware.interfaces import Projector
from twin.registry import Movers
from twin.state import LoopState
from twin.steering import kinematics_step


class KinematicsModule:
    name = "kinematics"

    def __init__(self, state: LoopState, projector: Projector) -> None:
        self.state = state
        self.projector = projector

    def step(self, now_s: float) -> None:
        self._advance(self.state.movers, self.state.wander.next_index())
        self.show_patterns()

    @staticmethod
    def warm_up() -> None:
        """Load the compiled kernel before a wall-clock run, on two throw-away movers: the
        first call costs tens of ms, which the 500 Hz loop cannot lose."""
        m = Movers.build(np.zeros((1, 2)), np.zeros(1), (1.0, 1.0, 1.0, 1.0), 1.0, 1.0, True,
                         np.ones((1, 2)), np.zeros(1), np.ones((1, 2)), (1.0, 1.0, 1.0, 1.0))
        kinematics_step(0.002, m.pos, m.theta, m.vel, m.omega, m.acc, m.a_max, m.s_max,
                        m.alpha_max, m.omega_max, m.radius, m.kind, m.enabled, m.bounded,
                        np.array([-1e9, -1e9, 1e9, 1e9]), m.allow_reverse, m.paths, m.path_len,
                        m.path_node, m.path_radius, np.full((4, 4), 10.0, np.float32), 1.0,
                        np.zeros((2, 1, 3)), 0, 0.0, 0.0, 0.0, m.travelled)

    def _advance(self, m: Movers, index: int) -> None:
        state = self.state
        mo = state.scenario.moving_obstacles
        kinematics_step(state.dt_s, m.pos, m.theta, m.vel, m.omega, m.acc, m.a_max, m.s_max,
                        m.alpha_max, m.omega_max, m.radius, m.kind, m.enabled, m.bounded, state.box,
                        m.allow_reverse, m.paths, m.path_len, m.path_node, m.path_radius,
                        state.map.clearance_um, state.map.resolution_um, state.wander.block, index,
                        mo.wander_rate, mo.wander_rate * 1e3, mo.wander_strength_mm_s2 * 1e3,
                        m.travelled)

    def show_patterns(self) -> None:
        state = self.state
        m = state.movers
        xy = m.pos[: m.n_oems]
        box = state.box
        lit = ((xy[:, 0] >= box[0]) & (xy[:, 0] <= box[2]) & (xy[:, 1] >= box[1])
               & (xy[:, 1] <= box[3]) & state.oem_seen & m.enabled[: m.n_oems])
        uv = state.calibration.map_to_dmd_px(xy[lit], state.stage_xy)
        self.projector.show_patterns_px(uv, m.theta[: m.n_oems][lit] - state.dmd_rotation_rad,
                                        state.pattern_radius_px)


def clear_patterns(projector: Projector) -> None:
    """No light pattern at all (before a stage move)."""
    projector.show_patterns_px(np.zeros((0, 2)), np.zeros(0), 0.0)
