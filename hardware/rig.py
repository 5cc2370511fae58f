"""Opening the devices that a rig file names.

    rig = open_rig(rig_file, scenario, seed, clock_s)
    try:
        ... rig.camera, rig.stage, rig.projector, rig.field, rig.calibration_filter ...
    finally:
        rig.close()

A device that cannot be opened (a label the configuration lacks, an instrument that
does not answer or is another one) raises :class:`DeviceError` with one line, after
whatever was opened has been closed again and the field generator's output, if it
was reached, switched off. The twin (``SimulatedRig``) is built when a device is
``twin`` or the Micro-Manager configuration is the twin served.
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from hardware.interfaces import (
    CalibrationFilter,
    Camera,
    DeviceError,
    FieldGenerator,
    Projector,
    XYStage,
)
from hardware.rig_file import RigFile
from hardware.simulated import SimulatedRig
from scenarios.schema import Scenario


@dataclass
class OpenRig:
    camera: Camera
    stage: XYStage
    projector: Projector
    field: FieldGenerator
    calibration_filter: CalibrationFilter | None
    twin: SimulatedRig | None  # the simulated rig behind the devices, when there is one
    description: dict[str, Any]  # for result.json: which rig and backends
    closers: list[Callable[[], None]] = dataclasses.field(default_factory=list)
    core: Any = None  # the Micro-Manager core, when there is one

    def close(self) -> None:
        """Field output off, acquisition stopped, devices released; never raises."""
        with contextlib.suppress(Exception):
            self.field.emergency_off()
        for close in reversed(self.closers):
            with contextlib.suppress(Exception):
                close()
        self.closers.clear()

    def timing(self) -> dict[str, Any]:
        """Backend figures for timing.json (the SLM's send rate and costs)."""
        report = getattr(self.projector, "timing", None)
        return {"projector": report()} if callable(report) else {}


def _open_core(rig_file: RigFile, twin: SimulatedRig | None) -> Any:
    """The Micro-Manager core of the rig file: the twin served, the demo, or a lab's file."""
    m = rig_file.micromanager
    assert m is not None
    if m.config == "twin":
        from hardware.twin_mm import serve_twin

        assert twin is not None
        return serve_twin(twin, m.camera, m.xy_stage, m.slm, m.filter, m.frame_interval_ms)
    from pymmcore_plus.experimental.unicore import UniMMCore

    core = UniMMCore()
    path = rig_file.config_path()
    try:
        if path is None:  # "demo": Micro-Manager's demo devices from mm-test-adapters
            core.loadSystemConfiguration()
        else:
            core.loadSystemConfiguration(str(path))
    except (RuntimeError, OSError, ValueError) as exc:
        raise DeviceError(f"micromanager: cannot load {path or 'the demo configuration'}: "
                          f"{str(exc).strip().splitlines()[0]}") from None
    if m.python_slm is not None:
        from hardware.memory_slm import MemorySLM

        core.loadPyDevice(m.python_slm.label, MemorySLM(m.python_slm.width_px, m.python_slm.height_px))
        core.initializeDevice(m.python_slm.label)
    return core


def open_rig(rig_file: RigFile, scenario: Scenario, seed: int, clock_s: Callable[[], float],
             camera_timeout_s: float = 2.0) -> OpenRig:
    """Open every device of the rig file; the field generator ends up off."""
    twin = SimulatedRig(scenario, seed, clock_s=clock_s) if rig_file.uses_twin() else None
    if twin is not None:  # wall-clock devices: nothing may compile at the first call
        twin.warm_up(camera=True)
    closers: list[Callable[[], None]] = []
    try:
        return _open(rig_file, twin, clock_s, camera_timeout_s, closers)
    except BaseException:
        for close in reversed(closers):
            with contextlib.suppress(Exception):
                close()
        raise


def _open(rig_file: RigFile, twin: SimulatedRig | None, clock_s: Callable[[], float],
          camera_timeout_s: float, closers: list[Callable[[], None]]) -> OpenRig:
    d = rig_file.devices
    f = rig_file.field
    description: dict[str, Any] = {"name": rig_file.name, "backends": d.model_dump()}
    # the field generator first: whatever else fails, its output is known to be off
    if d.field == "visa":
        from hardware.visa import VisaFieldGenerator

        v = f.visa
        assert v is not None
        visa_field = VisaFieldGenerator.open(
            v.resource, v.dialect, channel=v.channel, library=rig_file.visa_library(),
            timeout_ms=v.timeout_ms, max_amplitude_vpp=f.max_amplitude_vpp,
            frequency_hz=f.frequency_hz, amplitude_vpp=f.amplitude_vpp,
            load="INF" if v.load_ohm == "high-z" else f"{v.load_ohm:g}")
        closers.append(visa_field.close)
        field_generator: FieldGenerator = visa_field
        if twin is not None:  # the twin's electrodes hang on the instrument's output
            field_generator = WiredField(visa_field, twin.field)
            field_generator.set_output(False)
        description["field"] = {"resource": v.resource, "dialect": v.dialect, "channel": v.channel,
                                "identity": visa_field.identity}
    else:
        assert twin is not None
        field_generator = LimitedField(twin.field, f.max_amplitude_vpp)
        field_generator.set_output(False)
        field_generator.set_frequency_hz(f.frequency_hz)
        field_generator.set_amplitude_vpp(f.amplitude_vpp)
    core = None
    if rig_file.micromanager is not None and rig_file.uses("micromanager"):
        from hardware.micromanager import require_labels

        m = rig_file.micromanager
        core = _open_core(rig_file, twin)
        closers.append(core.unloadAllDevices)
        roles = {"camera": m.camera if d.camera == "micromanager" else None,
                 "xy_stage": m.xy_stage if d.stage == "micromanager" else None,
                 "slm": m.slm if d.projector == "micromanager" else None,
                 "filter": m.filter if d.calibration_filter == "micromanager" else None}
        require_labels(core, {k: v for k, v in roles.items() if v is not None},
                       str(rig_file.config_path() or f"the {m.config} configuration"))
        core.setTimeoutMs(m.timeout_ms)
        description["micromanager"] = {"config": m.config, **{k: v for k, v in roles.items() if v}}
    camera = _camera(rig_file, twin, core, clock_s, camera_timeout_s, closers)
    stage = _stage(rig_file, twin, core)
    projector = _projector(rig_file, twin, core, clock_s, closers)
    light_filter = _filter(rig_file, twin, core)
    from hardware.micromanager import (
        MMCamera,
        MMShutterFilter,
        MMSLMProjector,
        MMStateFilter,
        MMXYStage,
    )

    if isinstance(camera, MMCamera):  # no frame begun before a change of scene counts as after it
        if isinstance(stage, MMXYStage):
            stage.on_rest = camera.scene_moved
        if isinstance(projector, MMSLMProjector):
            projector.on_image = camera.scene_moved
        if isinstance(light_filter, (MMStateFilter, MMShutterFilter)):
            light_filter.on_move = camera.scene_moved
    return OpenRig(camera, stage, projector, field_generator, light_filter, twin, description,
                   closers, core)


def _camera(rig_file: RigFile, twin: SimulatedRig | None, core: Any, clock_s: Callable[[], float],
            timeout_s: float, closers: list[Callable[[], None]]) -> Camera:
    if rig_file.devices.camera == "twin":
        assert twin is not None
        return twin.camera
    from hardware.micromanager import MMCamera

    assert rig_file.micromanager is not None
    camera = MMCamera(core, rig_file.micromanager.camera, clock_s, timeout_s)
    closers.append(camera.close)
    return camera


def _stage(rig_file: RigFile, twin: SimulatedRig | None, core: Any) -> XYStage:
    if rig_file.devices.stage == "twin":
        assert twin is not None
        return twin.stage
    from hardware.micromanager import MMXYStage

    m = rig_file.micromanager
    assert m is not None
    box = rig_file.limits.stage_box_um
    if twin is not None and m.config == "twin":
        reach = twin.stage.get_limits_um()
        box = reach if box is None else (max(box[0], reach[0]), max(box[1], reach[1]),
                                         min(box[2], reach[2]), min(box[3], reach[3]))
        speed_um_s = twin.scenario.stage.max_speed_mm_s * 1e3
        settle_s = twin.scenario.stage.settle_time_s
    else:
        speed_um_s, settle_s = m.stage_speed_mm_s * 1e3, m.stage_settle_s
    assert box is not None
    return MMXYStage(core, m.xy_stage, box, speed_um_s, settle_s)


def _projector(rig_file: RigFile, twin: SimulatedRig | None, core: Any,
               clock_s: Callable[[], float], closers: list[Callable[[], None]]) -> Projector:
    if rig_file.devices.projector == "twin":
        assert twin is not None
        return twin.projector
    from hardware.micromanager import MMSLMProjector

    m = rig_file.micromanager
    assert m is not None and m.slm is not None
    projector = MMSLMProjector(core, m.slm, m.slm_rate_hz, clock_s, m.timeout_ms / 1e3)
    closers.append(projector.close)
    return projector


def _filter(rig_file: RigFile, twin: SimulatedRig | None, core: Any) -> CalibrationFilter | None:
    backend = rig_file.devices.calibration_filter
    if backend == "none":
        return None
    if backend == "twin":
        assert twin is not None
        return twin.calibration_filter
    from hardware.micromanager import MMShutterFilter, MMStateFilter

    m = rig_file.micromanager
    assert m is not None and m.filter is not None
    if m.config == "twin":
        from hardware.twin_mm import FILTER_STATES

        return MMStateFilter(core, m.filter, FILTER_STATES[1], FILTER_STATES[0])
    if m.filter_in is not None and m.filter_out is not None:
        return MMStateFilter(core, m.filter, m.filter_in, m.filter_out)
    return MMShutterFilter(core, m.filter)


class WiredField(FieldGenerator):
    """An instrument whose output also drives the twin's field (a rehearsal with a real or
    simulated function generator and the twin's sample): the instrument says what is on."""

    def __init__(self, instrument: FieldGenerator, twin_field: FieldGenerator) -> None:
        self._instrument = instrument
        self._twin = twin_field
        self.max_amplitude_vpp = getattr(instrument, "max_amplitude_vpp", None)

    def set_output(self, on: bool) -> None:
        if on:
            self._instrument.set_output(True)
            self._twin.set_output(True)
        else:
            try:
                self._instrument.set_output(False)
            finally:
                self._twin.set_output(False)

    def get_output(self) -> bool:
        return self._instrument.get_output()

    def emergency_off(self) -> None:
        try:
            self._instrument.emergency_off()
        finally:
            self._twin.emergency_off()

    def set_frequency_hz(self, frequency_hz: float) -> None:
        self._instrument.set_frequency_hz(frequency_hz)

    def set_amplitude_vpp(self, amplitude_vpp: float) -> None:
        self._instrument.set_amplitude_vpp(amplitude_vpp)


class LimitedField(FieldGenerator):
    """A field generator that refuses an amplitude above the rig's limit (the twin's; the
    VISA backend holds the limit itself)."""

    def __init__(self, field_generator: FieldGenerator, max_amplitude_vpp: float) -> None:
        self._field = field_generator
        self.max_amplitude_vpp = max_amplitude_vpp

    def set_output(self, on: bool) -> None:
        self._field.set_output(on)

    def get_output(self) -> bool:
        return self._field.get_output()

    def emergency_off(self) -> None:
        self._field.emergency_off()

    def set_frequency_hz(self, frequency_hz: float) -> None:
        self._field.set_frequency_hz(frequency_hz)

    def set_amplitude_vpp(self, amplitude_vpp: float) -> None:
        if amplitude_vpp > self.max_amplitude_vpp:
            raise ValueError(f"amplitude {amplitude_vpp} Vpp exceeds the rig's limit "
                             f"{self.max_amplitude_vpp} Vpp")
        self._field.set_amplitude_vpp(amplitude_vpp)
