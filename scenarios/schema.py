"""Typed, frozen scenario models (pydantic v2) for oemtwin scenario files (TOML).

Every field carries its unit in its name. Unknown keys are errors, so that a
misspelt key is never silently ignored. Ranges are given as ``[low, high]``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, model_validator

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
# A true rig parameter: a value, or a range [low, high] from which each run's seed draws it
# (uniformly; scenarios/rig.py). What the loop assumes uncalibrated is the range's centre.
Drawn = float | tuple[float, float]
PositiveDrawn = PositiveFloat | tuple[PositiveFloat, PositiveFloat]


CALIBRATION_SOURCES = ("nominal", "measure", "truth")  # besides a calibration file


def central(value: Drawn) -> float:
    """A drawn parameter's value, or its range's centre."""
    return float(value) if isinstance(value, (int, float)) else (value[0] + value[1]) / 2.0


def _check_drawn(model: BaseModel) -> None:
    for name in type(model).model_fields:
        value = getattr(model, name)
        values = value if isinstance(value, tuple) and value and isinstance(value[0], tuple) else [value]
        for v in values:
            if isinstance(v, tuple) and len(v) == 2 and v[0] > v[1]:
                raise ValueError(f"{name}: low {v[0]} is above high {v[1]}")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


def _check_range(value: tuple[float, float], name: str) -> None:
    if value[0] > value[1]:
        raise ValueError(f"{name}: low {value[0]} is above high {value[1]}")


class MapConfig(_Model):
    """The device map: a binary obstacle map generated from the run's seed."""

    width_mm: PositiveFloat
    height_mm: PositiveFloat
    resolution_um: PositiveFloat = Field(
        6.48, description="labeled-map pixel size (1/4 of the camera resolution, III-E)"
    )
    edge_width_um: NonNegativeFloat = 150.0
    static_bars: Annotated[int, Field(ge=0)] = 10
    static_blobs: Annotated[int, Field(ge=0)] = 20
    bar_width_um: tuple[PositiveFloat, PositiveFloat] = (150.0, 400.0)
    bar_length_um: tuple[PositiveFloat, PositiveFloat] = (1000.0, 4000.0)
    blob_diameter_um: tuple[PositiveFloat, PositiveFloat] = (150.0, 700.0)
    image: str | None = Field(
        None, description="a drawn device instead of a generated one: an image file (dark = "
        "obstacle, its top row at the map's top), stretched to width_mm x height_mm; a path is "
        "relative to the scenario file")

    @model_validator(mode="after")
    def _ranges(self) -> MapConfig:
        _check_range(self.bar_width_um, "bar_width_um")
        _check_range(self.bar_length_um, "bar_length_um")
        _check_range(self.blob_diameter_um, "blob_diameter_um")
        return self


class OpticsConfig(_Model):
    """Camera sensor and projector field (III-B): the projector field lies inside the camera's."""

    sensor_width_px: Annotated[int, Field(gt=0)] = 2048
    sensor_height_px: Annotated[int, Field(gt=0)] = 2048
    pixel_size_um: PositiveDrawn = 1.62
    projector_field_width_um: PositiveFloat = 3000.0
    projector_field_height_um: PositiveFloat = 1700.0
    dmd_width_px: Annotated[int, Field(gt=0)] = 1920
    dmd_height_px: Annotated[int, Field(gt=0)] = 1080
    # The true camera of the simulated rig (OpenCV's model, focal length = sensor width in px).
    # This and every Drawn field below: a value, or a range that each run's seed draws from.
    camera_rotation_rad: Drawn = Field(0.0, description="camera axes relative to the device axes")
    distortion_k1: Drawn = -0.02
    distortion_k2: Drawn = 0.0
    distortion_p1: Drawn = 0.0
    distortion_p2: Drawn = 0.0
    vignetting: Annotated[float, Field(ge=0, lt=1)] = Field(
        0.25, description="illumination loss at the sensor corners (share)")
    psf_sigma_px: NonNegativeFloat = 1.0
    bit_depth: Annotated[int, Field(ge=8, le=16)] = 16
    full_well_e: PositiveFloat = 30000.0
    read_noise_e: NonNegativeFloat = 2.0
    background_level: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.55, description="background brightness as a share of full scale")
    exposure_ms: PositiveFloat = 10.0
    scratches: Annotated[int, Field(ge=0)] = Field(
        2, description="bright substrate defects that overexpose nearby pixels")
    # The true projector: DMD pixels onto the camera frame, relative to the nominal centred field
    # (scenarios/rig.py ProjectorGeometry: distortion, then scale and shear, rotation, offset).
    projector_rotation_rad: Drawn = 0.0
    projector_offset_um: tuple[Drawn, Drawn] = (0.0, 0.0)
    projector_scale: tuple[PositiveDrawn, PositiveDrawn] = Field(
        (1.0, 1.0), description="true field size over the nominal, along the DMD's u and v")
    projector_shear: Drawn = 0.0
    projector_k1: Drawn = Field(0.0, description="radial distortion of the projection (share at the field corner)")

    @property
    def camera_field_width_um(self) -> float:
        """The nominal camera field (the centre of a drawn pixel size)."""
        return self.sensor_width_px * central(self.pixel_size_um)

    @property
    def camera_field_height_um(self) -> float:
        return self.sensor_height_px * central(self.pixel_size_um)

    @model_validator(mode="after")
    def _projector_inside_camera(self) -> OpticsConfig:
        _check_drawn(self)
        if self.projector_field_width_um > self.camera_field_width_um:
            raise ValueError(
                f"projector_field_width_um {self.projector_field_width_um} exceeds the camera "
                f"field width {self.camera_field_width_um:.1f} um"
            )
        if self.projector_field_height_um > self.camera_field_height_um:
            raise ValueError(
                f"projector_field_height_um {self.projector_field_height_um} exceeds the camera "
                f"field height {self.camera_field_height_um:.1f} um"
            )
        return self


class MotionLimits(_Model):
    """Limits of a movable object (III-H): the a+, s+, a_theta+ and s_theta+ of eqs. (1)-(2)."""

    max_acceleration_mm_s2: PositiveFloat
    max_speed_mm_s: PositiveFloat
    max_angular_acceleration_rad_s2: PositiveFloat
    max_angular_speed_rad_s: PositiveFloat


class OemConfig(MotionLimits):
    count: Annotated[int, Field(ge=1, le=200)]
    outer_diameter_um: PositiveFloat = 200.0
    pattern_diameter_um: PositiveFloat = 250.0
    cargo_capacity: Annotated[int, Field(ge=1)] = 1
    path_radius_um: PositiveFloat = Field(200.0, description="r_t of Path-following (III-H4)")
    allow_reverse: bool = True
    # Cogwheel geometry (Fig. 1c, 2a; Zhang et al., PNAS 2019): drawn by the renderer,
    # matched by the detector.
    teeth: Annotated[int, Field(ge=0)] = 12
    tooth_depth_um: NonNegativeFloat = 14.0
    chamber_diameter_um: PositiveFloat = 110.0
    aperture_width_um: PositiveFloat = 50.0
    damaged_share: Annotated[float, Field(ge=0, le=1)] = Field(
        0.0, description="share of OEMs with a piece of their rim broken off (drawn from the seed)")
    start_um: list[tuple[float, float]] | None = Field(
        None, description="each OEM's start on the device (um), instead of drawn ones")

    @property
    def clearance_radius_um(self) -> float:
        """Half the maximum diameter of the OEM and its light pattern (III-F1)."""
        return max(self.outer_diameter_um, self.pattern_diameter_um) / 2.0


class TargetConfig(_Model):
    count: Annotated[int, Field(ge=0, le=1000)]
    capture_radius_um: PositiveFloat = 40.0
    positions_um: list[tuple[float, float]] | None = Field(
        None, description="each target's place on the map (um), instead of drawn ones")
    routing: Literal["nearest", "cvrp"] = Field(
        "nearest", description="which targets an OEM with room for more cargo collects: the "
        "nearest free one next (the paper's), or on its first trip the route of a capacitated "
        "vehicle-routing plan over path lengths (OR-Tools; twin/planning/routing.py)")


class MovingObstacleConfig(MotionLimits):
    count: Annotated[int, Field(ge=0, le=2000)]
    wander_rate: NonNegativeFloat = Field(0.02, description="w_r: rad for angles, mm/s^2 for magnitudes")
    wander_strength_mm_s2: NonNegativeFloat = Field(0.1, description="w_s")
    cell_fraction: Annotated[float, Field(ge=0, le=1)] = 0.5
    cell_diameter_um: tuple[PositiveFloat, PositiveFloat] = (15.0, 40.0)
    debris_size_um: tuple[PositiveFloat, PositiveFloat] = (20.0, 80.0)

    @model_validator(mode="after")
    def _ranges(self) -> MovingObstacleConfig:
        _check_range(self.cell_diameter_um, "cell_diameter_um")
        _check_range(self.debris_size_um, "debris_size_um")
        return self


class StageConfig(_Model):
    max_acceleration_mm_s2: PositiveFloat
    max_speed_mm_s: PositiveFloat
    settle_time_s: NonNegativeFloat = 0.2
    odometry_scale: PositiveDrawn = Field(
        1.0, description="true device travel per um of stage odometry (the s of III-C2)")
    odometry_rotation_rad: Drawn = Field(
        0.0, description="the stage's axes relative to the device's (III-C2 measures it "
        "relative to the camera's)")
    candidate_count: Annotated[int, Field(ge=1)] = 24
    min_gain: NonNegativeFloat = Field(
        0.05, description="relative improvement a candidate needs before the stage moves"
    )
    max_wait_s: NonNegativeFloat = Field(
        0.0, description="serve an OEM that waited this long outside the field first (0: off, "
        "the paper's planner)"
    )

    @model_validator(mode="after")
    def _ranges(self) -> StageConfig:
        _check_drawn(self)
        return self


class Area(_Model):
    center_mm: tuple[float, float]
    size_mm: tuple[PositiveFloat, PositiveFloat]


class ParkingArea(Area):
    slot_spacing_um: PositiveFloat = 700.0
    order: Literal["nearest", "keep_open", "deep_first"] = Field(
        "nearest", description="which free slot an OEM parks in: the nearest (the paper's), "
        "the nearest whose filling leaves every other free slot reachable (keep_open), or of "
        "those the farthest from the drop-off area (deep_first: the area fills from the back)")
    hold: bool = Field(
        False, description="a parked OEM keeps its light trap where it parked while it is seen "
        "inside the operating space, so that it does not drift into the way of the others "
        "(the paper lets it go)")


class AreasConfig(_Model):
    dropoff: Area
    parking: ParkingArea


class ModuleConfig(_Model):
    rate_hz: PositiveFloat
    latency_s: NonNegativeFloat = Field(0.0, description="simulated compute latency")


class ModulesConfig(_Model):
    """Module rates (III-I; IV: path-finding 2 Hz, stage motion planning 0.2 Hz)."""

    kinematics: ModuleConfig = ModuleConfig(rate_hz=500.0)
    perception: ModuleConfig = ModuleConfig(rate_hz=8.0)
    task: ModuleConfig = ModuleConfig(rate_hz=8.0)
    pathfinding: ModuleConfig = ModuleConfig(rate_hz=2.0)
    stage_planning: ModuleConfig = ModuleConfig(rate_hz=0.2)


class PathfindingConfig(_Model):
    planner: str = Field(
        "prm_star", min_length=1,
        description='the path planner: a built-in name ("prm_star", "grid_astar", "rrt_star", '
        '"fmt_star", "prioritized"), a name registered under the entry-point group '
        '"oemtwin.planners", or "package.module:Class"')
    planner_options: dict[str, Any] = Field(
        default_factory=dict, description="keyword arguments of the planner's constructor")
    start_slack_px: Annotated[float, Field(ge=0)] = Field(
        2.0, description="a path from an OEM nearer a wall than its clearance radius may go "
        "this many map pixels nearer still (2: the paper loop's; 1: no nearer than the "
        "steering's look-ahead lets the OEM go, which frees OEMs stuck beside a wall)")
    start_near_oems: Literal["leave_freely", "no_closer"] = Field(
        "leave_freely", description="a path from an OEM that stands inside another OEM's disc "
        "(closer than an OEM radius plus the clearance radius): planned as if that OEM were "
        "not there (the paper loop's: the path may run through it, and the steering then "
        "stops the OEM), or kept from getting any closer to it than the start is, less the "
        "start slack (it leaves, it does not approach)")
    # The options of "prm_star" (kept from before planners were plug-ins):
    roadmap_milestones: Annotated[int, Field(ge=10)] = 3000
    connect_neighbours: Annotated[int, Field(ge=1)] = 12


class FailureConfig(_Model):
    """Thresholds of the documented failure rules (see twin/task.py)."""

    stall_timeout_s: PositiveFloat = 240.0
    progress_um: PositiveFloat = 50.0
    fov_wait_timeout_s: PositiveFloat = 900.0
    unstable_travel_um: PositiveFloat = 2000.0
    park_tolerance_um: PositiveFloat = 20.0


class DepConfig(_Model):
    """The DEP light-trap physics of ``physics = "dep"`` (physics/dep.py states the model).

    Defaults: water at room temperature; a trap of some hundreds of pN (II-A) whose
    top speed over a 200 um OEM's near-wall Stokes drag is about 70 um/s.
    """

    step_s: PositiveFloat = 0.004
    viscosity_pa_s: PositiveFloat = 1e-3
    wall_drag_factor: Annotated[float, Field(ge=1)] = 3.0
    trap_max_force_pn: PositiveFloat = 400.0
    trap_saturation_um: PositiveFloat = 10.0
    trap_capture_radius_um: PositiveFloat = 110.0
    capture_fade_um: PositiveFloat = 20.0
    trap_max_torque_pn_um: PositiveFloat = 40000.0
    temperature_k: PositiveFloat = 295.0
    oem_friction_factor: tuple[PositiveFloat, PositiveFloat] = Field(
        (1.0, 1.6), description="per-OEM drag multiplier, drawn from the seed")
    drift_speed_um_s: NonNegativeFloat = 2.0
    drift_length_um: PositiveFloat = 1500.0
    drift_period_s: PositiveFloat = 300.0
    contaminated_patches: Annotated[int, Field(ge=0)] = 3
    patch_diameter_um: tuple[PositiveFloat, PositiveFloat] = (150.0, 400.0)
    patch_drag_factor: Annotated[float, Field(ge=1)] = 3.0
    free_debris: Annotated[int, Field(ge=0)] = 20
    free_debris_diameter_um: tuple[PositiveFloat, PositiveFloat] = (8.0, 40.0)
    cells: Annotated[int, Field(ge=0)] = 10
    cell_diameter_um: tuple[PositiveFloat, PositiveFloat] = (12.0, 25.0)

    @model_validator(mode="after")
    def _ranges(self) -> DepConfig:
        for name in ("oem_friction_factor", "patch_diameter_um", "free_debris_diameter_um",
                     "cell_diameter_um"):
            _check_range(getattr(self, name), name)
        if self.capture_fade_um >= self.trap_capture_radius_um:
            raise ValueError("capture_fade_um must be below trap_capture_radius_um")
        return self


class ServoConfig(_Model):
    """Visual servoing of light patterns onto the OEMs that they hold (physics = "dep")."""

    leash_um: PositiveFloat = Field(
        20.0, description="a pattern farther than this from its observed OEM restarts on it")
    lost_after_s: PositiveFloat = Field(
        5.0, description="an OEM unseen this long where it should be visible is lost")


class VisionConfig(_Model):
    """Perception from camera frames (``perception = "vision"``, III-D, III-E)."""

    reid_radius_um: PositiveFloat = Field(
        400.0, description="APT re-identification looks this far for a lost OEM (III-E3)")
    t_apt_r: PositiveFloat = Field(0.01, description="APT MSE below which two OEMs look alike")
    oem_clear_margin_um: NonNegativeFloat = Field(
        20.0, description="around a detected OEM the labeled map stays free (not an obstacle to itself)")
    overexposed_share: Annotated[float, Field(gt=0, le=1)] = Field(
        0.05, description="a lost OEM whose surroundings are this saturated is non-observable")
    redetect: bool = Field(
        False, description="before an OEM that the detector missed counts as unseen, search "
        "around its last pose with its template (track-guided re-detection; off: the paper's)")
    whole_frame_every: Annotated[int, Field(ge=1)] = Field(
        8, description="one frame in this many is analysed whole (detected, labeled, stitched "
        "into M); the others are searched only around the tracked OEMs. The stage's moving "
        "starts a whole frame. 1: every frame whole (the paper's)")


class CalibrationTargetConfig(_Model):
    """The dot-grid distortion target of camera calibration (III-C1), e.g. one of the grids of
    Thorlabs' R2L2S3P1: chrome dots on glass."""

    pitch_um: PositiveFloat = 125.0
    dot_diameter_um: PositiveFloat = 62.5

    @model_validator(mode="after")
    def _dots_apart(self) -> CalibrationTargetConfig:
        if self.dot_diameter_um >= self.pitch_um:
            raise ValueError(f"dot_diameter_um {self.dot_diameter_um} must be below pitch_um {self.pitch_um}")
        return self


class RealtimeConfig(_Model):
    """Wall-clock operation (``--realtime``): the workers and the safety interlock's bounds.

    Every bound that is crossed is a fault: the interlock switches the field off and latches,
    and the run ends with an ``aborted`` record (see ``twin/interlock.py``).
    """

    max_lag_periods: PositiveFloat = Field(
        5.0, description="kinematics running later than this many of its periods is a fault")
    device_timeout_s: PositiveFloat = Field(
        0.5, description="a call to the stage, projector or field generator longer than this is a fault")
    camera_timeout_s: PositiveFloat = Field(1.0, description="a camera frame taking longer is a fault")
    frame_gap_periods: PositiveFloat = Field(
        3.0, description="with vision, no new frame for this many perception periods is a fault")
    module_timeout_s: PositiveFloat = Field(
        10.0, description="a module computing on a worker for longer than this has stalled: a fault")
    stage_settle_timeout_s: PositiveFloat = Field(
        5.0, description="a stage still busy this long after its expected move duration is a fault "
        "(in simulated time too)")
    field_check_hz: PositiveFloat = Field(
        2.0, description="how often the field generator's output is read back and compared")
    watchdog_hz: PositiveFloat = Field(200.0, description="how often the watchdog checks the bounds")
    workers: Annotated[int, Field(ge=1)] = Field(
        3, description="threads on which heavy modules (perception, path-finding, stage planning) compute")
    switch_interval_s: PositiveFloat = Field(
        0.0005, description="Python's thread switch interval while a realtime run lasts (sys.setswitchinterval)")
    perception_process: bool = Field(
        True, description="with vision, detect and label frames in a child process (frames in shared "
        "memory), so that the detector's Python parts do not hold the control thread's GIL")


FAULT_KINDS = ("camera_stops", "camera_late", "stage_raises", "stage_never_settles",
               "field_generator_silent", "module_raises", "module_stalls", "debris_on_oem")
FAULT_MODULES = ("perception", "task", "pathfinding", "kinematics", "stage_planning")


class FaultConfig(_Model):
    """One injected fault of the twin (``[[faults]]``): from ``at_s`` on (loop time: simulated
    seconds, or wall seconds since the run started with ``--realtime``) a device misbehaves
    or a module fails. How the interlock answers each is in ``twin/interlock.py``."""

    kind: Literal["camera_stops", "camera_late", "stage_raises", "stage_never_settles",
                  "field_generator_silent", "module_raises", "module_stalls", "debris_on_oem"]
    at_s: NonNegativeFloat
    module: Literal["perception", "task", "pathfinding", "kinematics", "stage_planning"] | None = Field(
        None, description="the module of module_raises and module_stalls")
    delay_s: PositiveFloat = Field(
        2.0, description="camera_late: how late each frame is; module_stalls: how long the module "
        "hangs; field_generator_silent: how long a call waits before it gives up")
    oem: Annotated[int, Field(ge=0)] | None = Field(
        None, description="debris_on_oem: the OEM (index) against whose rim debris lies")
    duration_s: PositiveFloat | None = Field(
        None, description="debris_on_oem: how long the debris stays (default: to the end)")

    @model_validator(mode="after")
    def _module_named(self) -> FaultConfig:
        if self.kind.startswith("module_") and self.module is None:
            raise ValueError(f"a {self.kind} fault names its module")
        if not self.kind.startswith("module_") and self.module is not None:
            raise ValueError(f"a {self.kind} fault is a device's, not a module's: remove module")
        if (self.kind == "debris_on_oem") != (self.oem is not None):
            raise ValueError("a debris_on_oem fault names its oem, and only it does")
        return self


class EngineConfig(_Model):
    tick_hz: PositiveFloat = Field(1000.0, description="every module period is a whole number of ticks")
    record_hz: PositiveFloat = 1.0
    progress_every_s: PositiveFloat = 60.0


class Scenario(_Model):
    """One scenario file, validated."""

    _source_dir: str | None = PrivateAttr(default=None)  # where a relative calibration path starts

    name: str
    description: str = ""
    time_limit_s: PositiveFloat
    physics: Literal["kinematic", "dep"] = "kinematic"
    perception: Literal["truth", "vision"] = "truth"
    calibration: str = Field(
        "nominal", min_length=1,
        description='what the loop takes for camera, stage and projector calibration: "nominal" '
        '(the values this file states, the centres of its ranges), "measure" (calibrate the '
        'rig before the run, III-C), "truth" (the simulated rig hands over its true values: a '
        'reference for what calibration errors cost) or the path of a calibration file '
        '(relative to this file)')
    map: MapConfig
    optics: OpticsConfig = OpticsConfig()
    oems: OemConfig
    targets: TargetConfig
    moving_obstacles: MovingObstacleConfig
    stage: StageConfig
    areas: AreasConfig
    modules: ModulesConfig = ModulesConfig()
    pathfinding: PathfindingConfig = PathfindingConfig()
    failure: FailureConfig = FailureConfig()
    dep: DepConfig = DepConfig()
    servo: ServoConfig = ServoConfig()
    vision: VisionConfig = VisionConfig()
    calibration_target: CalibrationTargetConfig = CalibrationTargetConfig()
    engine: EngineConfig = EngineConfig()
    realtime: RealtimeConfig = RealtimeConfig()
    faults: list[FaultConfig] = []

    @model_validator(mode="after")
    def _consistent(self) -> Scenario:
        for name in type(self.modules).model_fields:
            module: ModuleConfig = getattr(self.modules, name)
            ticks = self.engine.tick_hz / module.rate_hz
            if abs(ticks - round(ticks)) > 1e-9 or round(ticks) < 1:
                raise ValueError(
                    f"modules.{name}.rate_hz {module.rate_hz} does not divide "
                    f"engine.tick_hz {self.engine.tick_hz} into whole ticks"
                )
        for k, fault in enumerate(self.faults):
            if fault.oem is not None and fault.oem >= self.oems.count:
                raise ValueError(f"faults[{k}].oem {fault.oem}: the scenario has "
                                 f"{self.oems.count} OEMs")
        if self.calibration not in CALIBRATION_SOURCES and not self.calibration.endswith(".json"):
            raise ValueError(f'calibration: "nominal", "measure", "truth" or a .json file, got '
                             f'{self.calibration!r}')
        for name in ("dropoff", "parking"):
            area: Area = getattr(self.areas, name)
            half_w, half_h = area.size_mm[0] / 2, area.size_mm[1] / 2
            cx, cy = area.center_mm
            if cx - half_w < 0 or cy - half_h < 0 or cx + half_w > self.map.width_mm or (
                cy + half_h > self.map.height_mm
            ):
                raise ValueError(f"areas.{name} does not lie inside the map")
        for key, places, count in (("oems.start_um", self.oems.start_um, self.oems.count),
                                   ("targets.positions_um", self.targets.positions_um,
                                    self.targets.count)):
            if places is None:
                continue
            if len(places) != count:
                raise ValueError(f"{key}: {len(places)} places for {count} (its count)")
            for x, y in places:
                if not (0 <= x <= self.map.width_mm * 1000 and 0 <= y <= self.map.height_mm * 1000):
                    raise ValueError(f"{key}: ({x}, {y}) um lies outside the map")
        return self

    def map_image_path(self) -> Path | None:
        """The drawn device's image file, resolved against the scenario's folder (None: the
        device is generated from the seed)."""
        if self.map.image is None:
            return None
        path = Path(self.map.image)
        if path.is_absolute() or self._source_dir is None:
            return path
        return Path(self._source_dir) / path

    def calibration_path(self) -> Path | None:
        """The calibration file that the loop uses, resolved against the scenario's folder;
        None for "nominal", "measure" and "truth"."""
        if self.calibration in CALIBRATION_SOURCES:
            return None
        path = Path(self.calibration)
        if path.is_absolute() or self._source_dir is None:
            return path
        return Path(self._source_dir) / path
