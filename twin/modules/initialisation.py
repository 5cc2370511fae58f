"""Initialisation (III-I1): the map, the roadmap, the targets, the movers; the first survey.

:func:`prepare` builds everything that needs M and the OEMs' poses; the surveys
are run by the stage-planning process before any other module (every module
paused, field off): with ground truth when the camera does not see every OEM,
with vision always (tile the stage's reach, stitch M, find the OEMs).
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any

import numpy as np

from hardware.interfaces import PoseSensor, Projector
from twin.engine import Scheduler
from twin.interlock import Fault
from twin.mapping import LabeledMap
from twin.perception.pipeline import VisionPerception
from twin.planning.assignment import assign_targets
from twin.planning.parking import keep_open_chooser
from twin.planning.planner import Discs, PlanningWorld, path_length_um, plan_one
from twin.planning.registry import scenario_planner
from twin.planning.routing import plan_routes
from twin.planning.stage_motion import OperatingSpace
from twin.registry import Movers, WanderDraws
from twin.state import LoopState
from twin.task import TARGET_ASSIGNED, Box, Harvest, parking_slots

# SeedSequence spawn keys of the control framework's random streams (physics uses 100+).
STREAM_ROADMAP = 201
STREAM_TARGETS = 202
STREAM_OBSTACLES = 203
STREAM_WANDER = 204


def stream(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def prepare(state: LoopState, projector: Projector, labeled_map: LabeledMap, oem_xy: np.ndarray,
            oem_theta: np.ndarray, seen: np.ndarray) -> None:
    """Everything that needs M and the OEMs' poses: roadmap, targets, obstacles, movers."""
    sc = state.scenario
    seed = state.seed
    state.map = labeled_map
    resolution = labeled_map.resolution_um
    state.oem_xy = np.asarray(oem_xy, float).copy()
    state.oem_seen = np.asarray(seen, bool).copy()
    state.surveyed = bool(state.oem_seen.all())
    state.planner = scenario_planner(sc.pathfinding)
    state.planner.prepare(PlanningWorld(labeled_map.clearance_um, resolution,
                                        state.clearance_radius_um, state.oem_radius_um,
                                        sc.oems.max_speed_mm_s * 1e3,
                                        sc.pathfinding.start_slack_px,
                                        sc.pathfinding.start_near_oems),
                          stream(seed, STREAM_ROADMAP))
    dropoff = Box.around(sc.areas.dropoff.center_mm, sc.areas.dropoff.size_mm)
    parking = Box.around(sc.areas.parking.center_mm, sc.areas.parking.size_mm)
    slots = parking_slots(parking, sc.areas.parking.slot_spacing_um, state.clearance_radius_um)
    keep_out = [dropoff.as_tuple(), parking.as_tuple()]
    region = labeled_map.free_region(state.clearance_radius_um, seed_xy_um=oem_xy)
    # Targets well apart (four clearance radii); on a crowded map the gap shrinks, in
    # fixed steps, down to patterns that just do not overlap.
    for gap in (4.0, 3.0, 2.0) if sc.targets.positions_um is None else ():
        try:
            targets_xy = labeled_map.sample_free_points(
                region, sc.targets.count, stream(seed, STREAM_TARGETS), oem_xy,
                gap * state.clearance_radius_um, keep_out)
            break
        except ValueError:
            if gap == 2.0:
                raise
    if sc.targets.positions_um is not None:
        targets_xy = np.asarray(sc.targets.positions_um, float).reshape(-1, 2)
    state.harvest = Harvest(len(oem_xy), targets_xy, dropoff, parking, slots,
                            sc.oems.cargo_capacity, state.clearance_radius_um, state.events)
    if sc.areas.parking.order in ("keep_open", "deep_first"):
        deep = sc.areas.parking.order == "deep_first"
        state.harvest.slot_chooser = keep_open_chooser(
            lambda: state.map.clearance_um, state.map.resolution_um, state.clearance_radius_um,
            slots, np.array(sc.areas.dropoff.center_mm) * 1e3 if deep else None,
            state.oem_radius_um + 2 * state.clearance_radius_um if deep else None)
    mo = sc.moving_obstacles
    rng = stream(seed, STREAM_OBSTACLES)
    is_cell = rng.uniform(size=mo.count) < mo.cell_fraction
    semi_axes = np.empty((mo.count, 2))
    for k in range(mo.count):
        if is_cell[k]:  # round-ish cells
            d = rng.uniform(*mo.cell_diameter_um)
            semi_axes[k] = d / 2, d / 2 * rng.uniform(0.8, 1.0)
        else:  # elongated debris
            d = rng.uniform(*mo.debris_size_um)
            semi_axes[k] = d / 2, d / 2 * rng.uniform(0.3, 0.8)
    obstacle_xy = labeled_map.sample_free_points(
        region, mo.count, rng, np.vstack([oem_xy, targets_xy]),
        state.clearance_radius_um + float(semi_axes.max(initial=0)) + 20, [])
    obstacle_theta = rng.uniform(-np.pi, np.pi, mo.count)
    state.movers = Movers.build(
        oem_xy, oem_theta,
        (sc.oems.max_acceleration_mm_s2 * 1e3, sc.oems.max_speed_mm_s * 1e3,
         sc.oems.max_angular_acceleration_rad_s2, sc.oems.max_angular_speed_rad_s),
        state.oem_radius_um, sc.oems.path_radius_um, sc.oems.allow_reverse,
        obstacle_xy, obstacle_theta, semi_axes,
        (mo.max_acceleration_mm_s2 * 1e3, mo.max_speed_mm_s * 1e3,
         mo.max_angular_acceleration_rad_s2, mo.max_angular_speed_rad_s))
    state.wander = WanderDraws([stream(seed, STREAM_WANDER, k) for k in range(mo.count)],
                               len(state.movers.pos), state.movers.n_oems)
    pattern_radius = sc.oems.pattern_diameter_um / 2
    # The operating space: where an OEM's whole pattern lies inside the projected field.
    state.space = OperatingSpace(*state.calibration.projector_reach_um(pattern_radius))
    state.stage_xy = state.stage.axis_now_um()
    state.box = state.space.box(state.stage_xy)
    if tuple(projector.get_resolution_px()) != state.calibration.projector.resolution_px:
        raise ValueError(f"the calibration's DMD is {state.calibration.projector.resolution_px} px, "
                         f"the projector's {projector.get_resolution_px()}")
    state.dmd_rotation_rad, um_per_dmd_px = state.calibration.dmd_frame()
    state.pattern_radius_px = pattern_radius / um_per_dmd_px
    state.dt_s = 1.0 / sc.modules.kinematics.rate_hz
    state.last_inside_s = np.zeros(len(oem_xy))
    state.last_seen_s = np.zeros(len(oem_xy))
    state.ready = True


def assign_initial_targets(state: LoopState, now_s: float) -> None:
    """OR-Tools assignment on path lengths (III-F2), then the first destinations."""
    harvest = state.harvest
    n_oems, n_targets = len(state.oem_xy), len(harvest.targets_xy)
    cost = np.full((n_oems, n_targets), np.inf)
    for i in range(n_oems):
        for j in range(n_targets):
            path = plan_one(state.planner, state.oem_xy[i], harvest.targets_xy[j], Discs.empty())
            cost[i, j] = path_length_um(path)
    sc = state.scenario
    if sc.targets.routing == "cvrp" and sc.oems.cargo_capacity > 1:
        routes = _cvrp_routes(state, cost)
        for i, route in enumerate(routes):
            harvest.tasks[i].route = route[1:]
            harvest.target_state[route[1:]] = TARGET_ASSIGNED  # held for it
        pairs = {i: route[0] for i, route in enumerate(routes) if route}
        state.events.add(now_s, "routes", routes=routes)
    else:
        pairs = dict(assign_targets(cost))
    for i in range(n_oems):
        if i in pairs:
            harvest.send_to_target(i, pairs[i], now_s)
        else:
            harvest.send_to_parking(i, state.oem_xy[i], now_s)
    state.events.add(now_s, "assignment", pairs=[[i, j] for i, j in sorted(pairs.items())])


def _cvrp_routes(state: LoopState, start_cost_um: np.ndarray) -> list[list[int]]:
    """targets.routing = "cvrp": each OEM's first trip, over path lengths (um)."""
    harvest = state.harvest
    targets = harvest.targets_xy
    between = np.zeros((len(targets), len(targets)))
    for j in range(len(targets)):
        for k in range(len(targets)):
            if j != k:
                path = plan_one(state.planner, targets[j], targets[k], Discs.empty())
                between[j, k] = path_length_um(path)
    inner = harvest.dropoff.shrunk(state.clearance_radius_um)
    to_dropoff = np.array([path_length_um(plan_one(state.planner, t, inner.nearest_point(t),
                                                   Discs.empty())) for t in targets])
    return plan_routes(start_cost_um, between, to_dropoff, state.scenario.oems.cargo_capacity)


def survey_tiles(state: LoopState) -> list[tuple[float, float]]:
    """Optical-axis positions (map) whose camera fields tile the stage's reach, overlapping
    by a tenth of a field, in serpentine order (short stage moves)."""
    x0, y0, x1, y1 = state.reach_um
    half_w, half_h = state.camera_field_um[0] / 2, state.camera_field_um[1] / 2
    xs = np.linspace(x0 + half_w, x1 - half_w, max(int(np.ceil((x1 - x0) / (1.8 * half_w))), 1))
    ys = np.linspace(y0 + half_h, y1 - half_h, max(int(np.ceil((y1 - y0) / (1.8 * half_h))), 1))
    if x1 - x0 <= 2 * half_w:
        xs = np.array([(x0 + x1) / 2])
    if y1 - y0 <= 2 * half_h:
        ys = np.array([(y0 + y1) / 2])
    return [(float(x), float(y)) for row, y in enumerate(ys)
            for x in (xs if row % 2 == 0 else xs[::-1])]


class Surveys:
    """The initial surveys (III-I1, III-D), run by the stage-planning process; each moves the
    stage through ``move`` (a generator that returns when the stage has settled)."""

    def __init__(self, state: LoopState, scheduler: Scheduler, projector: Projector,
                 move: Any) -> None:
        self.state = state
        self.scheduler = scheduler
        self.projector = projector
        self.move = move

    def with_truth(self, pose_sensor: PoseSensor) -> Generator[Any, Any, None]:
        """Tile the device with camera fields until every OEM has been seen; then the first
        assignment."""
        state = self.state
        seen_ever = state.oem_seen.copy()
        for axis in survey_tiles(state):
            if not len(seen_ever) or seen_ever.all():
                break
            yield from self.move(np.array(axis))
            xy, _theta, seen = pose_sensor.oem_poses_um()
            fresh = seen & ~seen_ever
            state.oem_xy[fresh] = xy[fresh]
            seen_ever |= seen
        if not seen_ever.all():
            missing = np.flatnonzero(~seen_ever).tolist()
            raise RuntimeError(f"the initial survey did not find OEMs {missing}")
        state.movers.pos[: state.movers.n_oems] = state.oem_xy
        state.stage_xy = state.stage.axis_now_um()
        state.box = state.space.box(state.stage_xy)
        state.last_seen_s[:] = self.scheduler.now_s()
        state.surveyed = True
        now = self.scheduler.now_s()
        yield from self.scheduler.compute("initialisation", lambda: assign_initial_targets(state, now))

    def with_vision(self, vision: VisionPerception) -> Generator[Any, Any, None]:
        """Tile the device, stitch M, find the OEMs (merged closer than m_s / 2); then the
        roadmap, targets and first assignment, as with ground truth."""
        state = self.state
        found_xy: list[np.ndarray] = []
        found_theta: list[float] = []
        found_apt: list[np.ndarray] = []
        last_frame_s = [-np.inf]
        for axis in survey_tiles(state):
            yield from self.move(np.array(axis))
            odometry = state.stage.odometry_now_um()

            def look(odometry: np.ndarray = odometry) -> Any:
                observation = vision.observe(odometry)
                if observation.frame.timestamp_s <= last_frame_s[0]:
                    # An old frame would be stitched at the new stage position: ghosts in M.
                    raise Fault("frame_gap", "the camera delivered no new frame to the survey")
                last_frame_s[0] = observation.frame.timestamp_s
                vision.stitch(observation)
                return observation

            observation = yield from self.scheduler.compute("survey", look)
            for k in range(len(observation.xy_um)):
                p = observation.xy_um[k]
                if all(np.hypot(*(p - q)) >= state.oem_radius_um for q in found_xy):
                    found_xy.append(p)
                    found_theta.append(float(observation.theta_rad[k]))
                    found_apt.append(observation.apt[k])
        if not found_xy:
            raise RuntimeError("the initial survey found no OEM")
        now = self.scheduler.now_s()
        xy = np.array(found_xy)
        for k in range(len(xy)):
            vision.tracker.add(xy[k], found_theta[k], found_apt[k], now)
        stitcher = vision.stitcher

        def initialise() -> None:  # the roadmap takes seconds: on a worker in wall-clock time
            prepare(state, self.projector, LabeledMap(stitcher.obstacles.astype(bool),
                                                      stitcher.resolution_um, stitcher.clearance_um()),
                    xy, np.array(found_theta), np.ones(len(xy), bool))
            state.events.add(now, "survey", oems_found=len(xy))
            state.last_seen_s[:] = now
            assign_initial_targets(state, now)

        yield from self.scheduler.compute("initialisation", initialise)
