"""Kinematics (eqs. 1-2, III-H; ~500 Hz): every movable object one step, then the patterns.

Owns the movable-object arrays and advances them in place (it is the only
writer between the other modules' updates, and the 500 Hz loop cannot afford a
copy); shows the OEMs' light patterns through the projector: those inside the
operating space, of OEMs seen and still active. Runs on the control thread and
never waits for another module.
"""

from __future__ import annotations

import copy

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
        return None

    def warm_up(self) -> None:
        """Compile and load the kernel before a wall-clock run, on a copy of the movers: the
        first call costs tens of ms, which the 500 Hz loop cannot lose."""
        self._advance(copy.deepcopy(self.state.movers), 0)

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
