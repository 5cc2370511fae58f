"""What a path planner is to oemtwin: a single-OEM and a multi-OEM interface.

    class MyPlanner:                       # one OEM at a time
        def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None: ...
        def plan(self, start_um, goal_um, obstacles: Discs) -> np.ndarray | None: ...

    class MyFleetPlanner:                  # all OEMs at once
        def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None: ...
        def plan_all(self, starts_um, goals_um, obstacles: Discs) -> list[TimedPath | None]: ...

``prepare`` runs once a run, off the control loop, on the run's clearance map; ``rng`` is
the run's own stream for the planner (a planner that draws from anything else -- numpy's
global generator, OMPL's, the clock -- breaks the determinism the kit checks). A query
answers within the control loop's period; its moving obstacles are discs.

What a path promises (``twin/testing/invariants.py`` checks each one): it is a finite
(k >= 2, 2) array in um that starts at the start and ends at the goal; every point of it
lies on the map with a clearance of at least ``world.radius_um`` (or, from a start closer
to a wall than that, no less than the start's); it keeps ``world.radius_um + r`` from the
centre of every obstacle disc of radius r that does not already cover the start. None means
"no path found". After a None a planner may name why in ``last_failure`` (a short word:
"start", "goal", "graph", ...); the run record counts failures by it.

Constructors take keyword options only (a scenario's ``[pathfinding] planner_options``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Discs:
    """Obstacle discs seen by a planner: centres (n, 2) um and radii (n,) um; ``oem`` (n,)
    bool marks the discs that are the loop's other OEMs (None: none is), the rest being
    cells and debris that wander."""

    xy_um: np.ndarray
    radius_um: np.ndarray
    oem: np.ndarray | None = None

    @staticmethod
    def empty() -> Discs:
        return Discs(np.zeros((0, 2)), np.zeros(0))

    def __len__(self) -> int:
        return len(self.xy_um)

    def is_oem(self) -> np.ndarray:
        """(n,) bool: which discs are OEMs."""
        return np.zeros(len(self.xy_um), bool) if self.oem is None else np.asarray(self.oem, bool)

    def plus(self, other: Discs) -> Discs:
        oem = None if self.oem is None and other.oem is None else np.concatenate(
            [self.is_oem(), other.is_oem()])
        return Discs(np.vstack([self.xy_um, other.xy_um]),
                     np.concatenate([self.radius_um, other.radius_um]), oem)


@dataclass(frozen=True)
class PlanningWorld:
    """The static world of one run, as every planner sees it.

    ``clearance_um[row, col]``: distance (um) from pixel (row, col) to the nearest static
    obstacle; pixel (row, col) covers x in [col, col + 1) * resolution_um and y likewise.
    ``radius_um``: how far a path keeps from static obstacles (the OEM with its light
    pattern). ``oem_disc_radius_um``: the disc that an OEM is to the others (the
    multi-OEM interface keeps two OEMs ``radius_um + oem_disc_radius_um`` apart).
    ``max_speed_um_s``: what a multi-OEM planner may assume for its timing.
    ``start_slack_px``: how much nearer to a wall than its start a path from an OEM already
    closer than ``radius_um`` may go (pixels of the map). ``start_near_oems``: how a path
    treats the discs that already cover its start (``FreeSpace.discs_apart_from``).
    """

    clearance_um: np.ndarray
    resolution_um: float
    radius_um: float
    oem_disc_radius_um: float = -1.0  # below zero: radius_um
    max_speed_um_s: float = 100.0
    start_slack_px: float = 2.0
    start_near_oems: str = "leave_freely"  # or "no_closer"

    def __post_init__(self) -> None:
        if self.oem_disc_radius_um < 0:
            object.__setattr__(self, "oem_disc_radius_um", self.radius_um)
        if self.clearance_um.ndim != 2 or self.resolution_um <= 0 or self.radius_um <= 0:
            raise ValueError(f"a planning world needs a 2-D clearance map, a positive resolution "
                             f"and radius; got shape {self.clearance_um.shape}, "
                             f"{self.resolution_um} um, {self.radius_um} um")

    @property
    def size_um(self) -> tuple[float, float]:
        rows, cols = self.clearance_um.shape
        return cols * self.resolution_um, rows * self.resolution_um

    def clearance_at(self, xy_um: np.ndarray) -> float:
        """The map's clearance at a point (um); -inf off the map."""
        col = math.floor(float(xy_um[0]) / self.resolution_um)
        row = math.floor(float(xy_um[1]) / self.resolution_um)
        rows, cols = self.clearance_um.shape
        if not (0 <= row < rows and 0 <= col < cols):
            return -math.inf
        return float(self.clearance_um[row, col])


@dataclass(frozen=True)
class TimedPath:
    """A path with times: the OEM waits at ``points_um[0]`` until ``times_s[0]``, moves
    linearly between consecutive points, and stays at the last point after ``times_s[-1]``.
    ``times_s`` is nondecreasing, in s from the query."""

    points_um: np.ndarray
    times_s: np.ndarray

    def position_at(self, t_s: np.ndarray) -> np.ndarray:
        """Positions (m, 2) um at times ``t_s`` (m,)."""
        t = np.asarray(t_s, float)
        return np.stack([np.interp(t, self.times_s, self.points_um[:, 0]),
                         np.interp(t, self.times_s, self.points_um[:, 1])], axis=1)

    @staticmethod
    def at_speed(points_um: np.ndarray, speed_um_s: float, start_s: float = 0.0) -> TimedPath:
        """``points_um`` travelled at a constant speed after waiting until ``start_s``."""
        if speed_um_s <= 0:
            raise ValueError(f"a speed is positive, got {speed_um_s} um/s")
        points = np.asarray(points_um, float)
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        return TimedPath(points, start_s + np.concatenate([[0.0], np.cumsum(steps)]) / speed_um_s)


def first_conflict_s(a: TimedPath, b: TimedPath, separation_um: float) -> float | None:
    """The first time (s) at which ``a`` and ``b`` come closer than ``separation_um``, or
    None. Sampled at every point's time and in between at steps in which neither moves more
    than a quarter separation (so the two close in by at most half a separation unseen)."""
    def top_speed(path: TimedPath) -> float:
        steps = np.linalg.norm(np.diff(path.points_um, axis=0), axis=1)
        durations = np.diff(path.times_s)
        moving = steps > 0
        if not moving.any():
            return 0.0
        if np.any(durations[moving] <= 0):
            return math.inf
        return float(np.max(steps[moving] / durations[moving]))

    speed = max(top_speed(a), top_speed(b))
    if speed == math.inf:
        raise ValueError("a timed path jumps: a step of positive length takes no time")
    end_s = max(float(a.times_s[-1]), float(b.times_s[-1]))
    step_s = 0.25 * separation_um / speed if speed > 0 else max(end_s, 1.0)
    times = np.unique(np.concatenate([np.arange(0.0, end_s, step_s), [end_s], a.times_s,
                                      b.times_s]))
    gaps = np.linalg.norm(a.position_at(times) - b.position_at(times), axis=1)
    close = np.nonzero(gaps < separation_um)[0]
    return None if len(close) == 0 else float(times[close[0]])


@runtime_checkable
class SingleOEMPlanner(Protocol):
    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None: ...

    def plan(self, start_um: np.ndarray, goal_um: np.ndarray, obstacles: Discs
             ) -> np.ndarray | None: ...


@runtime_checkable
class MultiOEMPlanner(Protocol):
    def prepare(self, world: PlanningWorld, rng: np.random.Generator) -> None: ...

    def plan_all(self, starts_um: np.ndarray, goals_um: np.ndarray, obstacles: Discs
                 ) -> list[TimedPath | None]: ...


def path_length_um(path: np.ndarray | None) -> float:
    """Length of a polyline (um); inf for no path."""
    if path is None:
        return math.inf
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))


def plan_one(planner: SingleOEMPlanner | MultiOEMPlanner, start_um: np.ndarray,
             goal_um: np.ndarray, obstacles: Discs) -> np.ndarray | None:
    """One OEM's path from either kind of planner (a multi-OEM one asked for a fleet of one)."""
    if isinstance(planner, MultiOEMPlanner):
        timed = planner.plan_all(np.asarray(start_um, float).reshape(1, 2),
                                 np.asarray(goal_um, float).reshape(1, 2), obstacles)[0]
        return None if timed is None else timed.points_um
    return planner.plan(start_um, goal_um, obstacles)
