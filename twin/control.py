"""The control framework of one run: it builds the shared state and the modules (Fig. 1).

The modules, one file each under ``twin/modules/``, in their tie-break order
at a shared tick: perception, task, path-finding, kinematics, recorder; stage
motion planning is a process of its own (a move blocks: every other module
pauses and the field is off, III-I), which also runs the initial survey. In
wall-clock runs a field read-back module joins them and a watchdog thread
guards the bounds. The controller talks only to device interfaces
(``hardware``); the field generator only through the safety interlock.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from scenarios.schema import Scenario
from twin.calibration import LoopCalibration
from twin.engine import Scheduler
from twin.events import EventLog
from twin.interlock import FieldReadback, SafetyInterlock
from twin.mapping import LabeledMap
from twin.modules.initialisation import assign_initial_targets, prepare
from twin.modules.kinematics import KinematicsModule
from twin.modules.pathfinding import PathfindingModule
from twin.modules.perception import PerceptionListener, TruthPerception, VisionPerceptionModule
from twin.modules.recorder import Recorder
from twin.modules.stage_planning import StagePlanning
from twin.modules.task import TaskModule, fail_unfinished
from twin.perception.pipeline import VisionPerception
from twin.state import CalibratedStage, Devices, LoopState
from twin.watchdog import GuardedDevice, Watchdog

__all__ = ["Controller", "Devices"]


class Controller:
    def __init__(self, scenario: Scenario, seed: int, devices: Devices, scheduler: Scheduler,
                 progress: bool = False,
                 event_listeners: list[Callable[[dict[str, Any]], None]] | None = None,
                 calibration: LoopCalibration | None = None,
                 module_fault: Callable[[str], None] | None = None) -> None:
        """``calibration``: what the loop takes for its camera, stage and projector (default:
        the scenario's nominal values). ``module_fault(name)``: called before each step of a
        module that one of the scenario's faults names (fault injection: it raises or
        stalls)."""
        self.scenario = scenario
        self.scheduler = scheduler
        self.progress = progress
        self.module_fault = module_fault
        calibration = calibration if calibration is not None else LoopCalibration.nominal(scenario)
        events = EventLog()
        events.listeners.extend(event_listeners or [])
        if scheduler.realtime:  # every device call of the loop has a deadline
            rt = scenario.realtime
            devices = Devices(
                GuardedDevice(devices.stage, "stage", rt.device_timeout_s, scheduler),  # type: ignore[arg-type]
                GuardedDevice(devices.projector, "projector", rt.device_timeout_s, scheduler),  # type: ignore[arg-type]
                GuardedDevice(devices.field, "field_generator", rt.device_timeout_s, scheduler),  # type: ignore[arg-type]
                devices.pose_sensor,
                None if devices.camera is None else
                GuardedDevice(devices.camera, "camera", rt.camera_timeout_s, scheduler))  # type: ignore[arg-type]
        self.devices = devices
        self.interlock = SafetyInterlock(devices.field, events, scheduler.clock_s,
                                         record_wall=scheduler.realtime)
        self.state = LoopState(scenario, seed, calibration,
                               CalibratedStage(devices.stage, calibration), events)
        self.vision: VisionPerception | None = None
        self.vision_score: Any = None  # set by the composition layer to score vision runs
        self.calibration_files: dict[str, str] = {}  # set by the composition layer: recorded beside
        self.calibration_summary: dict[str, Any] = {"source": "nominal"}  # result.json
        self.watchdog: Watchdog | None = None
        self._initialise()

    @property
    def events(self) -> EventLog:
        return self.state.events

    def _initialise(self) -> None:
        """III-I1: with ground truth M is given and the OEMs are seen where the camera looks;
        with vision M and the OEMs come from the survey (the stage process runs it first)."""
        sc, state = self.scenario, self.state
        if sc.perception == "vision":
            if self.devices.camera is None:
                raise ValueError("vision perception needs a camera")
            # M starts at the map's origin (the labeled map has no offset); the reach of a
            # turned stage may extend to negative coordinates, off the device.
            x0, y0, x1, y1 = state.reach_um
            self.vision = VisionPerception(sc, state.calibration, self.devices.camera,
                                           (max(x0, 0.0), max(y0, 0.0), x1, y1))
            self.perception: Any = VisionPerceptionModule(state, self.vision)
            self.scheduler.paused = True
            return
        if self.devices.pose_sensor is None:
            raise ValueError("truth perception needs the simulated pose sensor")
        obstacles, resolution = self.devices.pose_sensor.device_obstacles()
        oem_xy, oem_theta, seen = self.devices.pose_sensor.oem_poses_um()
        prepare(state, self.devices.projector, LabeledMap.from_obstacles(obstacles, resolution),
                oem_xy, oem_theta, seen)
        self.perception = TruthPerception(state, self.devices.pose_sensor)
        if state.surveyed:
            assign_initial_targets(state, 0.0)
        else:  # the stage process surveys the device first (III-I1), every module paused
            self.scheduler.paused = True

    @property
    def perception_listeners(self) -> list[PerceptionListener]:
        if isinstance(self.perception, VisionPerceptionModule):
            return self.perception.listeners
        return []

    def attach(self) -> None:
        """Register every module with the scheduler at its configured rate, and arm the
        interlock: the field goes on now when the loop can start at once, else after the
        survey."""
        sc = self.scenario.modules
        s = self.scheduler
        state = self.state
        self.pathfinding = PathfindingModule(state)
        self.kinematics = KinematicsModule(state, self.devices.projector)
        if s.realtime:
            s.max_lag_s["kinematics"] = self.scenario.realtime.max_lag_periods / sc.kinematics.rate_hz
            self.kinematics.warm_up()
        for module, config in ((self.perception, sc.perception), (TaskModule(state, s), sc.task),
                               (self.pathfinding, sc.pathfinding), (self.kinematics, sc.kinematics)):
            s.add(self._with_faults(module), config.rate_hz, config.latency_s)
        s.add(Recorder(state, self.progress), self.scenario.engine.record_hz,
              runs_during_stage_motion=True)
        self.stage_planning = StagePlanning(state, s, self.interlock, self.devices.projector,
                                            self.devices.pose_sensor, self.vision, self.module_fault)
        s.add_process("stage_planning", self.stage_planning.process)
        if s.realtime:
            self._attach_realtime()
        self.interlock.arm()
        if not s.paused:
            self.interlock.switch_on("start")

    def _attach_realtime(self) -> None:
        """Wall-clock runs: the field read-back, the watchdog and, with vision, perception's
        child process and the stitching grid prepared during each stage move."""
        s, rt = self.scheduler, self.scenario.realtime
        s.add(FieldReadback(self.interlock), rt.field_check_hz, runs_during_stage_motion=True)
        vision = self.perception if isinstance(self.perception, VisionPerceptionModule) else None
        self.watchdog = Watchdog(
            s, self.interlock, rt.watchdog_hz, s.max_lag_s["kinematics"],
            vision.frame_gap_s if vision else None,
            (lambda: vision.last_new_frame_wall_s) if vision else None)
        if self.vision is not None:
            stitcher = self.vision.stitcher
            self.stage_planning.on_move = lambda axis: s.prefetch(lambda: stitcher.prepare(axis))
            if rt.perception_process:
                self.vision.analyse_in_a_process()

    def close(self) -> None:
        """Release what the run started beside the scheduler (the perception process)."""
        if self.vision is not None:
            self.vision.close()

    def _with_faults(self, module: Any) -> Any:
        # The check is a no-op for a module that no fault names: such a module keeps its own
        # steps, and with them its batches of ticks in simulated time (kinematics: a call a
        # tick cost a debris run of smoke a quarter of its time).
        if self.module_fault is None or not any(fault.module == module.name
                                                for fault in self.scenario.faults):
            return module
        return _FaultyModule.around(module, self.module_fault)

    def finalise(self, end_s: float) -> None:
        """At the time limit every unfinished OEM fails by the classification rules; counters
        of stale updates go into the timings."""
        fail_unfinished(self.state, end_s)
        for module in (self.perception, getattr(self, "pathfinding", None)):
            count = getattr(module, "stale_updates", 0)
            if module is not None and module.name in self.scheduler.timings:
                self.scheduler.timings[module.name].stale_updates = count

    # What the run record reads.
    @property
    def tasks(self) -> list[Any]:
        return self.state.tasks

    @property
    def targets_xy(self) -> np.ndarray:
        return self.state.harvest.targets_xy if self.state.ready else np.zeros((0, 2))

    @property
    def target_state(self) -> np.ndarray:
        return self.state.harvest.target_state if self.state.ready else np.zeros(0, np.int64)


class _FaultyModule:
    """A module that calls ``check(name)`` before each step (fault injection)."""

    def __init__(self, module: Any, check: Callable[[str], None]) -> None:
        self.module = module
        self.name = module.name
        self.check = check

    @staticmethod
    def around(module: Any, check: Callable[[str], None]) -> Any:
        return (_FaultyOffloadable if hasattr(module, "compute") else _FaultyModule)(module, check)

    def step(self, now_s: float) -> Any:
        self.check(self.name)
        return self.module.step(now_s)


class _FaultyOffloadable(_FaultyModule):
    def read(self, now_s: float) -> Any:
        return self.module.read(now_s)

    def compute(self, snapshot: Any) -> Any:
        self.check(self.name)
        return self.module.compute(snapshot)
