"""Simulated backends of the device interfaces, built on a :mod:`physics` world."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hardware.interfaces import FieldGenerator, PoseSensor, Projector, XYStage
from physics.device_map import KeepOut, generate_device_map
from physics.world import KinematicWorld, place_discs
from scenarios.schema import Scenario

# SeedSequence spawn keys of the physical world's random streams (the twin uses 200+).
STREAM_DEVICE_MAP = 101
STREAM_OEM_PLACEMENT = 102


def stream(seed: int, *key: int) -> np.random.Generator:
    """An independent generator for one consumer of the run's seed."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def area_keep_outs(scenario: Scenario, margin_um: float) -> list[KeepOut]:
    """The drop-off and parking boxes (um), grown by ``margin_um``."""
    boxes = []
    for area in (scenario.areas.dropoff, scenario.areas.parking):
        cx, cy = area.center_mm[0] * 1000, area.center_mm[1] * 1000
        hw, hh = area.size_mm[0] * 500 + margin_um, area.size_mm[1] * 500 + margin_um
        boxes.append(KeepOut(cx - hw, cy - hh, cx + hw, cy + hh))
    return boxes


class SimXYStage(XYStage):
    """Trapezoidal moves under acceleration and speed limits, then settling."""

    def __init__(self, clock_s: Callable[[], float], start_um: tuple[float, float],
                 limits_um: tuple[float, float, float, float], max_speed_um_s: float,
                 max_acceleration_um_s2: float, settle_time_s: float) -> None:
        self._clock_s = clock_s
        self._from = np.asarray(start_um, float)
        self._to = np.asarray(start_um, float)
        self._start_s = 0.0
        self._end_s = 0.0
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
        if now >= self._end_s:
            return float(self._to[0]), float(self._to[1])
        share = (now - self._start_s) / (self._end_s - self._start_s)
        x, y = self._from + share * (self._to - self._from)
        return float(x), float(y)

    def set_position_um(self, x_um: float, y_um: float) -> float:
        x0, y0, x1, y1 = self._limits
        if not (x0 <= x_um <= x1 and y0 <= y_um <= y1):
            raise ValueError(f"stage target ({x_um:.1f}, {y_um:.1f}) um is outside its limits")
        self._from = np.asarray(self.get_position_um())
        self._to = np.array([x_um, y_um], float)
        self._start_s = self._clock_s()
        duration = self.move_duration_s(float(np.linalg.norm(self._to - self._from)))
        self._end_s = self._start_s + duration
        return duration

    def is_busy(self) -> bool:
        return self._clock_s() < self._end_s

    def get_limits_um(self) -> tuple[float, float, float, float]:
        return self._limits


class SimProjector(Projector):
    """A DMD whose field is centred in the camera field, at the stage's current position."""

    def __init__(self, world: KinematicWorld, stage: SimXYStage, resolution_px: tuple[int, int],
                 field_um: tuple[float, float]) -> None:
        self._world = world
        self._stage = stage
        self._resolution = resolution_px
        self._um_per_px = np.array([field_um[0] / resolution_px[0], field_um[1] / resolution_px[1]])

    def get_resolution_px(self) -> tuple[int, int]:
        return self._resolution

    def show_patterns_px(self, uv_px: np.ndarray, theta_rad: np.ndarray, radius_px: float) -> None:
        uv = np.asarray(uv_px, float).reshape(-1, 2)
        centre = np.array(self._resolution, float) / 2.0
        xy = np.asarray(self._stage.get_position_um()) + (uv - centre) * self._um_per_px
        self._world.show_patterns(xy, theta_rad, radius_px * float(self._um_per_px.mean()))


class SimFieldGenerator(FieldGenerator):
    def __init__(self, world: KinematicWorld) -> None:
        self._world = world
        self._frequency_hz = 30e3  # II-B: 30 kHz, 30 Vpp
        self._amplitude_vpp = 30.0

    def set_output(self, on: bool) -> None:
        self._world.set_field(on)

    def get_output(self) -> bool:
        return self._world.field_on

    def set_frequency_hz(self, frequency_hz: float) -> None:
        if frequency_hz <= 0:
            raise ValueError("frequency must be positive")
        self._frequency_hz = frequency_hz

    def set_amplitude_vpp(self, amplitude_vpp: float) -> None:
        if amplitude_vpp < 0:
            raise ValueError("amplitude must not be negative")
        self._amplitude_vpp = amplitude_vpp


class TruthSensor(PoseSensor):
    def __init__(self, world: KinematicWorld) -> None:
        self._world = world

    def oem_poses_um(self) -> tuple[np.ndarray, np.ndarray]:
        return self._world.oem_xy_um.copy(), self._world.oem_theta_rad.copy()

    def device_obstacles(self) -> tuple[np.ndarray, float]:
        return self._world.device.obstacles, self._world.device.resolution_um


class SimulatedRig:
    """The simulated devices of one run, sharing one physical world."""

    def __init__(self, scenario: Scenario, seed: int, clock_s: Callable[[], float]) -> None:
        m = scenario.map
        oem = scenario.oems
        keep_out = area_keep_outs(scenario, margin_um=oem.clearance_radius_um * 2)
        device = generate_device_map(
            width_um=m.width_mm * 1000, height_um=m.height_mm * 1000,
            resolution_um=m.resolution_um, edge_width_um=m.edge_width_um,
            bars=m.static_bars, blobs=m.static_blobs, bar_width_um=m.bar_width_um,
            bar_length_um=m.bar_length_um, blob_diameter_um=m.blob_diameter_um,
            keep_out=keep_out, rng=stream(seed, STREAM_DEVICE_MAP),
        )
        placement = stream(seed, STREAM_OEM_PLACEMENT)
        oem_xy = place_discs(device.clearance_um(), device.resolution_um, oem.count,
                             oem.clearance_radius_um * 1.5, keep_out, placement,
                             min_gap_um=oem.clearance_radius_um * 4)
        theta = placement.uniform(-np.pi, np.pi, oem.count)
        self.world = KinematicWorld(device, oem_xy, theta, oem.outer_diameter_um)
        optics = scenario.optics
        half_w, half_h = optics.camera_field_width_um / 2, optics.camera_field_height_um / 2
        start = (float(np.clip(oem_xy[0, 0], half_w, device.width_um - half_w)),
                 float(np.clip(oem_xy[0, 1], half_h, device.height_um - half_h)))
        limits = (0.0, 0.0, device.width_um, device.height_um)
        st = scenario.stage
        self.stage = SimXYStage(clock_s, start, limits, st.max_speed_mm_s * 1000,
                                st.max_acceleration_mm_s2 * 1000, st.settle_time_s)
        self.projector = SimProjector(self.world, self.stage,
                                      (optics.dmd_width_px, optics.dmd_height_px),
                                      (optics.projector_field_width_um,
                                       optics.projector_field_height_um))
        self.field = SimFieldGenerator(self.world)
        self.pose_sensor = TruthSensor(self.world)

    def truth(self) -> dict[str, object]:
        """Ground truth for the run record (scoring only; the control loop never reads it)."""
        return {"oem_travelled_um": [float(v) for v in self.world.travelled_um]}
