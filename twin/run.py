"""Running one scenario with one seed, in simulated or wall-clock time."""

from __future__ import annotations

import gc
import json
import platform
import signal
import sys
import threading
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from analysis.detection import detection_scores, match_detections, summarise
from analysis.metrics import table_one_metrics
from hardware.faults import (
    FaultClock,
    FaultyCamera,
    FaultyFieldGenerator,
    FaultyStage,
    module_fault,
)
from hardware.rig import OpenRig, open_rig
from hardware.rig_file import RigFile
from hardware.simulated import SimulatedRig
from scenarios import Scenario, ScenarioError, scenario_sha256
from scenarios.schema import CALIBRATION_SOURCES
from twin.calibration import LoopCalibration
from twin.calibration.accuracy import calibration_errors
from twin.calibration.file import CalibrationFileError, read_calibration, to_loop_calibration
from twin.calibration.simulated import calibrate_simulated, rig_identity
from twin.control import Controller, Devices
from twin.engine import RunStopped, Scheduler, fifo_priority, normal_priority
from twin.interlock import Fault
from twin.map_record import map_files
from twin.records import RESULT_SCHEMA, dumps_json, write_record

_VERSIONED = ("oemtwin", "numpy", "scipy", "simpy", "ompl", "ortools", "numba")


def _versions() -> dict[str, str]:
    found = {}
    for name in _VERSIONED:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = "unknown"
    return found


class VisionScore:
    """The loop's vision scored against the rig's truth, once per perception cycle.

    Detection: the cycle's detections against the OEMs that the camera truly
    sees (analysis.detection), in the frames analysed whole (``vision.whole_frame_every``;
    the others are searched only around the tracked OEMs). Tracking accuracy (Table I's "OEM tracking"):
    the share of OEM-frames, over OEMs whose centre lies at least one OEM
    radius inside the frame, in which the loop's OEM of that identity was
    observed within m_s / 2 of the true position. Identities are tied once, at
    the first cycle, by least-total-distance matching of the loop's OEMs to the
    true ones. Positions compare map and device frames, the same under the
    nominal calibration that the loop uses until issue 5.
    """

    def __init__(self, rig: SimulatedRig, oem_radius_um: float, pixel_size_um: float) -> None:
        self.rig = rig
        turn = -rig.parameters.camera_rotation_rad
        self.device_to_map = np.array([[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]])
        self.radius_um = oem_radius_um
        self.radius_px = oem_radius_um / pixel_size_um
        self.frames: list[dict[str, Any]] = []  # the whole frames' scores
        self.cycles = 0
        self.hits = 0
        self.oem_frames = 0
        self.identity: dict[int, int] | None = None  # truth id -> loop OEM

    def __call__(self, now_s: float, observation: Any, loop_xy: np.ndarray, loop_seen: np.ndarray
                 ) -> None:
        self.cycles += 1
        if observation.whole_frame:
            view = self.rig.oems_in_view(margin_px=0.0)
            truth = [{"x_px": float(p[0]), "y_px": float(p[1]), "theta_rad": float(t)}
                     for p, t in zip(view["px"], view["theta_rad"])]
            found = [d.as_dict() for d in observation.detections]
            self.frames.append(detection_scores(found, truth, self.radius_px))
        if self.identity is None:
            all_truth = np.asarray(self.rig.world.oem_xy_um) @ self.device_to_map.T
            pairs = match_detections(loop_xy, all_truth, 2 * self.radius_um)
            self.identity = {t: k for k, t in pairs}
        inner = self.rig.oems_in_view(margin_px=self.radius_px)
        for truth_id, xy in zip(inner["ids"], inner["xy_um"] @ self.device_to_map.T):
            self.oem_frames += 1
            k = self.identity.get(int(truth_id))
            if k is not None and loop_seen[k] and np.hypot(*(loop_xy[k] - xy)) <= self.radius_um:
                self.hits += 1

    def summary(self) -> dict[str, Any]:
        scores = summarise(self.frames) if self.frames else {}
        return {
            "cycles": self.cycles,
            "whole_frames": len(self.frames),
            "tracking_accuracy": round(100.0 * self.hits / self.oem_frames, 6) if self.oem_frames else None,
            "oem_frames": self.oem_frames,
            **{k: (round(v, 6) if isinstance(v, float) and np.isfinite(v) else v) for k, v in scores.items()},
        }


def loop_calibration(scenario: Scenario, seed: int, rig: SimulatedRig,
                     progress: Callable[[str], None] = lambda _message: None
                     ) -> tuple[LoopCalibration, dict[str, str], dict[str, Any]]:
    """The calibration that the loop uses, the files that record it, and its errors.

    ``scenario.calibration``: "nominal" (the scenario's values), "measure" (the
    simulated rig is calibrated first, on a copy of itself), "truth" (the rig's true
    values, a reference) or a calibration file, which must describe this run's rig
    when it names one. Files: ``rig_truth.json``
    always, ``calibration.json`` when measured or read. Raises CalibrationFileError
    or CalibrationError (one line).
    """
    identity = rig_identity(scenario, seed, rig)
    truth = {**rig.calibration_truth(), "measured_on": identity}
    files = {"rig_truth.json": dumps_json(truth)}
    if scenario.calibration == "nominal":
        calibration = LoopCalibration.nominal(scenario)
    elif scenario.calibration == "truth":
        calibration = to_loop_calibration(truth, "rig truth")
    elif scenario.calibration == "measure":
        content, _truth = calibrate_simulated(scenario, seed, progress)
        calibration = to_loop_calibration(content, "the measured calibration")
        files["calibration.json"] = dumps_json(content)
    else:
        path = scenario.calibration_path()
        assert path is not None
        content, calibration = read_calibration(path)
        named = (content.get("measured_on") or {}).get("rig_parameters_sha256")
        if named is not None and named != identity["rig_parameters_sha256"]:
            on = content["measured_on"]
            raise CalibrationFileError(
                f"{path}: it describes another rig ({on.get('scenario')} seed {on.get('seed')}) than "
                f"this run's; calibrate this one: oemtwin calibrate {scenario.name} --seed {seed} "
                f"--out calibration.json")
        files["calibration.json"] = dumps_json(content)
    errors = calibration_errors(calibration, to_loop_calibration(truth, "rig truth"))
    summary = {"source": scenario.calibration if scenario.calibration in CALIBRATION_SOURCES else "file",
               "kind": calibration.kind, "errors": {k: round(v, 6) for k, v in errors.items()}}
    return calibration, files, summary


def sensed_by_twin(rig_file: RigFile | None) -> bool:
    """Whether what the loop senses and moves is the twin's (its truth then scores the run)."""
    if rig_file is None:
        return True
    d = rig_file.devices
    served = rig_file.micromanager is not None and rig_file.micromanager.config == "twin"
    return all(b == "twin" or (b == "micromanager" and served) for b in (d.camera, d.stage, d.projector))


Assembled = tuple[Scheduler, SimulatedRig | None, Controller, dict[int, dict[str, Any]],
                  OpenRig | None]


def assemble(scenario: Scenario, seed: int, realtime: bool = False, progress: bool = False,
             rig_file: RigFile | None = None) -> Assembled:
    """The scheduler, the simulated rig, the control loop of one run wired together, and
    the devices that a rig file opened (None without one).

    The simulated rig is None when the loop's devices are not the twin's (a real rig):
    nothing then scores the run against truth. The returned dict fills with the rig's
    truth about each OEM at the moment the loop declares it failed (for scoring the loop's
    decision). The controller's ``calibration_files`` and ``calibration_summary`` hold
    what :func:`loop_calibration` gave.
    """
    scheduler = Scheduler(tick_hz=scenario.engine.tick_hz, realtime=realtime,
                          workers=scenario.realtime.workers,
                          module_timeout_s=scenario.realtime.module_timeout_s)
    vision = scenario.perception == "vision"
    opened = None if rig_file is None else open_rig(
        rig_file, scenario, seed, scheduler.clock_s, camera_timeout_s=scenario.realtime.camera_timeout_s)
    try:
        rig, devices = _devices(scenario, seed, scheduler, rig_file, opened)
        controller, failure_truth = _wire(scenario, seed, realtime, progress, scheduler, rig,
                                          devices, vision)
    except BaseException:
        if opened is not None:
            opened.close()
        raise
    return scheduler, rig, controller, failure_truth, opened


def _devices(scenario: Scenario, seed: int, scheduler: Scheduler, rig_file: RigFile | None,
             opened: OpenRig | None) -> tuple[SimulatedRig | None, Devices]:
    """(the simulated rig whose truth scores the run, or None; what the loop may touch).
    The loop gets the ground-truth sensor only with truth perception."""
    vision = scenario.perception == "vision"
    if rig_file is None or opened is None:
        # The twin keeps the loop's clock: simulated time, or the wall clock in a realtime run.
        rig = SimulatedRig(scenario, seed, clock_s=scheduler.clock_s)
        return rig, Devices(rig.stage, rig.projector, rig.field,
                            pose_sensor=None if vision else rig.pose_sensor,
                            camera=rig.camera if vision else None)
    _check_geometry(scenario, opened, rig_file.name)
    twin = opened.twin if sensed_by_twin(rig_file) else None
    if not vision and twin is None:
        raise ScenarioError(f"rig {rig_file.name!r}: truth perception needs the twin's camera, "
                            "stage and DMD; use --perception vision")
    return twin, Devices(opened.stage, opened.projector, opened.field,
                         pose_sensor=None if vision or twin is None else twin.pose_sensor,
                         camera=opened.camera if vision else None)


def _check_geometry(scenario: Scenario, opened: OpenRig, rig_name: str) -> None:
    """The rig's camera and DMD have the sizes that the scenario's optics describe (the loop's
    calibration, detector and map are sized by them); raises ScenarioError (one line)."""
    from scenarios.rig import RigParameters

    optics = scenario.optics
    expected = (optics.sensor_height_px, optics.sensor_width_px)
    height, width = opened.camera.get_shape_px()
    if (height, width) != expected:
        raise ScenarioError(f"rig {rig_name!r}: the camera gives {width} x {height} px frames, but "
                            f"scenario {scenario.name!r} has a {expected[1]} x {expected[0]} px camera "
                            "(optics.sensor_width_px, optics.sensor_height_px)")
    dmd = tuple(RigParameters.central(scenario).projector.resolution_px)
    if tuple(opened.projector.get_resolution_px()) != dmd:
        w, h = opened.projector.get_resolution_px()
        raise ScenarioError(f"rig {rig_name!r}: the DMD is {w} x {h} px, but scenario "
                            f"{scenario.name!r} has a {dmd[0]} x {dmd[1]} px one")


def _wire(scenario: Scenario, seed: int, realtime: bool, progress: bool, scheduler: Scheduler,
          rig: SimulatedRig | None, devices: Devices, vision: bool
          ) -> tuple[Controller, dict[int, dict[str, Any]]]:
    if rig is not None and not vision and rig.parameters.camera_rotation_rad != 0.0:
        raise ScenarioError(f"scenario {scenario.name!r}: truth perception reports OEMs in the "
                            "device's frame, so optics.camera_rotation_rad must be 0 (the loop's map "
                            "has the camera's axes)")
    say = (lambda message: print(f"calibration: {message}", file=sys.stderr)) if progress else \
        (lambda _message: None)
    if rig is not None:
        calibration, files, summary = loop_calibration(scenario, seed, rig, say)
    else:
        calibration, files, summary = _rig_calibration(scenario)
    if realtime and rig is not None:
        rig.warm_up(camera=vision)
    checks = None
    if scenario.faults:  # the twin misbehaves as the scenario says (hardware/faults.py)
        if rig is None:
            raise ScenarioError(f"scenario {scenario.name!r}: injected faults need the twin")
        faults = FaultClock(list(scenario.faults), scheduler.clock_s, realtime,
                            scenario.realtime.camera_timeout_s)
        rig.fault_clock = faults  # type: ignore[attr-defined]
        devices = Devices(FaultyStage(devices.stage, faults), devices.projector,
                          FaultyFieldGenerator(devices.field, faults), devices.pose_sensor,
                          None if devices.camera is None
                          else FaultyCamera(devices.camera, faults, rig.oem_pixels))
        checks = module_fault(list(scenario.faults), scheduler.clock_s)
    failure_truth: dict[int, dict[str, Any]] = {}

    def score_failure(row: dict[str, Any]) -> None:
        # The loop's OEM k is scored as the rig's OEM k; a loop OEM with no true one (vision
        # took something else for an OEM) has no truth to score against.
        if rig is not None and row["event"] == "failure" and row["oem"] < len(rig.world.oem_xy_um):
            failure_truth[row["oem"]] = rig.oem_truth(row["oem"])

    controller = Controller(scenario, seed, devices, scheduler, progress=progress,
                            event_listeners=[score_failure], calibration=calibration,
                            module_fault=checks)
    controller.calibration_files = files
    controller.calibration_summary = summary
    if vision and rig is not None:
        controller.vision_score = VisionScore(rig, scenario.oems.outer_diameter_um / 2,
                                              rig.optics.camera.pixel_size_um)
        controller.perception_listeners.append(controller.vision_score)
    controller.attach()
    return controller, failure_truth


def _rig_calibration(scenario: Scenario) -> tuple[LoopCalibration, dict[str, str], dict[str, Any]]:
    """A real rig's calibration: the scenario's nominal values or a calibration file (there
    is no truth to measure errors against)."""
    if scenario.calibration == "nominal":
        return LoopCalibration.nominal(scenario), {}, {"source": "nominal", "kind": "nominal"}
    path = scenario.calibration_path()
    if path is None:
        raise ScenarioError(f"calibration {scenario.calibration!r} needs the twin; on this rig use "
                            "a calibration file (oemtwin calibrate --rig RIG) or nominal")
    content, calibration = read_calibration(path)
    return calibration, {"calibration.json": dumps_json(content)}, {"source": "file",
                                                                    "kind": calibration.kind}


def run_scenario(scenario: Scenario, seed: int, out_dir: Path | None = None,
                 realtime: bool = False, progress: bool = False,
                 time_limit_s: float | None = None, fifo: bool = False,
                 rig_file: RigFile | None = None, assembled: Assembled | None = None
                 ) -> dict[str, Any]:
    """Run the harvesting task; returns the result record and writes the run directory.

    The result is a function of (scenario, seed) only: no wall time enters it. A run that
    a fault ends (see ``twin/interlock.py``) still writes a complete record, whose
    ``aborted`` holds {cause, at_s, detail}; the field is off on every way out. ``fifo``
    (wall-clock runs): the control thread and the watchdog at SCHED_FIFO priority; when the
    process lacks the privilege it says so on stderr and runs at normal priority.
    ``rig_file``: the devices it names instead of the twin in process (wall-clock runs);
    raises DeviceError (one line) when one cannot be opened. ``assembled``: what
    :func:`assemble` gave for this scenario and seed in simulated time, perhaps run part of
    the way already (to look at it on the way); the run goes on from where it stands, and
    its record is the one that a run from the start gives.
    """
    if rig_file is not None:  # the rig's interlock bounds, in the record's scenario too
        scenario = rig_file.bound(scenario)
    if assembled is not None and (realtime or rig_file is not None):
        raise ValueError("an assembled run goes on in simulated time on the twin only")
    wall_start = time.perf_counter()
    scheduler, rig, controller, failure_truth, opened = assemble(
        scenario, seed, realtime, progress, rig_file) if assembled is None else assembled
    interlock = controller.interlock
    setup_wall_s = time.perf_counter() - wall_start
    limit_s = scenario.time_limit_s if time_limit_s is None else time_limit_s
    run_wall_start = time.perf_counter()
    restore = _trip_on_signals(controller, scheduler)
    switch_interval = sys.getswitchinterval()
    stop_physics: Callable[[], None] = lambda: None
    priority = "normal"
    try:
        if realtime:
            # What set-up made stays for the run: the cyclic collector's full passes over it
            # stalled the control thread by up to 150 ms (pymunk, OMPL, Micro-Manager objects)
            gc.collect()
            gc.freeze()
            sys.setswitchinterval(scenario.realtime.switch_interval_s)
            if fifo:
                refused = fifo_priority()
                priority = "normal" if refused else "SCHED_FIFO"
                if refused:
                    print(f"oemtwin: --fifo: {refused}; running at normal priority", file=sys.stderr)
            # The twin's physics thread shares the control thread's priority: kinematics waits
            # for its lock, and a preempted lock holder would stall the loop.
            twin = rig if opened is None else opened.twin  # a real rig's sample needs no clock
            if twin is not None:
                stop_physics = twin.keep_time()
            if controller.watchdog is not None:
                controller.watchdog.start()
            if progress:  # the operator's cue: from here on the interlock may switch the field on
                print(f"oemtwin: set up in {setup_wall_s:.1f} s; running in wall-clock time "
                      "(Ctrl-C switches the field off and ends the run)", file=sys.stderr,
                      flush=True)
        try:
            # now: 0 unless an assembled run has run part of the way
            end_s = scheduler.run(max(limit_s - scheduler.now_s(), 0.0))
        except RunStopped:  # the watchdog or a signal has tripped the interlock already
            end_s = scheduler.now_s()
        except Fault as fault:
            interlock.trip(fault.cause, fault.detail, fault.wall_s)
            end_s = scheduler.now_s()
    finally:
        restore()
        if realtime:
            gc.unfreeze()
        normal_priority()
        sys.setswitchinterval(switch_interval)
        if controller.watchdog is not None:
            controller.watchdog.stop()
        interlock.shutdown()
        stop_physics()
        controller.close()
        if opened is not None:
            opened.close()
        release = getattr(rig, "fault_clock", None)
        if release is not None:
            release.released.set()  # hung injected calls give up
    run_wall_s = time.perf_counter() - run_wall_start
    controller.finalise(end_s)
    record = _result(scenario, seed, controller, rig, end_s, failure_truth)
    if opened is not None:
        record["rig"] = opened.description
    aborted = interlock.aborted()
    if aborted is not None:
        record["aborted"] = aborted
    timing = {
        "schema": "oemtwin.timing/1",
        "realtime": realtime,
        "setup_wall_s": round(setup_wall_s, 4),
        "run_wall_s": round(run_wall_s, 4),
        "sim_time_s": end_s,
        "sim_s_per_wall_s": round(end_s / run_wall_s, 3) if run_wall_s > 0 else None,
        "modules": scheduler.timing_report(run_wall_s),
        "python": platform.python_version(),
    }
    if realtime:
        timing["control_thread_priority"] = priority
    if opened is not None:
        timing["backends"] = opened.timing()
    if interlock.trip_record is not None:
        timing["interlock_trip"] = {"cause": interlock.trip_record.cause,
                                    "fault_to_off_s": interlock.trip_record.fault_to_off_s}
    if out_dir is not None:
        events = "".join(json.dumps(row, sort_keys=True) + "\n" for row in controller.events.rows)
        trajectory = "t_s,oem,x_um,y_um,theta_rad\n" + "".join(
            f"{t:.3f},{i},{x:.3f},{y:.3f},{th:.5f}\n"
            for t, i, x, y, th in controller.state.trajectory_rows)
        write_record(Path(out_dir), {
            "result.json": dumps_json(record),
            "events.jsonl": events,
            "trajectories.csv": trajectory,
            "timing.json": dumps_json(timing),
            "scenario.json": dumps_json(scenario.model_dump(mode="json")),
            **controller.calibration_files,
            **map_files(controller.state),
        })
    # Drop OMPL-backed and numba-backed objects before the interpreter exits.
    del controller, rig, scheduler
    gc.collect()
    record["_timing"] = timing
    return record


def _trip_on_signals(controller: Controller, scheduler: Scheduler) -> Callable[[], None]:
    """SIGINT and SIGTERM trip the interlock at once and end the run; returns the undo."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(number: int, _frame: Any) -> None:
        name = signal.Signals(number).name
        controller.interlock.trip(f"signal_{name}", f"{name} received")
        scheduler.request_stop(f"signal_{name}", f"{name} received")
        raise RunStopped(f"signal_{name}", f"{name} received")

    previous = {number: signal.signal(number, handler) for number in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for number, old in previous.items():
            signal.signal(number, old)

    return restore


def _result(scenario: Scenario, seed: int, controller: Controller, rig: SimulatedRig | None,
            end_s: float, failure_truth: dict[int, dict[str, Any]]) -> dict[str, Any]:
    travelled = None if rig is None else rig.truth()["oem_travelled_um"]
    oems = []
    for i, task in enumerate(controller.tasks):
        oems.append({
            "truth_at_failure": failure_truth.get(i),
            "id": i,
            "outcome": "success" if task.phase.value == "parked" else "failure",
            "failure_cause": task.failure_cause,
            "collected": task.collected,
            "released": task.released,
            "finished_s": None if task.finished_s is None else round(task.finished_s, 6),
            "displacement_um": None if travelled is None or i >= len(travelled)
            else round(float(travelled[i]), 3),
        })
    task_time_s = controller.state.end_s if controller.state.end_s is not None else end_s
    record: dict[str, Any] = {
        "schema": RESULT_SCHEMA,
        "scenario": scenario.name,
        "scenario_sha256": scenario_sha256(scenario),
        "seed": seed,
        "versions": _versions(),
        "sim_time_s": round(end_s, 6),
        "task_time_s": round(task_time_s, 6),
        "oems": oems,
        "targets": {"count": len(controller.targets_xy),
                    "released": int((controller.target_state == 3).sum())},
        "pathfinding": _pathfinding_record(scenario, controller),
        "stage_moves": controller.state.stage_moves,
        "servo_restarts": controller.state.servo_restarts,
        "physics": scenario.physics,
        "perception": scenario.perception,
        "calibration": controller.calibration_summary,
    }
    score = getattr(controller, "vision_score", None)
    if score is not None:
        record["vision"] = score.summary()
    record["metrics"] = table_one_metrics(record)
    return record


def _pathfinding_record(scenario: Scenario, controller: Controller) -> dict[str, Any]:
    """Queries, failures and the failures by reason (``REASON:PHASE``: the planner's
    ``last_failure``, "start", "goal", "graph" or "none", and the OEM's task phase); the
    planner and its options when they are not the paper's PRM* (records of the paper's
    planner stay as they were before planners were plug-ins)."""
    state = controller.state
    section: dict[str, Any] = {"queries": state.query_count, "failures": state.query_failures,
                               "failure_reasons": dict(sorted(state.failure_reasons.items()))}
    config = scenario.pathfinding
    if config.planner != "prm_star" or config.planner_options:
        section["planner"] = config.planner
        section["planner_options"] = dict(config.planner_options)
    return section
