"""Simulated backends of the device interfaces, built on a :mod:`physics` world.

The rig's true optics and stage errors come from the scenario; the control
loop sees them only through these devices. ``SimulatedRig.truth`` is for the
run record (scoring), never for the loop.

The devices share one physical world and may be called from several threads
(a wall-clock run grabs frames on a worker while kinematics shows patterns):
every access to the world holds the rig's lock; a frame is rendered outside it
from a copy of the scene.
"""

from __future__ import annotations

import hashlib
import json
import threading
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import cv2
import numpy as np

from hardware.interfaces import (
    CalibrationFilter,
    Camera,
    FieldGenerator,
    Frame,
    PoseSensor,
    Projector,
    XYStage,
    checked_patterns,
)
from physics.dep import DepParameters, DepWorld, FreeBodies, Patch
from physics.device_map import DeviceMap, KeepOut, generate_device_map
from physics.optics import CameraModel, ProjectorModel, rotation
from physics.render import BrightfieldRenderer, Scene
from physics.target import DotGridTarget
from physics.world import KinematicWorld, place_discs
from scenarios.loader import ScenarioError
from scenarios.map_image import map_image_obstacles
from scenarios.oem_geometry import CogwheelGeometry
from scenarios.rig import RigParameters
from scenarios.schema import Scenario

# SeedSequence spawn keys of the physical world's random streams (the twin uses 200+).
STREAM_DEVICE_MAP = 101
STREAM_OEM_PLACEMENT = 102
STREAM_DEP = 103
STREAM_FREE_BODIES = 104
STREAM_RENDERER = 105
STREAM_DAMAGE = 106
# 107: the rig's true parameters (scenarios/rig.py STREAM_RIG).

World = KinematicWorld | DepWorld


def stream(seed: int, *key: int) -> np.random.Generator:
    """An independent generator for one consumer of the run's seed."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def area_keep_outs(scenario: Scenario, margin_um: float, camera_rotation_rad: float = 0.0
                   ) -> list[KeepOut]:
    """The drop-off and parking boxes on the device (um), grown by ``margin_um``.

    The scenario states them on the loop's map, whose axes are the camera's: on the device
    they are rotated by the camera's rotation; each keep-out is the rotated box's bounds.
    """
    boxes = []
    turn = rotation(camera_rotation_rad)
    for area in (scenario.areas.dropoff, scenario.areas.parking):
        cx, cy = area.center_mm[0] * 1000, area.center_mm[1] * 1000
        hw, hh = area.size_mm[0] * 500 + margin_um, area.size_mm[1] * 500 + margin_um
        corners = np.array([[cx - hw, cy - hh], [cx + hw, cy - hh], [cx + hw, cy + hh],
                            [cx - hw, cy + hh]]) @ turn.T
        (x0, y0), (x1, y1) = corners.min(axis=0), corners.max(axis=0)
        boxes.append(KeepOut(float(x0), float(y0), float(x1), float(y1)))
    return boxes


class SimXYStage(XYStage):
    """Trapezoidal moves under acceleration and speed limits, then settling (odometry um)."""

    def __init__(self, clock_s: Callable[[], float], start_um: tuple[float, float],
                 limits_um: tuple[float, float, float, float], max_speed_um_s: float,
                 max_acceleration_um_s2: float, settle_time_s: float) -> None:
        self._clock_s = clock_s
        # (from, to, start s, end s), replaced whole so that a reader on another thread
        # never sees half a move
        start = np.asarray(start_um, float)
        self._move = (start, start, 0.0, 0.0)
        self._limits = limits_um
        self._v = max_speed_um_s
        self._a = max_acceleration_um_s2
        self._settle_s = settle_time_s

    def move_duration_s(self, distance_um: float) -> float:
        if distance_um <= 0:
            return 0.0
        if distance_um >= self._v**2 / self._a:
            return distance_um / self._v + self._v / self._a + self._settle_s
        return 2.0 * np.sqrt(distance_um / self._a) + self._settle_s

    def get_position_um(self) -> tuple[float, float]:
        now = self._clock_s()
        start_xy, end_xy, start_s, end_s = self._move
        if now >= end_s:
            return float(end_xy[0]), float(end_xy[1])
        share = (now - start_s) / (end_s - start_s)
        x, y = start_xy + share * (end_xy - start_xy)
        return float(x), float(y)

    def set_position_um(self, x_um: float, y_um: float) -> float:
        x0, y0, x1, y1 = self._limits
        if not (x0 <= x_um <= x1 and y0 <= y_um <= y1):
            raise ValueError(f"stage target ({x_um:.1f}, {y_um:.1f}) um is outside its limits")
        start_xy = np.asarray(self.get_position_um())
        end_xy = np.array([x_um, y_um], float)
        start_s = self._clock_s()
        duration = self.move_duration_s(float(np.linalg.norm(end_xy - start_xy)))
        self._move = (start_xy, end_xy, start_s, start_s + duration)
        return duration

    def is_busy(self) -> bool:
        return self._clock_s() < self._move[3]

    def get_limits_um(self) -> tuple[float, float, float, float]:
        return self._limits


class Optics:
    """Where the camera's optical axis lies on the device for a stage odometry reading.

    ``axis = stage_to_device @ odometry``: the true s and theta of III-C2.
    """

    def __init__(self, stage: SimXYStage, camera: CameraModel, projector: ProjectorModel,
                 odometry_scale: float, odometry_rotation_rad: float) -> None:
        self.stage = stage
        self.camera = camera
        self.projector = projector
        self.stage_to_device = odometry_scale * rotation(odometry_rotation_rad)

    def axis_um(self) -> np.ndarray:
        return self.stage_to_device @ np.asarray(self.stage.get_position_um(), float)


class SimProjector(Projector):
    """The DMD, projecting through the true projector mapping at the stage's current position.

    Ring patterns act on the physics (DEP traps); a DMD image (``show_image``, for
    calibration) is only seen by the camera, so the field must be off while one is shown.
    """

    def __init__(self, world: World, optics: Optics, clock_s: Callable[[], float],
                 lock: threading.RLock) -> None:
        self._world = world
        self._optics = optics
        self._clock_s = clock_s
        self._lock = lock
        self.image: np.ndarray | None = None  # the DMD image shown, if any
        self.image_version = 0

    def show_image(self, mask: np.ndarray) -> None:
        mask = np.asarray(mask)
        width, height = self.get_resolution_px()
        if mask.shape != (height, width):
            raise ValueError(f"a DMD image must be {height} x {width} (rows x columns), got {mask.shape}")
        with self._lock:
            if self._world.field_on and mask.any():
                raise ValueError("the simulated rig models DEP for ring patterns only: switch the "
                                 "field off before showing a DMD image")
            self._world.advance_to(self._clock_s())
            self._world.show_patterns(np.zeros((0, 2)), np.zeros(0), 0.0)
            self.image = mask.astype(bool) if mask.any() else None
            self.image_version += 1

    def get_resolution_px(self) -> tuple[int, int]:
        return self._optics.projector.resolution_px

    def show_patterns_px(self, uv_px: np.ndarray, theta_rad: np.ndarray, radius_px: float) -> None:
        uv_px = np.asarray(uv_px, float)
        count = len(uv_px) if uv_px.ndim == 2 else -1
        self.show_pattern_sequence_px(np.array([self._clock_s()]), np.array([count]), uv_px,
                                      theta_rad, radius_px)

    def show_pattern_sequence_px(self, times_s: np.ndarray, counts: np.ndarray, uv_px: np.ndarray,
                                 theta_rad: np.ndarray, radius_px: float) -> None:
        uv_px, theta_rad = checked_patterns(uv_px, theta_rad, radius_px)
        counts = np.asarray(counts, np.int64)
        if counts.shape != np.shape(times_s) or np.any(counts < 0) or counts.sum() != len(uv_px):
            raise ValueError(f"a pattern sequence needs one time and one count per set, counts "
                             f"summing to the {len(uv_px)} patterns")
        o = self._optics
        theta = theta_rad + o.projector.rotation_rad + o.camera.rotation_rad
        radius_um = radius_px * o.projector.um_per_px_mean * o.projector.mean_scale
        with self._lock:
            if self.image is not None:
                self.image = None
                self.image_version += 1
            # The stage rests while patterns show (kinematics pauses during moves): one axis.
            xy = o.projector.dmd_to_device_um(uv_px, o.axis_um(), o.camera.rotation_rad)
            self._world.show_pattern_sequence(np.asarray(times_s, float), counts, xy, theta,
                                              radius_um)


class SimCalibrationFilter(CalibrationFilter):
    def __init__(self) -> None:
        self._in = False

    def set_in(self, inserted: bool) -> None:
        self._in = bool(inserted)

    def is_in(self) -> bool:
        return self._in


class SimFieldGenerator(FieldGenerator):
    def __init__(self, world: World, clock_s: Callable[[], float], lock: threading.RLock) -> None:
        self._world = world
        self._clock_s = clock_s
        self._lock = lock
        self._frequency_hz = 30e3  # II-B: 30 kHz, 30 Vpp
        self._amplitude_vpp = 30.0

    def set_output(self, on: bool) -> None:
        with self._lock:
            self._world.advance_to(self._clock_s())
            self._world.set_field(on)

    def get_output(self) -> bool:
        return self._world.field_on

    def emergency_off(self) -> None:
        # The twin's direct path: the world's field goes off now, without integrating the
        # physics up to now first (that can wait for the next access).
        self._world.set_field(False)

    def set_frequency_hz(self, frequency_hz: float) -> None:
        if frequency_hz <= 0:
            raise ValueError("frequency must be positive")
        self._frequency_hz = frequency_hz

    def set_amplitude_vpp(self, amplitude_vpp: float) -> None:
        if amplitude_vpp < 0:
            raise ValueError("amplitude must not be negative")
        with self._lock:
            self._world.advance_to(self._clock_s())
            self._amplitude_vpp = amplitude_vpp
            if isinstance(self._world, DepWorld):
                self._world.amplitude_vpp = amplitude_vpp


class SimCamera(Camera):
    """Frames rendered from the physical world at the stage's current position.

    With a target placed (``SimulatedRig.place_target``) the camera sees the target instead
    of the device; with the calibration filter in, it also sees the DMD image shown.
    """

    LIGHT_LEVEL = 90  # radiance that a fully lit DMD element adds (8-bit scale)

    def __init__(self, world: World, optics: Optics, clock_s: Callable[[], float],
                 renderer_factory: Callable[[], BrightfieldRenderer], bit_depth: int,
                 exposure_ms: float, oem_damage: np.ndarray, projector: SimProjector,
                 light_filter: SimCalibrationFilter, psf_sigma_px: float,
                 lock: threading.RLock) -> None:
        self._lock = lock
        self.oem_damage = oem_damage
        self._world = world
        self._optics = optics
        self._clock_s = clock_s
        self._factory = renderer_factory
        self._renderer: BrightfieldRenderer | None = None  # built on the first snap (~1 s)
        self._bit_depth = bit_depth
        self._nominal_exposure_ms = exposure_ms
        self._exposure_ms = exposure_ms
        self._projector = projector
        self._filter = light_filter
        self._psf_sigma_px = psf_sigma_px
        self.target: DotGridTarget | None = None
        self._target_cache: tuple[tuple[float, float], np.ndarray] | None = None
        self._dmd_grid: np.ndarray | None = None
        self._light_cache: tuple[int, np.ndarray] | None = None

    def scene(self) -> Scene:
        """A copy of what the camera would see now (the world may move on meanwhile)."""
        w = self._world
        if isinstance(w, DepWorld):
            return Scene(w.oem_xy_um.copy(), w.oem_theta_rad.copy(), w.free_xy_um, w.free_theta_rad,
                         w.free.radius_um, w.free.is_cell, self.oem_damage)
        empty = np.zeros(0)
        return Scene(w.oem_xy_um.copy(), w.oem_theta_rad.copy(), np.zeros((0, 2)), empty, empty,
                     np.zeros(0, bool), self.oem_damage)

    def _target_levels(self, renderer: BrightfieldRenderer, axis_um: np.ndarray) -> np.ndarray:
        assert self.target is not None
        key = (float(axis_um[0]), float(axis_um[1]))
        if self._target_cache is None or self._target_cache[0] != key:
            levels = self.target.levels(self._optics.camera, renderer.undistortion_grid_px, axis_um,
                                        renderer.levels.background, renderer.levels.outside_device,
                                        self._psf_sigma_px)
            self._target_cache = (key, levels)
        return self._target_cache[1]

    def _light_levels(self) -> np.ndarray | None:
        """The projected DMD image as the camera sees it (uint8 levels), or None."""
        image = self._projector.image
        if not self._filter.is_in() or image is None:
            return None
        if self._light_cache is None or self._light_cache[0] != self._projector.image_version:
            if self._dmd_grid is None:  # once per rig (a few seconds): camera px -> DMD px
                self._dmd_grid = self._optics.projector.dmd_grid_for_camera(self._optics.camera)
            lit = cv2.remap(image.astype(np.float32) * self.LIGHT_LEVEL, self._dmd_grid, None,
                            cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
            if self._psf_sigma_px > 0:
                lit = cv2.GaussianBlur(lit, (0, 0), self._psf_sigma_px)
            self._light_cache = (self._projector.image_version,
                                 np.clip(np.round(lit), 0, 255).astype(np.uint8))
        return self._light_cache[1]

    def warm_up(self, light: bool = False) -> None:
        """Build the renderer now (about 1 s) rather than at the first frame: a wall-clock run
        cannot wait for it. ``light``: also the map from camera to DMD pixels (a few seconds)
        by which the camera sees DMD images (calibration)."""
        if self._renderer is None:
            self._renderer = self._factory()
        if light and self._dmd_grid is None:
            self._dmd_grid = self._optics.projector.dmd_grid_for_camera(self._optics.camera)

    def snap(self) -> Frame:
        with self._lock:
            now = self._clock_s()
            self._world.advance_to(now)
            axis = self._optics.axis_um()
            scene = self.scene() if self.target is None else None
        if self._renderer is None:
            self._renderer = self._factory()
        gain = self._exposure_ms / self._nominal_exposure_ms
        light = self._light_levels()
        if scene is not None:
            return Frame(self._renderer.render(axis, scene, gain, light), now, self._exposure_ms)
        levels = self._target_levels(self._renderer, axis)
        if light is not None:
            levels = cv2.add(levels, light)
        return Frame(self._renderer.expose(levels, gain), now, self._exposure_ms)

    def peek(self) -> Frame:
        """A frame like :meth:`snap` that leaves the sensor's noise sequence where it was, so
        that the frames the run itself takes stay the same (a replay's extra frames)."""
        if self._renderer is None:
            self._renderer = self._factory()
        saved = self._renderer.noise_state
        try:
            return self.snap()
        finally:
            self._renderer.noise_state = saved

    def get_shape_px(self) -> tuple[int, int]:
        return self._optics.camera.height_px, self._optics.camera.width_px

    def get_bit_depth(self) -> int:
        return self._bit_depth

    def get_exposure_ms(self) -> float:
        return self._exposure_ms

    def set_exposure_ms(self, exposure_ms: float) -> None:
        if not exposure_ms > 0:
            raise ValueError(f"exposure must be positive (got {exposure_ms} ms)")
        self._exposure_ms = float(exposure_ms)


class TruthSensor(PoseSensor):
    """Ground-truth poses; with ``camera_limited`` only of OEMs whose centre the camera sees."""

    def __init__(self, world: World, optics: Optics, clock_s: Callable[[], float],
                 camera_limited: bool, lock: threading.RLock) -> None:
        self._world = world
        self._optics = optics
        self._clock_s = clock_s
        self._camera_limited = camera_limited
        self._lock = lock

    def oem_poses_um(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        with self._lock:
            self._world.advance_to(self._clock_s())
            xy = self._world.oem_xy_um.copy()
            theta = self._world.oem_theta_rad.copy()
            axis = self._optics.axis_um()
        seen = np.ones(len(xy), bool)
        if self._camera_limited:
            seen = self._optics.camera.sees(xy, axis)
        return xy, theta, seen

    def device_obstacles(self) -> tuple[np.ndarray, float]:
        return self._world.device.obstacles, self._world.device.resolution_um


def _given_starts(device: DeviceMap, starts_um: np.ndarray, radius_um: float) -> np.ndarray:
    """The scenario's OEM starts, each checked to leave the OEM clear of the device's structures;
    raises ValueError naming the first that does not."""
    clearance = device.clearance_um()
    for k, (x, y) in enumerate(starts_um):
        row, col = int(y / device.resolution_um), int(x / device.resolution_um)
        inside = 0 <= row < clearance.shape[0] and 0 <= col < clearance.shape[1]
        if not inside or clearance[row, col] < radius_um:
            raise ValueError(f"oems.start_um[{k}]: ({x}, {y}) um: the OEM would overlap the "
                             "device's structures")
    return starts_um.copy()


def _place_oems(device: DeviceMap, count: int, clearance_radius_um: float,
                keep_out: list[KeepOut], rng: np.random.Generator) -> np.ndarray:
    """OEM start positions, well apart; on a crowded device the spacing shrinks step by step
    (deterministically) down to patterns that just do not overlap."""
    clearance = device.clearance_um()
    share = 1.0
    while True:
        try:
            return place_discs(clearance, device.resolution_um, count,
                               clearance_radius_um * (1.0 + 0.5 * share), keep_out, rng,
                               min_gap_um=clearance_radius_um * (2.0 + 2.0 * share))
        except ValueError:
            if share <= 0.0:
                raise
            share = max(0.0, share - 0.25)


def _free_bodies(scenario: Scenario, device: DeviceMap, occupied_xy: np.ndarray,
                 keep_out: list[KeepOut], rng: np.random.Generator) -> FreeBodies:
    dep = scenario.dep
    radius = np.concatenate([rng.uniform(*dep.free_debris_diameter_um, dep.free_debris) / 2,
                             rng.uniform(*dep.cell_diameter_um, dep.cells) / 2])
    is_cell = np.concatenate([np.zeros(dep.free_debris, bool), np.ones(dep.cells, bool)])
    if len(radius) == 0:
        return FreeBodies.empty()
    xy = place_discs(device.clearance_um(), device.resolution_um, len(radius), float(radius.max()),
                     [], rng, existing_xy_um=occupied_xy,
                     min_gap_um=scenario.oems.outer_diameter_um / 2 + float(radius.max()) + 5)
    return FreeBodies(xy, radius, is_cell)


class SimulatedRig:
    """The simulated devices of one run, sharing one physical world."""

    def __init__(self, scenario: Scenario, seed: int, clock_s: Callable[[], float]) -> None:
        """Raises ScenarioError when the seed's device cannot hold what the scenario asks."""
        try:
            self._build(scenario, seed, clock_s)
        except ValueError as exc:
            raise ScenarioError(f"scenario {scenario.name!r}, seed {seed}: {exc}") from None

    def _build(self, scenario: Scenario, seed: int, clock_s: Callable[[], float]) -> None:
        self.scenario = scenario
        oem = scenario.oems
        self.parameters = rig = RigParameters.draw(scenario, seed)
        keep_out = area_keep_outs(scenario, oem.clearance_radius_um * 2, rig.camera_rotation_rad)
        self.device = device = _device_map(scenario, seed, keep_out)
        placement = stream(seed, STREAM_OEM_PLACEMENT)
        if oem.start_um is not None:
            oem_xy = _given_starts(device, np.asarray(oem.start_um, float), oem.outer_diameter_um / 2)
        else:
            oem_xy = _place_oems(device, oem.count, oem.clearance_radius_um, keep_out, placement)
        theta = placement.uniform(-np.pi, np.pi, oem.count)
        self.world: World
        if scenario.physics == "dep":
            self.world = self._dep_world(scenario, seed, oem_xy, theta, keep_out)
        else:
            self.world = KinematicWorld(device, oem_xy, theta, oem.outer_diameter_um)
        optics = scenario.optics
        k1, k2, p1, p2 = rig.distortion
        camera = CameraModel(rig.pixel_size_um, rig.camera_rotation_rad, optics.sensor_width_px,
                             optics.sensor_height_px, k1, k2, p1, p2)
        g = rig.projector
        projector = ProjectorModel(g.resolution_px, g.field_um, g.rotation_rad, g.offset_um, g.scale,
                                   g.shear, g.k1)
        half_w, half_h = camera.field_um[0] / 2, camera.field_um[1] / 2
        start_axis = np.array([float(np.clip(oem_xy[0, 0], half_w, max(half_w, device.width_um - half_w))),
                               float(np.clip(oem_xy[0, 1], half_h, max(half_h, device.height_um - half_h)))])
        st = scenario.stage
        stage_to_device = rig.stage_scale * rotation(rig.stage_rotation_rad)
        # The stage reaches every odometry that puts the optical axis over the device.
        corners = np.array([[0.0, 0.0], [device.width_um, 0.0], [device.width_um, device.height_um],
                            [0.0, device.height_um]])
        reach = np.linalg.solve(stage_to_device, corners.T).T
        limits = tuple(float(v) for v in (*reach.min(axis=0), *reach.max(axis=0)))
        start = np.clip(np.linalg.solve(stage_to_device, start_axis), reach.min(axis=0), reach.max(axis=0))
        self.stage = SimXYStage(clock_s, (float(start[0]), float(start[1])), limits,  # type: ignore[arg-type]
                                st.max_speed_mm_s * 1000, st.max_acceleration_mm_s2 * 1000,
                                st.settle_time_s)
        self.optics = Optics(self.stage, camera, projector, rig.stage_scale, rig.stage_rotation_rad)
        self.lock = threading.RLock()  # every access to the world holds it
        self.projector = SimProjector(self.world, self.optics, clock_s, self.lock)
        self.field = SimFieldGenerator(self.world, clock_s, self.lock)
        self.calibration_filter = SimCalibrationFilter()
        self.pose_sensor = TruthSensor(self.world, self.optics, clock_s,
                                       camera_limited=scenario.physics == "dep", lock=self.lock)
        self.oem_geometry = CogwheelGeometry.from_config(oem)

        def renderer() -> BrightfieldRenderer:
            return BrightfieldRenderer(
                device, camera, self.oem_geometry, stream(seed, STREAM_RENDERER),
                vignetting=optics.vignetting, psf_sigma_px=optics.psf_sigma_px,
                bit_depth=optics.bit_depth, full_well_e=optics.full_well_e,
                read_noise_e=optics.read_noise_e, background_level=optics.background_level,
                scratches=optics.scratches)

        damage_rng = stream(seed, STREAM_DAMAGE)
        damaged = damage_rng.uniform(size=oem.count) < oem.damaged_share
        self.oem_damage = np.column_stack([
            damage_rng.uniform(-np.pi, np.pi, oem.count),
            np.where(damaged, damage_rng.uniform(0.12, 0.2, oem.count) * oem.outer_diameter_um, 0.0)])
        self.camera = SimCamera(self.world, self.optics, clock_s, renderer, optics.bit_depth,
                                optics.exposure_ms, self.oem_damage, self.projector,
                                self.calibration_filter, optics.psf_sigma_px, self.lock)
        self._clock_s = clock_s

    def _dep_world(self, scenario: Scenario, seed: int, oem_xy: np.ndarray, theta: np.ndarray,
                   keep_out: list[KeepOut]) -> DepWorld:
        dep = scenario.dep
        rng = stream(seed, STREAM_DEP)
        friction = rng.uniform(*dep.oem_friction_factor, len(oem_xy))
        patches = []
        for _ in range(dep.contaminated_patches):
            x, y = rng.uniform(0, self.device.width_um), rng.uniform(0, self.device.height_um)
            patches.append(Patch(float(x), float(y), float(rng.uniform(*dep.patch_diameter_um) / 2)))
        free = _free_bodies(scenario, self.device, oem_xy, keep_out, stream(seed, STREAM_FREE_BODIES))
        params = DepParameters(
            step_s=dep.step_s, viscosity_pa_s=dep.viscosity_pa_s, wall_drag_factor=dep.wall_drag_factor,
            trap_max_force_pn=dep.trap_max_force_pn, trap_saturation_um=dep.trap_saturation_um,
            trap_capture_radius_um=dep.trap_capture_radius_um, capture_fade_um=dep.capture_fade_um,
            trap_max_torque_pn_um=dep.trap_max_torque_pn_um, temperature_k=dep.temperature_k,
            drift_speed_um_s=dep.drift_speed_um_s, drift_length_um=dep.drift_length_um,
            drift_period_s=dep.drift_period_s, patch_drag_factor=dep.patch_drag_factor)
        return DepWorld(self.device, oem_xy, theta, scenario.oems.outer_diameter_um, params, rng,
                        friction, patches, free)

    def warm_up(self, camera: bool, light: bool = False) -> None:
        """Before a wall-clock run: compile (or load from numba's cache) what the devices
        compute, on throw-away inputs, and build the camera's renderer if ``camera`` (and how
        it sees DMD images if ``light``). A fresh checkout compiles for about a second, which
        would trip the device timeouts."""
        if isinstance(self.world, KinematicWorld):
            KinematicWorld(self.device, np.zeros((1, 2)), np.zeros(1), 1.0).show_patterns(
                np.zeros((1, 2)), np.zeros(1), 1.0)
        self.optics.projector.camera_um_to_dmd(np.zeros((1, 2)))  # the failure truth's mapping
        self.optics.camera.distort_px(np.zeros((1, 2)))  # the lens (the loop's calibration too)
        if camera:
            self.camera.warm_up(light)

    def _world_time_s(self) -> float:
        """How far the world has integrated (s): a DEP world's whole steps; a kinematic
        world has no time of its own."""
        if isinstance(self.world, DepWorld):
            return self.world.steps * self.world.params.step_s
        return self._clock_s()

    def keep_time(self, period_s: float = 0.01) -> Callable[[], None]:
        """Wall-clock runs: advance the world with the clock on a thread of the rig's own,
        every ``period_s``, as a real sample moves on its own; returns the stop. (Lazily,
        a device call after a quiet second would integrate that second in one go.)"""
        stop = threading.Event()

        def follow() -> None:
            while not stop.wait(period_s):
                target_s = self._clock_s()
                reached_s = -np.inf
                while reached_s < target_s and not stop.is_set():
                    # a catch-up in slices of ``period_s``: the loop's device calls, which
                    # need the lock, wait for one slice at most, not for the whole backlog
                    with self.lock:
                        reached_s = min(target_s, self._world_time_s() + period_s)
                        self.world.advance_to(reached_s)

        thread = threading.Thread(target=follow, name="oemtwin-twin-physics", daemon=True)
        thread.start()

        def halt() -> None:
            stop.set()
            thread.join(timeout=1.0)

        return halt

    def oem_pixels(self, oem: int) -> tuple[float, float, float] | None:
        """Where OEM ``oem`` is in a frame snapped now: (x_px, y_px, outer radius in px), or
        None if its centre is out of view."""
        with self.lock:
            self.world.advance_to(self._clock_s())
        o = self.optics
        xy = self.world.oem_xy_um[oem][None, :]
        if not o.camera.sees(xy, o.axis_um())[0]:
            return None
        u, v = o.camera.device_to_pixel(xy, o.axis_um())[0]
        return float(u), float(v), self.oem_geometry.outer_diameter_um / 2 / o.camera.pixel_size_um

    def oem_truth(self, oem: int) -> dict[str, object]:
        """Where one OEM truly is now: device um and whether camera and projector field hold it."""
        with self.lock:
            self.world.advance_to(self._clock_s())
        o = self.optics
        xy = self.world.oem_xy_um[oem]
        axis = o.axis_um()
        in_camera = bool(o.camera.sees(xy[None, :], axis)[0])
        rel = (xy - axis) @ rotation(o.camera.rotation_rad)  # the camera's frame
        dmd = o.projector.camera_um_to_dmd(rel[None, :])[0]
        w, h = o.projector.resolution_px
        in_projector = bool(0 <= dmd[0] <= w - 1 and 0 <= dmd[1] <= h - 1)
        return {"xy_um": [round(float(xy[0]), 3), round(float(xy[1]), 3)],
                "in_camera": in_camera, "in_projector": in_projector}

    def oems_in_view(self, margin_px: float) -> dict[str, np.ndarray]:
        """Truth of the OEMs whose centre the camera sees ``margin_px`` inside its frame:
        ids, pixel centres (distorted), device positions (um), image directions (rad)."""
        with self.lock:
            self.world.advance_to(self._clock_s())
        o = self.optics
        cam, axis = o.camera, o.axis_um()
        xy, theta = self.world.oem_xy_um, self.world.oem_theta_rad
        px = cam.device_to_pixel(xy, axis)
        ids = np.flatnonzero(cam.near_sensor(xy, axis) & cam.in_frame(px, margin_px))
        ahead = cam.device_to_pixel(xy[ids] + 10.0 * np.stack([np.cos(theta[ids]), np.sin(theta[ids])], axis=1), axis)
        d = ahead - px[ids]
        return {"ids": ids, "px": px[ids], "xy_um": xy[ids].copy(),
                "theta_rad": np.arctan2(d[:, 1], d[:, 0])}

    def frame_truth(self) -> dict[str, object]:
        """What a frame snapped now shows, in camera pixels (distorted) and device um.

        ``theta_rad`` of an OEM is its aperture's direction in the image (u, v axes),
        ``aperture_px`` the point of its rim on that direction, ``outline_px`` its outer rim
        (teeth included). ``oems`` are the OEMs whose centre is in view, ``oems_cut_by_frame``
        those of which only part of the rim is. Debris and cells come as outline polygons in
        pixels. Pixel centres are integers (the frame spans -0.5 to width - 0.5).
        """
        self.world.advance_to(self._clock_s())
        o = self.optics
        cam = o.camera
        axis = o.axis_um()
        xy, theta = self.world.oem_xy_um, self.world.oem_theta_rad
        centre_px = cam.device_to_pixel(xy, axis)
        ahead = xy + 10.0 * np.stack([np.cos(theta), np.sin(theta)], axis=1)
        ahead_px = cam.device_to_pixel(ahead, axis)
        rim_um = self.oem_geometry.outer_outline_um()
        rim_reach_um = self.oem_geometry.outer_diameter_um / 2
        centre_seen = cam.sees(xy, axis)
        oems: list[dict[str, Any]] = []
        cut: list[dict[str, Any]] = []
        for k in range(len(xy)):
            c, s_ = np.cos(theta[k]), np.sin(theta[k])
            rim_k_um = rim_um @ np.array([[c, s_], [-s_, c]]) + xy[k]
            if not centre_seen[k] and not cam.sees(rim_k_um, axis).any():
                continue
            d = ahead_px[k] - centre_px[k]
            outline = cam.device_to_pixel(rim_k_um, axis)
            aperture = cam.device_to_pixel(xy[k] + rim_reach_um * np.array([[c, s_]]), axis)[0]
            (oems if centre_seen[k] else cut).append({
                "id": k, "x_px": round(float(centre_px[k, 0]), 3),
                "y_px": round(float(centre_px[k, 1]), 3),
                "theta_rad": round(float(np.arctan2(d[1], d[0])), 5),
                "x_um": round(float(xy[k, 0]), 3), "y_um": round(float(xy[k, 1]), 3),
                "damaged": bool(self.oem_damage[k, 1] > 0),
                "aperture_px": [round(float(aperture[0]), 3), round(float(aperture[1]), 3)],
                "outline_px": [[round(float(u), 2), round(float(v), 2)] for u, v in outline]})
        debris: list[dict[str, Any]] = []
        cells: list[dict[str, Any]] = []
        scene = self.camera.scene()
        for k in range(len(scene.free_xy_um)):
            r = float(scene.free_radius_um[k])
            angle = np.linspace(0, 2 * np.pi, 16, endpoint=False)
            squash = 1.0 if scene.free_is_cell[k] else 0.65
            c, s_ = np.cos(scene.free_theta_rad[k]), np.sin(scene.free_theta_rad[k])
            local = np.stack([np.cos(angle) * r, np.sin(angle) * r * squash], axis=1)
            outline_um = local @ np.array([[c, s_], [-s_, c]]) + scene.free_xy_um[k]
            if not cam.sees(outline_um, axis).any():
                continue
            outline = cam.device_to_pixel(outline_um, axis)
            row = {"outline_px": [[round(float(u), 2), round(float(v), 2)] for u, v in outline]}
            (cells if scene.free_is_cell[k] else debris).append(row)
        odometry = self.stage.get_position_um()
        return {
            "schema": "oemtwin.frame_truth/1",
            "stage_um": [round(odometry[0], 3), round(odometry[1], 3)],
            "optics": {
                "pixel_size_um": cam.pixel_size_um, "camera_rotation_rad": cam.rotation_rad,
                "camera_matrix": cam.camera_matrix.tolist(), "dist_coeffs": cam.dist_coeffs.tolist(),
                "sensor_px": [cam.width_px, cam.height_px],
                "stage_to_device": o.stage_to_device.tolist(),
                "projector": {"resolution_px": list(o.projector.resolution_px),
                              "field_um": list(o.projector.field_um),
                              "rotation_rad": o.projector.rotation_rad,
                              "offset_um": list(o.projector.offset_um),
                              "scale": list(o.projector.scale), "shear": o.projector.shear,
                              "k1": o.projector.k1},
            },
            "oems": oems,
            "oems_cut_by_frame": cut,
            "debris": debris,
            "cells": cells,
        }

    def place_sample(self, sample: str) -> None:
        """Put the dot-grid target ("target", its rows along the stage's axes) or the device
        ("device") under the objective."""
        if sample == "target":
            t = self.scenario.calibration_target
            self.camera.target = DotGridTarget(t.pitch_um, t.dot_diameter_um,
                                               self.parameters.stage_rotation_rad, (17.0, 11.0))
        elif sample == "device":
            self.camera.target = None
        else:
            raise ValueError(f"unknown sample {sample!r}: 'target' or 'device'")

    def parameters_sha256(self) -> str:
        """A hash of this rig's true parameters: calibration files name the rig they describe."""
        canonical = json.dumps(asdict(self.parameters), sort_keys=True)
        return hashlib.sha256(canonical.encode()).hexdigest()

    def calibration_truth(self, grid: tuple[int, int] = (33, 19)) -> dict[str, object]:
        """The rig's true calibration, under the names of a calibration file (rig_truth.json).

        The projector mapping is sampled on a ``grid`` of DMD pixels (edges included): DMD
        pixels and the undistorted camera pixels that they light.
        """
        o, rig = self.optics, self.parameters
        cam = o.camera
        s, theta = rig.stage_to_camera
        w, h = o.projector.resolution_px
        uu, vv = np.meshgrid(np.linspace(0, w - 1, grid[0]), np.linspace(0, h - 1, grid[1]))
        dmd = np.column_stack([uu.ravel(), vv.ravel()])
        camera_px = o.projector.dmd_to_camera_um(dmd) / cam.pixel_size_um + np.asarray(cam.principal_px)
        return {
            "schema": "oemtwin.calibration/1",
            "kind": "rig_truth",
            "sensor_px": [cam.width_px, cam.height_px],
            "pixel_size_um": cam.pixel_size_um,
            "camera_matrix": cam.camera_matrix.tolist(),
            "dist_coeffs": cam.dist_coeffs.tolist(),
            "stage_scale": s,
            "stage_theta_rad": theta,
            "projector": {"resolution_px": [w, h], "dmd_px": dmd.round(4).tolist(),
                          "camera_px": camera_px.round(4).tolist()},
        }

    def truth(self) -> dict[str, Any]:
        """Ground truth for the run record (scoring only; the control loop never reads it)."""
        self.world.advance_to(self._clock_s())
        o = self.optics
        xy = self.world.oem_xy_um
        return {
            "oem_travelled_um": [float(v) for v in self.world.travelled_um],
            "oem_xy_um": [[round(float(a), 3), round(float(b), 3)] for a, b in xy],
            "oem_in_camera": [bool(v) for v in o.camera.sees(xy, o.axis_um())],
        }


def _device_map(scenario: Scenario, seed: int, keep_out: list[KeepOut]) -> DeviceMap:
    m = scenario.map
    drawn = map_image_obstacles(scenario)
    if drawn is not None:
        return DeviceMap(drawn, m.resolution_um)
    return generate_device_map(
        width_um=m.width_mm * 1000, height_um=m.height_mm * 1000,
        resolution_um=m.resolution_um, edge_width_um=m.edge_width_um,
        bars=m.static_bars, blobs=m.static_blobs, bar_width_um=m.bar_width_um,
        bar_length_um=m.bar_length_um, blob_diameter_um=m.blob_diameter_um,
        keep_out=keep_out, rng=stream(seed, STREAM_DEVICE_MAP),
    )


def device_map_of(scenario: Scenario, seed: int) -> DeviceMap:
    """The static structures of the simulated device that ``seed`` draws for ``scenario``
    (the map that a run of that seed plans on with ground-truth perception)."""
    rig = RigParameters.draw(scenario, seed)
    keep_out = area_keep_outs(scenario, scenario.oems.clearance_radius_um * 2,
                              rig.camera_rotation_rad)
    return _device_map(scenario, seed, keep_out)
