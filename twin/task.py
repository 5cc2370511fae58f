"""The harvesting task (IV): collect, transport, release in the drop-off area, park.

Each OEM runs through phases:

    to_target --collect--> (to_target while capacity and free targets) --> to_dropoff
    to_dropoff --release--> (to_target if free targets remain) --> to_parking --> parked

Failure rules, decided from what the control software observes. Progress is
a decrease of the OEM's remaining path length to its destination by at least
``progress_um``; a stall is the time since the last progress.

* ``fov_blocked_by_oem``: stalled for ``fov_wait_timeout_s`` while outside the
  projector operating space for most of the stall: the stage served others.
* ``unstable_path_planning``: stalled for ``stall_timeout_s`` inside the
  operating space while travelling at least ``unstable_travel_um``: an
  oscillating trajectory.
* ``unreachable_destination``: stalled for ``stall_timeout_s`` inside the
  operating space otherwise (no path, or avoidance blocking it).
* ``oem_out_of_fov`` (decided by perception in ``twin/modules/perception.py``): unseen for
  ``servo.lost_after_s`` while its last observed pose lies inside the camera
  field, one OEM radius from its edges: it drifted out untrapped.

At the time limit every unfinished OEM fails, its cause picked by the same
tests without the time thresholds. A failed OEM stops; a target it had not
collected becomes free for the others.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from twin.events import EventLog


class Phase(str, Enum):
    TO_TARGET = "to_target"
    TO_DROPOFF = "to_dropoff"
    TO_PARKING = "to_parking"
    PARKED = "parked"
    FAILED = "failed"


@dataclass
class OemTask:
    """Task state of one OEM."""

    phase: Phase = Phase.TO_PARKING
    target: int = -1
    cargo: list[int] = field(default_factory=list)
    destination_um: np.ndarray = field(default_factory=lambda: np.zeros(2))
    slot: int = -1
    failure_cause: str | None = None
    collected: int = 0
    released: int = 0
    best_remaining_um: float = np.inf
    last_progress_s: float = 0.0
    travelled_since_progress_um: float = 0.0
    outside_since_progress_s: float = 0.0
    finished_s: float | None = None
    # targets planned next (targets.routing), held for it (TARGET_ASSIGNED) until then
    route: list[int] = field(default_factory=list)

    @property
    def active(self) -> bool:
        return self.phase not in (Phase.PARKED, Phase.FAILED)

    def new_destination(self, destination_um: np.ndarray, now_s: float) -> None:
        self.destination_um = np.asarray(destination_um, float)
        self.reset_progress(now_s)

    def reset_progress(self, now_s: float) -> None:
        self.best_remaining_um = np.inf
        self.last_progress_s = now_s
        self.travelled_since_progress_um = 0.0
        self.outside_since_progress_s = 0.0


@dataclass(frozen=True)
class Box:
    x0_um: float
    y0_um: float
    x1_um: float
    y1_um: float

    @staticmethod
    def around(center_mm: tuple[float, float], size_mm: tuple[float, float]) -> Box:
        cx, cy = center_mm[0] * 1000, center_mm[1] * 1000
        hw, hh = size_mm[0] * 500, size_mm[1] * 500
        return Box(cx - hw, cy - hh, cx + hw, cy + hh)

    def contains(self, xy: np.ndarray) -> bool:
        return bool(self.x0_um <= xy[0] <= self.x1_um and self.y0_um <= xy[1] <= self.y1_um)

    def shrunk(self, margin_um: float) -> Box:
        cx, cy = (self.x0_um + self.x1_um) / 2, (self.y0_um + self.y1_um) / 2
        hw = max((self.x1_um - self.x0_um) / 2 - margin_um, 0.0)
        hh = max((self.y1_um - self.y0_um) / 2 - margin_um, 0.0)
        return Box(cx - hw, cy - hh, cx + hw, cy + hh)

    def nearest_point(self, xy: np.ndarray) -> np.ndarray:
        return np.array([min(max(xy[0], self.x0_um), self.x1_um),
                         min(max(xy[1], self.y0_um), self.y1_um)])

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.x0_um, self.y0_um, self.x1_um, self.y1_um)


def parking_slots(box: Box, spacing_um: float, margin_um: float) -> np.ndarray:
    """A grid of parking slot centres inside ``box``, ``spacing_um`` apart, row-major order."""
    inner = box.shrunk(margin_um)
    xs = np.arange(inner.x0_um, inner.x1_um + 1e-9, spacing_um)
    ys = np.arange(inner.y0_um, inner.y1_um + 1e-9, spacing_um)
    if len(xs) == 0 or len(ys) == 0:
        return np.array([[(box.x0_um + box.x1_um) / 2, (box.y0_um + box.y1_um) / 2]])
    # Centre the grid in the box.
    xs = xs + (inner.x1_um - xs[-1]) / 2
    ys = ys + (inner.y1_um - ys[-1]) / 2
    return np.array([[x, y] for y in ys for x in xs])


def classify_stall(task: OemTask, now_s: float, unstable_travel_um: float) -> str:
    """The failure cause of a stalled OEM by the rules of this module (no time thresholds)."""
    stalled_s = max(now_s - task.last_progress_s, 1e-9)
    if task.outside_since_progress_s > 0.5 * stalled_s:
        return "fov_blocked_by_oem"
    if task.travelled_since_progress_um >= unstable_travel_um:
        return "unstable_path_planning"
    return "unreachable_destination"


# Target states of :class:`Harvest`.
TARGET_FREE, TARGET_ASSIGNED, TARGET_COLLECTED, TARGET_RELEASED, TARGET_REMOVED = 0, 1, 2, 3, 4


class Harvest:
    """The harvesting task's board: every OEM's task, the targets and the parking slots.

    Transitions log their events; positions (um, map) are passed in by the caller, which
    owns the observations. Failing an OEM also stops its light pattern: that is
    :meth:`twin.state.LoopState.fail`, built on :meth:`fail` here.
    """

    def __init__(self, n_oems: int, targets_xy: np.ndarray, dropoff: Box, parking: Box,
                 slots: np.ndarray, cargo_capacity: int, clearance_radius_um: float,
                 events: EventLog) -> None:
        self.tasks = [OemTask() for _ in range(n_oems)]
        self.targets_xy = targets_xy
        self.target_state = np.zeros(len(targets_xy), np.int64)
        self.dropoff = dropoff
        self.parking = parking
        self.slots = slots
        self.slot_taken = np.zeros(len(slots), bool)
        self.cargo_capacity = cargo_capacity
        self.clearance_radius_um = clearance_radius_um
        self.events = events
        # (free slots, slots given, OEM position) -> the slot to give; None: the nearest
        self.slot_chooser: Callable[[np.ndarray, np.ndarray, np.ndarray], int] | None = None

    def send_to_target(self, oem: int, target: int, now_s: float) -> None:
        task = self.tasks[oem]
        task.phase = Phase.TO_TARGET
        task.target = target
        self.target_state[target] = TARGET_ASSIGNED
        task.new_destination(self.targets_xy[target], now_s)
        self.events.add(now_s, "assigned", oem=oem, target=target)

    def send_to_dropoff(self, oem: int, xy_um: np.ndarray, now_s: float) -> None:
        task = self.tasks[oem]
        task.phase = Phase.TO_DROPOFF
        task.target = -1
        inner = self.dropoff.shrunk(self.clearance_radius_um)
        task.new_destination(inner.nearest_point(xy_um), now_s)

    def send_to_parking(self, oem: int, xy_um: np.ndarray, now_s: float) -> None:
        """The nearest free slot (or the ``slot_chooser``'s); with none free, the nearest
        point of the parking area."""
        task = self.tasks[oem]
        task.phase = Phase.TO_PARKING
        task.target = -1
        free = np.flatnonzero(~self.slot_taken)
        if len(free) == 0:
            slot_xy = self.parking.shrunk(self.clearance_radius_um).nearest_point(xy_um)
        else:
            if self.slot_chooser is not None:
                slot = self.slot_chooser(free, np.flatnonzero(self.slot_taken), np.asarray(xy_um))
            else:
                slot = int(free[np.argmin(np.linalg.norm(self.slots[free] - xy_um, axis=1))])
            self.slot_taken[slot] = True
            task.slot = slot
            slot_xy = self.slots[slot]
        task.new_destination(slot_xy, now_s)

    def closest_free_target(self, xy_um: np.ndarray) -> int | None:
        free = np.flatnonzero(self.target_state == TARGET_FREE)
        if len(free) == 0:
            return None
        gaps = np.linalg.norm(self.targets_xy[free] - xy_um, axis=1)
        return int(free[np.argmin(gaps)])

    def next_after_cargo_change(self, oem: int, xy_um: np.ndarray, now_s: float) -> None:
        """After a pick-up or a release: the next free target of its planned route, else the
        closest free target while capacity allows, else the drop-off with cargo, else
        parking (III-F2)."""
        task = self.tasks[oem]
        while task.route and self.target_state[task.route[0]] != TARGET_ASSIGNED:
            task.route.pop(0)  # removed meanwhile
        if task.route and len(task.cargo) < self.cargo_capacity:
            self.send_to_target(oem, task.route.pop(0), now_s)
            return
        nearest = self.closest_free_target(xy_um)
        if nearest is not None and len(task.cargo) < self.cargo_capacity:
            self.send_to_target(oem, nearest, now_s)
        elif task.cargo:
            self.send_to_dropoff(oem, xy_um, now_s)
        else:
            self.send_to_parking(oem, xy_um, now_s)

    def remove_target(self, target: int, oem_xy_um: np.ndarray, now_s: float) -> None:
        """A target that is gone before it was collected (a cell that swam away, one that an
        operator takes out): nobody collects it; an OEM on its way to it goes on as after a
        pick-up (the next free target, the drop-off or parking). A collected or released
        target stays as it is."""
        if self.target_state[target] not in (TARGET_FREE, TARGET_ASSIGNED):
            return
        self.target_state[target] = TARGET_REMOVED
        self.events.add(now_s, "target_removed", target=target)
        for oem, task in enumerate(self.tasks):
            if task.active and task.phase is Phase.TO_TARGET and task.target == target:
                task.target = -1
                self.next_after_cargo_change(oem, oem_xy_um[oem], now_s)

    def pick_up(self, oem: int, now_s: float) -> None:
        task = self.tasks[oem]
        self.target_state[task.target] = TARGET_COLLECTED
        task.cargo.append(task.target)
        task.collected += 1
        self.events.add(now_s, "pick_up", oem=oem, target=task.target)

    def release(self, oem: int, now_s: float) -> None:
        task = self.tasks[oem]
        for target in task.cargo:
            self.target_state[target] = TARGET_RELEASED
        task.released += len(task.cargo)
        self.events.add(now_s, "release", oem=oem, targets=list(task.cargo))
        task.cargo = []

    def park(self, oem: int, now_s: float) -> None:
        task = self.tasks[oem]
        task.phase = Phase.PARKED
        task.finished_s = now_s

    def fail(self, oem: int, cause: str, now_s: float) -> None:
        """The task side of a failure: a target it had not collected (and those planned for
        it), and its slot, free up."""
        task = self.tasks[oem]
        for target in [task.target, *task.route]:
            if target >= 0 and self.target_state[target] == TARGET_ASSIGNED:
                self.target_state[target] = TARGET_FREE
        task.route = []
        if task.slot >= 0:
            self.slot_taken[task.slot] = False
        task.phase = Phase.FAILED
        task.failure_cause = cause
        task.finished_s = now_s

    @property
    def any_active(self) -> bool:
        return any(task.active for task in self.tasks)
