"""The shared state of the control loop: what several modules read, below all of them.

Modules share nothing else (DESIGN: "the shared state is the only thing that
modules share"). Each field says who writes it; everyone else reads it.

* the labeled map M and the roadmap (initialisation; perception stitches M);
* the OEMs as the loop knows them: last observed poses, seen flags, when each
  was last seen and last inside the projector field (perception, task);
* the movable objects' arrays (kinematics, in place: it is the only writer
  between updates; the other modules' updates set paths and restarts);
* the harvesting task's board (task, perception and initialisation, through
  :meth:`LoopState.fail` for failures);
* where the stage holds the fields (stage planning) and the event log.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware.interfaces import Camera, FieldGenerator, PoseSensor, Projector, XYStage
from scenarios.schema import Scenario
from twin.calibration import LoopCalibration
from twin.events import EventLog
from twin.mapping import LabeledMap
from twin.planning.planner import MultiOEMPlanner, SingleOEMPlanner
from twin.planning.stage_motion import OperatingSpace
from twin.registry import Movers, WanderDraws
from twin.task import Harvest, Phase


@dataclass
class Devices:
    """What the loop may touch. ``pose_sensor`` (ground truth) only with truth perception,
    ``camera`` only with vision. The field generator goes to the safety interlock alone."""

    stage: XYStage
    projector: Projector
    field: FieldGenerator
    pose_sensor: PoseSensor | None = None
    camera: Camera | None = None


class CalibratedStage:
    """The XY stage as the loop uses it: optical-axis positions on the map (um), through the
    loop's calibration of the stage (III-C2)."""

    def __init__(self, stage: XYStage, calibration: LoopCalibration) -> None:
        self.device = stage
        self.calibration = calibration

    def axis_now_um(self) -> np.ndarray:
        """The optical axis on the map, from the stage's odometry through the calibration."""
        return self.calibration.axis_um(np.asarray(self.device.get_position_um(), float))

    def odometry_now_um(self) -> np.ndarray:
        return np.asarray(self.device.get_position_um(), float)

    def reach_um(self) -> tuple[float, float, float, float]:
        """Bounds on the map of where the stage can put the optical axis."""
        x0, y0, x1, y1 = self.device.get_limits_um()
        corners = np.array([self.calibration.axis_um(np.array(c))
                            for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))])
        (a0, b0), (a1, b1) = corners.min(axis=0), corners.max(axis=0)
        return float(a0), float(b0), float(a1), float(b1)

    def odometry_for(self, axis_um: np.ndarray) -> tuple[float, float]:
        """The odometry that puts the optical axis at ``axis_um`` (map), within the limits."""
        odometry = self.calibration.odometry_um(axis_um)
        x0, y0, x1, y1 = self.device.get_limits_um()
        return float(np.clip(odometry[0], x0, x1)), float(np.clip(odometry[1], y0, y1))

    def move_to(self, axis_um: np.ndarray) -> float:
        """Start a move that brings the optical axis to ``axis_um`` (map); returns its expected
        duration (s), settling included. Targets beyond the stage's limits are clipped."""
        return self.device.set_position_um(*self.odometry_for(axis_um))


class LoopState:
    """Everything the modules share (see the module docstring). Fields below ``ready`` exist
    once initialisation has prepared the loop (:func:`twin.modules.initialisation.prepare`)."""

    def __init__(self, scenario: Scenario, seed: int, calibration: LoopCalibration,
                 stage: CalibratedStage, events: EventLog) -> None:
        self.scenario = scenario
        self.seed = seed
        self.calibration = calibration
        self.stage = stage
        self.events = events
        self.oem_radius_um = scenario.oems.outer_diameter_um / 2
        self.clearance_radius_um = scenario.oems.clearance_radius_um
        self.camera_field_um = calibration.field_um()
        self.reach_um = stage.reach_um()
        self.ready = False  # prepared: map, roadmap, task board, movers
        self.surveyed = False  # every OEM has been seen once (III-I1)
        # Counters for the run record.
        self.query_count = 0
        self.query_failures = 0
        self.failure_reasons: dict[str, int] = {}  # failed path queries by "REASON:PHASE"
        self.stage_moves = 0
        self.servo_restarts = 0
        self.stage_generation = 0  # +1 at every stage move: observations before it are stale
        self.end_s: float | None = None
        self.trajectory_rows: list[tuple[float, int, float, float, float]] = []

    # Set by initialisation (prepare):
    map: LabeledMap
    planner: SingleOEMPlanner | MultiOEMPlanner
    harvest: Harvest
    movers: Movers
    wander: WanderDraws
    oem_xy: np.ndarray  # (n, 2) last observed OEM positions (map um)
    oem_seen: np.ndarray  # (n,) seen by the last perception cycle
    last_seen_s: np.ndarray
    last_inside_s: np.ndarray  # last time each OEM was inside the projector operating space
    space: OperatingSpace
    stage_xy: np.ndarray  # the optical axis on the map while the stage rests
    box: np.ndarray  # the operating space there (x0, y0, x1, y1)
    dmd_rotation_rad: float
    pattern_radius_px: float
    dt_s: float

    @property
    def tasks(self) -> list[Any]:
        return self.harvest.tasks if self.ready else []

    def inside_field(self, oem: int) -> bool:
        """Whether the OEM is inside the projector operating space."""
        box, xy = self.box, self.oem_xy[oem]
        return bool(box[0] <= xy[0] <= box[2] and box[1] <= xy[1] <= box[3])

    def trapped(self, oem: int) -> bool:
        """Whether the loop keeps a light trap on the OEM: while its task is active, and
        after it parked when ``areas.parking.hold`` says so."""
        task = self.harvest.tasks[oem]
        return task.active or (task.phase is Phase.PARKED and self.scenario.areas.parking.hold)

    def fail(self, oem: int, cause: str, now_s: float) -> None:
        """The OEM's task fails for ``cause``; its pattern stops and its path is dropped."""
        self.harvest.fail(oem, cause, now_s)
        self.movers.enabled[oem] = False
        self.movers.set_path(oem, None)
        self.events.add(now_s, "failure", oem=oem, cause=cause)
