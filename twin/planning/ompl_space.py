"""An OMPL problem over a clearance map, shared by the planners that OMPL runs.

    with OmplSpace(clearance_um, resolution_um, radius_um, discs) as problem:
        problem.setup, problem.info, problem.space       # og.SimpleSetup and its parts
        problem.state(xy_um)                             # an allocated ob.State

States are valid where the clearance is at least ``threshold_um`` (the radius plus what a
motion checked every ``step_um`` may dip between two checked states) and, for every disc,
the distance to its centre at least its reach plus the same margin. Motions are checked
by OMPL's discrete rule in one compiled call (a Python callback per checked state would cost
millions of calls). The context releases every OMPL object on exit, so that none outlives
the interpreter (the bindings would print "leaked instance" lines).
"""

from __future__ import annotations

import math
from types import TracebackType
from typing import Any, Self

import numpy as np

from numerics.compiled import cached_njit
from twin.planning.planner import Discs


@cached_njit(nogil=True)
def state_valid(clearance_um, resolution_um, threshold_um, centres, reach, x, y) -> bool:
    col, row = int(x / resolution_um), int(y / resolution_um)
    if not (0 <= row < clearance_um.shape[0] and 0 <= col < clearance_um.shape[1]
            and clearance_um[row, col] >= threshold_um):
        return False
    for d in range(centres.shape[0]):
        dx, dy = x - centres[d, 0], y - centres[d, 1]
        if dx * dx + dy * dy < reach[d] * reach[d]:
            return False
    return True


@cached_njit(nogil=True)
def motion_valid(clearance_um, resolution_um, threshold_um, centres, reach, longest_segment_um,
                 x1, y1, x2, y2) -> bool:
    """OMPL's DiscreteMotionValidator on a 2-D real vector space, to the bit: the end state,
    then the states at j / n of the way for j = 1 .. n - 1, n = ceil(distance / longest
    valid segment) (its bisection order only decides which invalid state it finds first)."""
    if not state_valid(clearance_um, resolution_um, threshold_um, centres, reach, x2, y2):
        return False
    dx, dy = x1 - x2, y1 - y2
    segments = int(math.ceil(math.sqrt(dx * dx + dy * dy) / longest_segment_um))
    for j in range(1, segments):
        t = float(j) / float(segments)
        if not state_valid(clearance_um, resolution_um, threshold_um, centres, reach,
                           x1 + (x2 - x1) * t, y1 + (y2 - y1) * t):
            return False
    return True


class OmplSpace:
    """A 2-D ``og.SimpleSetup`` over a clearance map with discs (see the module)."""

    def __init__(self, clearance_um: np.ndarray, resolution_um: float, radius_um: float,
                 discs: Discs | None = None) -> None:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_WARN)
        clearance = np.ascontiguousarray(clearance_um, np.float32)
        rows, cols = clearance.shape
        self.size_um = (cols * resolution_um, rows * resolution_um)
        self.step_um = 2.0 * resolution_um
        margin = 0.5 * self.step_um
        self.threshold_um = threshold = radius_um + margin + resolution_um
        discs = Discs.empty() if discs is None else discs
        centres = np.ascontiguousarray(discs.xy_um, float).reshape(-1, 2)
        reach = np.asarray(discs.radius_um, float) + radius_um + margin

        def valid(state: Any) -> bool:
            return state_valid(clearance, resolution_um, threshold, centres, reach, state[0],
                               state[1])

        self.space = ob.RealVectorStateSpace(2)
        self.bounds = ob.RealVectorBounds(2)
        for axis, high in enumerate(self.size_um):
            self.bounds.setLow(axis, 0.0)
            self.bounds.setHigh(axis, high)
        self.space.setBounds(self.bounds)
        self.setup = og.SimpleSetup(self.space)
        self.setup.setStateValidityChecker(valid)
        self.info = self.setup.getSpaceInformation()
        self.info.setStateValidityCheckingResolution(self.step_um / max(self.size_um))
        self.space.setup()
        longest_segment_um = self.space.getLongestValidSegmentLength()

        class GridMotionValidator(ob.MotionValidator):
            def checkMotion(self, s1: Any, s2: Any) -> bool:
                return motion_valid(clearance, resolution_um, threshold, centres, reach,
                                    longest_segment_um, s1[0], s1[1], s2[0], s2[1])

        self.motion_validator = GridMotionValidator(self.info)
        self.info.setMotionValidator(self.motion_validator)
        self.keep: list[Any] = []  # Python objects that OMPL calls back (samplers, ...)
        self._states: list[Any] = []

    def state(self, xy_um: np.ndarray) -> Any:
        state = self.space.allocState()
        state[0], state[1] = float(xy_um[0]), float(xy_um[1])
        self._states.append(state)
        return state

    def __enter__(self) -> Self:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 trace: TracebackType | None) -> None:
        self.release()

    def release(self) -> None:
        """Drop every OMPL object this problem holds (planners first, then the setup)."""
        self.keep.clear()
        self._states.clear()
        for name in ("setup", "motion_validator", "info", "space", "bounds"):
            self.__dict__.pop(name, None)


def seed_ompl(seed: int) -> None:
    """Seed OMPL's generator of generators: every OMPL object made after this draws the same
    numbers for the same seed, whatever ran before in the process (OMPL logs an error when
    generators already exist; it reseeds anyway, which is what is wanted here)."""
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    try:
        ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
    finally:
        ou.setLogLevel(ou.LogLevel.LOG_WARN)
