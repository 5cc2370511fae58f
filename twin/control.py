"""The control framework of one run: initialisation (III-I1) and its concurrent modules.

Modules, in their tie-break order at a shared tick: perception, task,
path-finding, kinematics, recorder; stage motion planning is its own process
because a move blocks (every other module pauses and the field is off,
III-I). Planners return updates that the scheduler applies; the kinematics
module owns the movable-object arrays and advances them in place (it is the
only writer, and the 500 Hz loop cannot afford a copy). The controller talks
only to device interfaces (``hardware``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware.interfaces import Camera, FieldGenerator, PoseSensor, Projector, XYStage
from scenarios.schema import Scenario
from twin.calibration import LoopCalibration
from twin.engine import Scheduler
from twin.mapping import LabeledMap
from twin.planning.assignment import assign_targets
from twin.planning.pathfinding import Discs, PathFinder
from twin.perception.pipeline import Observation, VisionPerception
from twin.planning.stage_motion import OperatingSpace, plan_stage
from twin.registry import Movers, WanderDraws
from twin.steering import kinematics_step
from twin.task import Box, OemTask, Phase, classify_stall, parking_slots

# SeedSequence spawn keys of the control framework's random streams (physics uses 100+).
STREAM_ROADMAP = 201
STREAM_TARGETS = 202
STREAM_OBSTACLES = 203
STREAM_WANDER = 204


def stream(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


@dataclass
class Devices:
    """What the loop may touch. ``pose_sensor`` (ground truth) only with truth perception,
    ``camera`` only with vision."""

    stage: XYStage
    projector: Projector
    field: FieldGenerator
    pose_sensor: PoseSensor | None = None
    camera: Camera | None = None


class EventLog:
    """Task events in simulated time (events.jsonl)."""

    def __init__(self) -> None:
        self.rows: list[dict[str, Any]] = []
        self.listeners: list[Callable[[dict[str, Any]], None]] = []

    def add(self, t_s: float, kind: str, **fields: Any) -> None:
        row = {"t_s": round(t_s, 6), "event": kind, **fields}
        self.rows.append(row)
        for listener in self.listeners:
            listener(row)


class Controller:
    def __init__(self, scenario: Scenario, seed: int, devices: Devices, scheduler: Scheduler,
                 progress: bool = False,
                 event_listeners: list[Callable[[dict[str, Any]], None]] | None = None,
                 calibration: LoopCalibration | None = None) -> None:
        """``calibration``: what the loop takes for its camera, stage and projector (default:
        the scenario's nominal values)."""
        self.scenario = scenario
        self.calibration = calibration if calibration is not None else LoopCalibration.nominal(scenario)
        self.seed = seed
        self.devices = devices
        self.scheduler = scheduler
        self.events = EventLog()
        self.events.listeners.extend(event_listeners or [])
        self.progress = progress
        self.query_count = 0
        self.query_failures = 0
        self.failure_kinds: dict[str | None, int] = {}
        self.stage_moves = 0
        self.trajectory_rows: list[tuple[float, int, float, float, float]] = []
        self.end_s: float | None = None
        self.tasks: list[OemTask] = []
        self.vision_score: Any = None  # set by the composition layer to score vision runs
        self.calibration_files: dict[str, str] = {}  # set by the composition layer: recorded beside
        self.calibration_summary: dict[str, Any] = {"source": "nominal"}  # result.json
        self._initialise()

    # ------------------------------------------------------------------ init (III-I1)
    def _initialise(self) -> None:
        sc = self.scenario
        self.oem_radius_um = sc.oems.outer_diameter_um / 2
        self.clearance_radius_um = sc.oems.clearance_radius_um
        self.camera_field_um = self.calibration.field_um()
        self.reach_um = self._reach_um()
        self.ready = False
        self.vision: VisionPerception | None = None
        self.perception_listeners: list[Callable[[float, Observation, np.ndarray, np.ndarray], None]] = []
        if sc.perception == "vision":
            if self.devices.camera is None:
                raise ValueError("vision perception needs a camera")
            # M starts at the map's origin (the labeled map has no offset); the reach of a
            # turned stage may extend to negative coordinates, off the device.
            x0, y0, x1, y1 = self.reach_um
            self.vision = VisionPerception(sc, self.calibration, self.devices.camera,
                                           (max(x0, 0.0), max(y0, 0.0), x1, y1))
            self.surveyed = False  # the stage process builds M and finds the OEMs first
            self.scheduler.paused = True
            return
        if self.devices.pose_sensor is None:
            raise ValueError("truth perception needs the simulated pose sensor")
        obstacles, resolution = self.devices.pose_sensor.device_obstacles()
        oem_xy, oem_theta, seen = self.devices.pose_sensor.oem_poses_um()
        self._prepare(LabeledMap.from_obstacles(obstacles, resolution), oem_xy, oem_theta, seen)
        if self.surveyed:
            self._assign_initial_targets(0.0)
            self.devices.field.set_output(True)
        else:  # the stage process surveys the device first (III-I1), every module paused
            self.scheduler.paused = True

    def _prepare(self, labeled_map: LabeledMap, oem_xy: np.ndarray, oem_theta: np.ndarray,
                 seen: np.ndarray) -> None:
        """Everything that needs M and the OEMs' poses: roadmap, targets, obstacles, movers."""
        sc = self.scenario
        self.map = labeled_map
        resolution = labeled_map.resolution_um
        self.oem_xy = np.asarray(oem_xy, float).copy()
        self.oem_seen = np.asarray(seen, bool).copy()
        self.surveyed = bool(self.oem_seen.all())
        self.pathfinder = PathFinder(self.map.clearance_um, resolution, self.clearance_radius_um,
                                     sc.pathfinding.roadmap_milestones,
                                     sc.pathfinding.connect_neighbours,
                                     stream(self.seed, STREAM_ROADMAP))
        self.dropoff = Box.around(sc.areas.dropoff.center_mm, sc.areas.dropoff.size_mm)
        self.parking = Box.around(sc.areas.parking.center_mm, sc.areas.parking.size_mm)
        self.slots = parking_slots(self.parking, sc.areas.parking.slot_spacing_um,
                                   self.clearance_radius_um)
        self.slot_taken = np.zeros(len(self.slots), bool)
        keep_out = [self.dropoff.as_tuple(), self.parking.as_tuple()]
        region = self.map.free_region(self.clearance_radius_um, seed_xy_um=oem_xy)
        # Targets well apart (four clearance radii); on a crowded map the gap shrinks, in
        # fixed steps, down to patterns that just do not overlap.
        for gap in (4.0, 3.0, 2.0):
            try:
                self.targets_xy = self.map.sample_free_points(
                    region, sc.targets.count, stream(self.seed, STREAM_TARGETS), oem_xy,
                    gap * self.clearance_radius_um, keep_out)
                break
            except ValueError:
                if gap == 2.0:
                    raise
        # target state: 0 free, 1 assigned, 2 collected, 3 released
        self.target_state = np.zeros(len(self.targets_xy), np.int64)
        mo = sc.moving_obstacles
        rng = stream(self.seed, STREAM_OBSTACLES)
        is_cell = rng.uniform(size=mo.count) < mo.cell_fraction
        semi_axes = np.empty((mo.count, 2))
        for k in range(mo.count):
            if is_cell[k]:  # round-ish cells
                d = rng.uniform(*mo.cell_diameter_um)
                semi_axes[k] = d / 2, d / 2 * rng.uniform(0.8, 1.0)
            else:  # elongated debris
                d = rng.uniform(*mo.debris_size_um)
                semi_axes[k] = d / 2, d / 2 * rng.uniform(0.3, 0.8)
        obstacle_xy = self.map.sample_free_points(
            region, mo.count, rng, np.vstack([oem_xy, self.targets_xy]),
            self.clearance_radius_um + float(semi_axes.max(initial=0)) + 20, [])
        obstacle_theta = rng.uniform(-np.pi, np.pi, mo.count)
        self.movers = Movers.build(
            oem_xy, oem_theta,
            (sc.oems.max_acceleration_mm_s2 * 1e3, sc.oems.max_speed_mm_s * 1e3,
             sc.oems.max_angular_acceleration_rad_s2, sc.oems.max_angular_speed_rad_s),
            self.oem_radius_um, sc.oems.path_radius_um, sc.oems.allow_reverse,
            obstacle_xy, obstacle_theta, semi_axes,
            (mo.max_acceleration_mm_s2 * 1e3, mo.max_speed_mm_s * 1e3,
             mo.max_angular_acceleration_rad_s2, mo.max_angular_speed_rad_s))
        self.wander = WanderDraws([stream(self.seed, STREAM_WANDER, k) for k in range(mo.count)],
                                  len(self.movers.pos), self.movers.n_oems)
        pattern_radius = sc.oems.pattern_diameter_um / 2
        # The operating space: where an OEM's whole pattern lies inside the projected field.
        self.space = OperatingSpace(*self.calibration.projector_reach_um(pattern_radius))
        self.stage_xy = self._axis_now()
        self.box = self.space.box(self.stage_xy)
        if tuple(self.devices.projector.get_resolution_px()) != self.calibration.projector.resolution_px:
            raise ValueError(f"the calibration's DMD is {self.calibration.projector.resolution_px} px, "
                             f"the projector's {self.devices.projector.get_resolution_px()}")
        self.dmd_rotation_rad, um_per_dmd_px = self.calibration.dmd_frame()
        self.pattern_radius_px = pattern_radius / um_per_dmd_px
        self.dt_s = 1.0 / sc.modules.kinematics.rate_hz
        self.tasks = [OemTask() for _ in range(len(oem_xy))]
        self.last_inside_s = np.zeros(len(oem_xy))
        self.last_seen_s = np.zeros(len(oem_xy))
        self.servo_restarts = 0
        self.ready = True

    def _axis_now(self) -> np.ndarray:
        """The optical axis on the map, from the stage's odometry through the calibration."""
        return self.calibration.axis_um(np.asarray(self.devices.stage.get_position_um(), float))

    def _reach_um(self) -> tuple[float, float, float, float]:
        """Bounds on the map of where the stage can put the optical axis."""
        x0, y0, x1, y1 = self.devices.stage.get_limits_um()
        corners = np.array([self.calibration.axis_um(c) for c in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))])
        (a0, b0), (a1, b1) = corners.min(axis=0), corners.max(axis=0)
        return float(a0), float(b0), float(a1), float(b1)

    def _move_stage_to(self, axis_um: np.ndarray) -> float:
        """Start a stage move that brings the optical axis to ``axis_um`` (map); returns its duration."""
        odometry = self.calibration.odometry_um(axis_um)
        x0, y0, x1, y1 = self.devices.stage.get_limits_um()
        return self.devices.stage.set_position_um(float(np.clip(odometry[0], x0, x1)),
                                                  float(np.clip(odometry[1], y0, y1)))

    def _assign_initial_targets(self, now_s: float) -> None:
        """OR-Tools assignment on path lengths (III-F2), then the first destinations."""
        n_oems, n_targets = len(self.oem_xy), len(self.targets_xy)
        cost = np.full((n_oems, n_targets), np.inf)
        for i in range(n_oems):
            for j in range(n_targets):
                path = self.pathfinder.plan(self.oem_xy[i], self.targets_xy[j], Discs.empty())
                cost[i, j] = self.pathfinder.path_length_um(path)
        pairs = dict(assign_targets(cost))
        for i, task in enumerate(self.tasks):
            if i in pairs:
                self._send_to_target(i, pairs[i], now_s)
            else:
                self._send_to_parking(i, now_s)
        self.events.add(now_s, "assignment", pairs=[[i, j] for i, j in sorted(pairs.items())])

    # ------------------------------------------------------------------ task transitions
    def _send_to_target(self, oem: int, target: int, now_s: float) -> None:
        task = self.tasks[oem]
        task.phase = Phase.TO_TARGET
        task.target = target
        self.target_state[target] = 1
        task.new_destination(self.targets_xy[target], now_s)
        self.events.add(now_s, "assigned", oem=oem, target=target)

    def _send_to_dropoff(self, oem: int, now_s: float) -> None:
        task = self.tasks[oem]
        task.phase = Phase.TO_DROPOFF
        task.target = -1
        inner = self.dropoff.shrunk(self.clearance_radius_um)
        task.new_destination(inner.nearest_point(self.oem_xy[oem]), now_s)

    def _send_to_parking(self, oem: int, now_s: float) -> None:
        task = self.tasks[oem]
        task.phase = Phase.TO_PARKING
        task.target = -1
        free = np.flatnonzero(~self.slot_taken)
        if len(free) == 0:
            slot_xy = self.parking.shrunk(self.clearance_radius_um).nearest_point(self.oem_xy[oem])
        else:
            slot = int(free[np.argmin(np.linalg.norm(self.slots[free] - self.oem_xy[oem], axis=1))])
            self.slot_taken[slot] = True
            task.slot = slot
            slot_xy = self.slots[slot]
        task.new_destination(slot_xy, now_s)

    def _closest_free_target(self, oem: int) -> int | None:
        free = np.flatnonzero(self.target_state == 0)
        if len(free) == 0:
            return None
        gaps = np.linalg.norm(self.targets_xy[free] - self.oem_xy[oem], axis=1)
        return int(free[np.argmin(gaps)])

    def _next_after_cargo_change(self, oem: int, now_s: float) -> None:
        task = self.tasks[oem]
        nearest = self._closest_free_target(oem)
        if nearest is not None and len(task.cargo) < self.scenario.oems.cargo_capacity:
            self._send_to_target(oem, nearest, now_s)
        elif task.cargo:
            self._send_to_dropoff(oem, now_s)
        else:
            self._send_to_parking(oem, now_s)

    def _fail(self, oem: int, cause: str, now_s: float) -> None:
        task = self.tasks[oem]
        if task.target >= 0 and self.target_state[task.target] == 1:
            self.target_state[task.target] = 0
        if task.slot >= 0:
            self.slot_taken[task.slot] = False
        task.phase = Phase.FAILED
        task.failure_cause = cause
        task.finished_s = now_s
        self.movers.enabled[oem] = False
        self.movers.set_path(oem, None)
        self.events.add(now_s, "failure", oem=oem, cause=cause)

    # ------------------------------------------------------------------ modules
    def perception_step(self, now_s: float) -> Callable[[], None]:
        """OEM poses from the pose sensor, visual servoing of the patterns, lost OEMs.

        An OEM keeps its last observed pose while unseen. A light pattern farther
        than ``servo.leash_um`` from its OEM's observation restarts on it at rest:
        the trap has let go or lags too far behind (the paper keeps pattern and
        OEM close so that the DEP force suffices, IV-C). An active OEM unseen for
        ``servo.lost_after_s`` while its last pose lies inside the camera field,
        one radius from its edges, has left the field untrapped: ``oem_out_of_fov``.
        """
        if self.vision is not None:
            return self._vision_step(now_s)
        assert self.devices.pose_sensor is not None
        xy, theta, seen = self.devices.pose_sensor.oem_poses_um()
        return self._observation_update(now_s, xy, theta, seen, lambda i: "oem_out_of_fov")

    def _vision_step(self, now_s: float) -> Callable[[], None]:
        """Grab, detect, track, stitch (III-D, III-E); OEM i is track i of the tracker."""
        assert self.vision is not None
        observation = self.vision.observe(np.asarray(self.devices.stage.get_position_um(), float))
        matched, _new = self.vision.tracker.update(observation.xy_um, observation.theta_rad,
                                                   observation.apt, now_s)
        n = len(self.oem_xy)
        xy, theta = self.oem_xy.copy(), self.movers.theta[:n].copy()
        seen = np.zeros(n, bool)
        for track, detection in matched.items():
            if track < n:
                xy[track] = observation.xy_um[detection]
                theta[track] = observation.theta_rad[detection]
                seen[track] = True
        window = self.vision.stitch(observation)
        self.vision.stitcher.update_clearance(self.map.clearance_um, window,
                                              margin_um=4 * self.clearance_radius_um)
        for listener in self.perception_listeners:
            listener(now_s, observation, xy, seen)
        share = self.scenario.vision.overexposed_share

        def cause(i: int) -> str:
            glare = self.vision.overexposed_share(observation, self.oem_xy[i]) if self.vision else 0.0
            return "non_observable_oem" if glare >= share else "oem_out_of_fov"

        return self._observation_update(now_s, xy, theta, seen, cause)

    def _observation_update(self, now_s: float, xy: np.ndarray, theta: np.ndarray, seen: np.ndarray,
                            lost_cause: Callable[[int], str]) -> Callable[[], None]:
        """The update of one observation: poses, visual servoing, lost OEMs."""

        def apply() -> None:
            m = self.movers
            self.oem_xy = np.where(seen[:, None], xy, self.oem_xy)
            self.oem_seen = seen
            self.last_seen_s[seen] = now_s
            leash = self.scenario.servo.leash_um
            for i in map(int, np.flatnonzero(seen)):
                if not self.tasks[i].active:
                    continue
                if np.hypot(*(m.pos[i] - xy[i])) > leash:
                    m.pos[i] = xy[i]
                    m.theta[i] = theta[i]
                    m.vel[i] = 0.0
                    m.omega[i] = 0.0
                    self.servo_restarts += 1
            half = np.array(self.camera_field_um) / 2 - self.oem_radius_um
            for i in map(int, np.flatnonzero(~seen)):
                task = self.tasks[i]
                in_view = bool(np.all(np.abs(self.oem_xy[i] - self.stage_xy) <= half))
                if (task.active and in_view
                        and now_s - self.last_seen_s[i] > self.scenario.servo.lost_after_s):
                    self._fail(i, lost_cause(i), now_s)

        return apply

    def task_step(self, now_s: float) -> Callable[[], None] | None:
        sc = self.scenario
        dt_s = 1.0 / sc.modules.task.rate_hz
        for i, task in enumerate(self.tasks):
            if not task.active:
                continue
            xy = self.oem_xy[i]
            if task.phase is Phase.TO_TARGET:
                if np.linalg.norm(xy - self.targets_xy[task.target]) <= sc.targets.capture_radius_um:
                    self.target_state[task.target] = 2
                    task.cargo.append(task.target)
                    task.collected += 1
                    self.events.add(now_s, "pick_up", oem=i, target=task.target)
                    self._next_after_cargo_change(i, now_s)
                    continue
            elif task.phase is Phase.TO_DROPOFF:
                if self.dropoff.contains(xy):
                    for target in task.cargo:
                        self.target_state[target] = 3
                    task.released += len(task.cargo)
                    self.events.add(now_s, "release", oem=i, targets=list(task.cargo))
                    task.cargo = []
                    self._next_after_cargo_change(i, now_s)
                    continue
            elif task.phase is Phase.TO_PARKING:
                if (np.linalg.norm(xy - task.destination_um) <= sc.failure.park_tolerance_um
                        and np.hypot(*self.movers.vel[i]) < 0.01 * self.movers.s_max[i]):
                    task.phase = Phase.PARKED
                    task.finished_s = now_s
                    self.movers.enabled[i] = False
                    self.movers.set_path(i, None)
                    self.events.add(now_s, "parked", oem=i, slot=task.slot)
                    continue
            self._watch_progress(i, task, now_s, dt_s)
        if not any(task.active for task in self.tasks):
            self.end_s = now_s
            self.scheduler.finish()
        return None

    def _inside(self, oem: int) -> bool:
        """Whether the OEM is inside the projector operating space."""
        box, xy = self.box, self.oem_xy[oem]
        return bool(box[0] <= xy[0] <= box[2] and box[1] <= xy[1] <= box[3])

    def _watch_progress(self, i: int, task: OemTask, now_s: float, dt_s: float) -> None:
        """Failure rules of :mod:`twin.task`."""
        if self._inside(i):
            self.last_inside_s[i] = now_s
        rules = self.scenario.failure
        path = self.movers.path_of(i)
        remaining = (self.pathfinder.path_length_um(path) if path is not None
                     else float(np.linalg.norm(self.oem_xy[i] - task.destination_um)))
        if remaining < task.best_remaining_um - rules.progress_um:
            task.best_remaining_um = remaining
            task.last_progress_s = now_s
            task.travelled_since_progress_um = 0.0
            task.outside_since_progress_s = 0.0
            return
        task.travelled_since_progress_um += float(np.hypot(*self.movers.vel[i])) * dt_s
        if not self._inside(i):
            task.outside_since_progress_s += dt_s
        stalled_s = now_s - task.last_progress_s
        outside = task.outside_since_progress_s > 0.5 * stalled_s
        if (outside and stalled_s > rules.fov_wait_timeout_s) or (
                not outside and stalled_s > rules.stall_timeout_s):
            self._fail(i, classify_stall(task, now_s, rules.unstable_travel_um), now_s)

    def pathfinding_step(self, now_s: float) -> Callable[[], None]:
        """Replan every active OEM among moving obstacles and the other OEMs (III-F1)."""
        m = self.movers
        n_oems = m.n_oems
        moving = Discs(m.pos[n_oems:].copy(), m.radius[n_oems:].copy())
        blocked_moving = self.pathfinder.blocked_edges(moving)
        # How many OEM discs block each edge, and which edges each OEM blocks: an OEM is
        # not an obstacle to itself.
        blocked_by_oem = [self.pathfinder.blocked_edge_ids(
            Discs(self.oem_xy[k:k + 1], np.array([self.oem_radius_um]))) for k in range(n_oems)]
        oem_count = np.zeros(len(blocked_moving), np.int64)
        for ids in blocked_by_oem:
            oem_count[ids] += 1
        plans: dict[int, np.ndarray | None] = {}
        failures: dict[int, str | None] = {}
        for i, task in enumerate(self.tasks):
            if not task.active:
                continue
            others = [k for k in range(n_oems) if k != i]
            discs = Discs(np.vstack([moving.xy_um, self.oem_xy[others]]),
                          np.concatenate([moving.radius_um, np.full(len(others), self.oem_radius_um)]))
            own = np.zeros(len(blocked_moving), np.int64)
            own[blocked_by_oem[i]] = 1
            blocked = blocked_moving | (oem_count - own > 0)
            plans[i] = self.pathfinder.plan(self.oem_xy[i], task.destination_um, discs, blocked)
            if plans[i] is None:
                failures[i] = f"{self.pathfinder.last_failure}:{task.phase.value}"

        def apply() -> None:
            for i, path in plans.items():
                self.query_count += 1
                if path is None:
                    self.query_failures += 1
                    self.failure_kinds[failures[i]] = self.failure_kinds.get(failures[i], 0) + 1
                else:
                    m.set_path(i, path)

        return apply

    def kinematics_step(self, now_s: float) -> None:
        m = self.movers
        sc = self.scenario
        index = self.wander.next_index()
        kinematics_step(self.dt_s, m.pos, m.theta, m.vel, m.omega, m.acc, m.a_max, m.s_max,
                        m.alpha_max, m.omega_max, m.radius, m.kind, m.enabled, m.bounded, self.box,
                        m.allow_reverse, m.paths, m.path_len, m.path_node, m.path_radius,
                        self.map.clearance_um, self.map.resolution_um, self.wander.block, index,
                        sc.moving_obstacles.wander_rate, sc.moving_obstacles.wander_rate * 1e3,
                        sc.moving_obstacles.wander_strength_mm_s2 * 1e3, m.travelled)
        self._show_patterns()
        return None

    def _show_patterns(self) -> None:
        m = self.movers
        xy = m.pos[: m.n_oems]
        box = self.box
        lit = ((xy[:, 0] >= box[0]) & (xy[:, 0] <= box[2]) & (xy[:, 1] >= box[1])
               & (xy[:, 1] <= box[3]) & self.oem_seen & m.enabled[: m.n_oems])
        uv = self.calibration.map_to_dmd_px(xy[lit], self.stage_xy)
        self.devices.projector.show_patterns_px(uv, m.theta[: m.n_oems][lit] - self.dmd_rotation_rad,
                                                self.pattern_radius_px)

    def record_step(self, now_s: float) -> None:
        if not self.ready:
            return None
        t = round(now_s, 6)
        for i in range(self.movers.n_oems):
            x, y = self.oem_xy[i]
            self.trajectory_rows.append((t, i, float(x), float(y), float(self.movers.theta[i])))
        if self.progress and self.scenario.engine.progress_every_s > 0:
            every = self.scenario.engine.progress_every_s
            if int(now_s / every) != int((now_s - 1.0 / self.scenario.engine.record_hz) / every):
                done = sum(not task.active for task in self.tasks)
                print(f"  t={now_s:7.1f} s  finished {done}/{len(self.tasks)}", file=sys.stderr)
        return None

    def stage_process(self) -> Generator[Any, Any, None]:
        """Stage motion planning (III-G) at its rate; a move pauses all modules, field off."""
        sc = self.scenario
        period_s = 1.0 / sc.modules.stage_planning.rate_hz
        timing = self.scheduler.timings["stage_planning"]
        if self.vision is not None:
            yield from self._vision_survey()
        elif not self.surveyed:
            yield from self._survey()
        speeds = np.full(self.movers.n_oems, sc.oems.max_speed_mm_s * 1e3)
        k = 0
        while True:
            started = time.perf_counter()  # wall time feeds timing.json only
            paths, path_speeds, waits = [], [], []
            now = self.scheduler.now_s()
            for i, task in enumerate(self.tasks):
                path = self.movers.path_of(i) if task.active else None
                if path is not None:
                    paths.append(path)
                    path_speeds.append(speeds[i])
                    waits.append(now - self.last_inside_s[i])
            serve_first = None
            if sc.stage.max_wait_s > 0 and waits and max(waits) > sc.stage.max_wait_s:
                serve_first = int(np.argmax(waits))
            target = plan_stage(paths, np.asarray(path_speeds), self.stage_xy, self.space,
                                sc.stage.max_speed_mm_s * 1e3, self.reach_um,
                                sc.stage.candidate_count, sc.stage.min_gain,
                                float(np.hypot(*self.movers.vel[: self.movers.n_oems].T).sum()),
                                serve_first)
            timing.calls += 1
            timing.wall_s += time.perf_counter() - started
            if target is not None:
                now = self.scheduler.now_s()
                self.scheduler.paused = True
                self.devices.field.set_output(False)
                self.devices.projector.show_patterns_px(np.zeros((0, 2)), np.zeros(0), 0.0)
                duration = self._move_stage_to(target)
                self.movers.vel[: self.movers.n_oems] = 0.0
                yield self.scheduler.wait(duration, priority=0)
                while self.devices.stage.is_busy():
                    yield self.scheduler.wait(1.0 / self.scheduler.tick_hz, priority=0)
                self.stage_xy = self._axis_now()
                self.box = self.space.box(self.stage_xy)
                self.devices.field.set_output(True)
                self.scheduler.paused = False
                self.stage_moves += 1
                self.events.add(now, "stage_move", to_um=[round(float(v), 3) for v in target],
                                duration_s=round(duration, 6))
            k += 1
            delay_s = k * period_s - self.scheduler.now_s()
            if delay_s <= 0:
                k = int(self.scheduler.now_s() / period_s) + 1
                delay_s = k * period_s - self.scheduler.now_s()
            yield self.scheduler.wait(delay_s, priority=0)

    def _survey(self) -> Generator[Any, Any, None]:
        """Initialisation (III-I1): tile the device with camera fields until every OEM is seen.

        Runs before any other module, field off; then assigns the first targets.
        """
        seen_ever = self.oem_seen.copy()
        for axis in self._survey_tiles():
            if not len(seen_ever) or seen_ever.all():
                break
            duration = self._move_stage_to(np.array(axis))
            yield self.scheduler.wait(duration, priority=0)
            while self.devices.stage.is_busy():
                yield self.scheduler.wait(1.0 / self.scheduler.tick_hz, priority=0)
            assert self.devices.pose_sensor is not None
            xy, _theta, seen = self.devices.pose_sensor.oem_poses_um()
            fresh = seen & ~seen_ever
            self.oem_xy[fresh] = xy[fresh]
            seen_ever |= seen
        if not seen_ever.all():
            missing = np.flatnonzero(~seen_ever).tolist()
            raise RuntimeError(f"the initial survey did not find OEMs {missing}")
        self.movers.pos[: self.movers.n_oems] = self.oem_xy
        self.stage_xy = self._axis_now()
        self.box = self.space.box(self.stage_xy)
        self.last_seen_s[:] = self.scheduler.now_s()
        self.surveyed = True
        self._assign_initial_targets(self.scheduler.now_s())
        self.devices.field.set_output(True)
        self.scheduler.paused = False

    def _survey_tiles(self) -> list[tuple[float, float]]:
        """Optical-axis positions (map) whose camera fields tile the stage's reach, overlapping
        by a tenth of a field, in serpentine order (short stage moves)."""
        x0, y0, x1, y1 = self.reach_um
        half_w, half_h = self.camera_field_um[0] / 2, self.camera_field_um[1] / 2
        xs = np.linspace(x0 + half_w, x1 - half_w, max(int(np.ceil((x1 - x0) / (1.8 * half_w))), 1))
        ys = np.linspace(y0 + half_h, y1 - half_h, max(int(np.ceil((y1 - y0) / (1.8 * half_h))), 1))
        if x1 - x0 <= 2 * half_w:
            xs = np.array([(x0 + x1) / 2])
        if y1 - y0 <= 2 * half_h:
            ys = np.array([(y0 + y1) / 2])
        return [(float(x), float(y)) for row, y in enumerate(ys)
                for x in (xs if row % 2 == 0 else xs[::-1])]

    def _vision_survey(self) -> Generator[Any, Any, None]:
        """Initialisation with vision (III-D, III-I1): tile the device, stitch M, find the OEMs.

        Field off throughout; OEMs found in several tiles are merged (closer than m_s / 2).
        Then the roadmap, targets and first assignment, as with ground truth.
        """
        assert self.vision is not None
        found_xy: list[np.ndarray] = []
        found_theta: list[float] = []
        found_apt: list[np.ndarray] = []
        for axis in self._survey_tiles():
            duration = self._move_stage_to(np.array(axis))
            yield self.scheduler.wait(duration, priority=0)
            while self.devices.stage.is_busy():
                yield self.scheduler.wait(1.0 / self.scheduler.tick_hz, priority=0)
            observation = self.vision.observe(np.asarray(self.devices.stage.get_position_um(), float))
            self.vision.stitch(observation)
            for k in range(len(observation.xy_um)):
                p = observation.xy_um[k]
                if all(np.hypot(*(p - q)) >= self.oem_radius_um for q in found_xy):
                    found_xy.append(p)
                    found_theta.append(float(observation.theta_rad[k]))
                    found_apt.append(observation.apt[k])
        if not found_xy:
            raise RuntimeError("the initial survey found no OEM")
        now = self.scheduler.now_s()
        xy = np.array(found_xy)
        for k in range(len(xy)):
            self.vision.tracker.add(xy[k], found_theta[k], found_apt[k], now)
        stitcher = self.vision.stitcher
        self._prepare(LabeledMap(stitcher.obstacles.astype(bool), stitcher.resolution_um,
                                 stitcher.clearance_um()), xy, np.array(found_theta),
                      np.ones(len(xy), bool))
        self.events.add(now, "survey", oems_found=len(xy))
        self.last_seen_s[:] = now
        self._assign_initial_targets(now)
        self.devices.field.set_output(True)
        self.scheduler.paused = False

    def attach(self) -> None:
        """Register every module with the scheduler at its configured rate."""
        sc = self.scenario.modules
        s = self.scheduler
        s.add(_Named("perception", self.perception_step), sc.perception.rate_hz,
              sc.perception.latency_s)
        s.add(_Named("task", self.task_step), sc.task.rate_hz, sc.task.latency_s)
        s.add(_Named("pathfinding", self.pathfinding_step), sc.pathfinding.rate_hz,
              sc.pathfinding.latency_s)
        s.add(_Named("kinematics", self.kinematics_step), sc.kinematics.rate_hz,
              sc.kinematics.latency_s)
        s.add(_Named("recorder", self.record_step), self.scenario.engine.record_hz,
              runs_during_stage_motion=True)
        s.add_process("stage_planning", self.stage_process)

    def finalise(self, end_s: float) -> None:
        """At the time limit every unfinished OEM fails by the classification rules."""
        for i, task in enumerate(self.tasks):
            if task.active:
                self._fail(i, classify_stall(task, end_s, self.scenario.failure.unstable_travel_um),
                           end_s)
        if self.end_s is None:
            self.end_s = end_s


@dataclass
class _Named:
    name: str
    step: Callable[[float], Callable[[], None] | None]
