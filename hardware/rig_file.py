"""Rig files (``rigs/*.toml``): which backend drives each device, and the limits that
protect the sample.

    rig = load_rig_file("rigs/twin-mm.toml")

A rig file is validated completely before any device is opened: a bad one raises
:class:`RigFileError` (one line naming the file, the key and the fault), and no device,
least of all the field generator, has been touched. Paths inside it are relative to it.

Backends: ``twin`` (the simulated rig of the run's scenario and seed, in process),
``micromanager`` (a Micro-Manager core: a lab's configuration file, Micro-Manager's demo
configuration, or the twin served as Micro-Manager devices) and, for the field
generator, ``visa`` (a SCPI function generator through PyVISA).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, model_validator

from scenarios.loader import ScenarioError, read_toml, validation_message
from scenarios.schema import Scenario

PositiveFloat = Annotated[float, Field(gt=0)]
DeviceBackend = Literal["twin", "micromanager"]
# Micro-Manager configurations that are not files: the twin's devices, or the demo devices
# of the ``mm-test-adapters`` package (MMConfig_demo.cfg)
SERVED_CONFIGS = ("twin", "demo")


class RigFileError(ScenarioError):
    """A rig file that cannot be used; the message is one line naming file, key and fault."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class DeviceBackends(_Model):
    camera: DeviceBackend = "twin"
    stage: DeviceBackend = "twin"
    projector: DeviceBackend = "twin"
    calibration_filter: DeviceBackend | Literal["none"] = "twin"
    field: Literal["twin", "visa"] = "twin"


class PythonSLM(_Model):
    """A Python SLM device that holds the last image it was sent, for a configuration
    without a DMD (Micro-Manager's demo): the loop's patterns go through Micro-Manager
    and stop there."""

    label: str = "DMD"
    width_px: Annotated[int, Field(gt=0)] = 1920
    height_px: Annotated[int, Field(gt=0)] = 1080


class MicroManagerConfig(_Model):
    config: str = Field(description='"twin", "demo" or a Micro-Manager configuration file')
    camera: str = "Camera"
    xy_stage: str = "XY"
    slm: str | None = "DMD"
    filter: str | None = Field(None, description="a state device or shutter: the calibration filter")
    filter_in: str | None = Field(None, description="state label that puts the filter in "
                                  "(state devices; a shutter is in when open)")
    filter_out: str | None = None
    python_slm: PythonSLM | None = None
    slm_rate_hz: PositiveFloat = Field(60.0, description="the SLM image is sent at most this "
                                       "often (an HDMI DMD refreshes at 60 Hz)")
    frame_interval_ms: PositiveFloat = Field(125.0, description="the twin's camera: one frame "
                                             "of its continuous acquisition every this often")
    stage_speed_mm_s: PositiveFloat = Field(2.0, description="a real stage's speed: the expected "
                                            "duration of a move (the loop waits that long, then polls)")
    stage_settle_s: Annotated[float, Field(ge=0)] = 0.05
    timeout_ms: Annotated[int, Field(gt=0)] = 2000

    @model_validator(mode="after")
    def _filter_states(self) -> MicroManagerConfig:
        if (self.filter_in is None) != (self.filter_out is None):
            raise ValueError("filter_in and filter_out come together (state labels of a state "
                             "device), or neither (a shutter)")
        if self.python_slm is not None and self.slm not in (None, self.python_slm.label):
            raise ValueError(f"slm {self.slm!r} is not the python_slm's label "
                             f"{self.python_slm.label!r}")
        return self


class VisaConfig(_Model):
    resource: str = Field(description='a VISA resource name, e.g. "TCPIP0::192.0.2.5::INSTR"')
    dialect: Literal["keysight-33500", "siglent-sdg"]
    channel: Annotated[int, Field(ge=1, le=2)] = 1
    library: str = Field("", description='the VISA library: "" (the system\'s), "@py", or '
                         '"FILE.yaml@sim" for a pyvisa-sim definition (relative to the rig file)')
    timeout_ms: Annotated[int, Field(gt=0)] = 500
    load_ohm: PositiveFloat | Literal["high-z"] = "high-z"


class FieldConfig(_Model):
    frequency_hz: PositiveFloat = 30e3  # II-B: 30 kHz, 30 Vpp
    amplitude_vpp: PositiveFloat = 30.0
    max_amplitude_vpp: PositiveFloat = Field(30.0, description="no command sets more: the "
                                             "sample's limit")
    visa: VisaConfig | None = None

    @model_validator(mode="after")
    def _within_limit(self) -> FieldConfig:
        if self.amplitude_vpp > self.max_amplitude_vpp:
            raise ValueError(f"amplitude_vpp {self.amplitude_vpp} exceeds max_amplitude_vpp "
                             f"{self.max_amplitude_vpp}")
        return self


class Limits(_Model):
    stage_box_um: tuple[float, float, float, float] | None = Field(
        None, description="(x_min, y_min, x_max, y_max): no stage move leaves it; required for "
        "a Micro-Manager stage of a real configuration")
    kinematics_max_lag_ms: PositiveFloat | None = Field(
        None, description="a kinematics step this late trips the interlock; default the "
        "scenario's realtime.max_lag_periods (10 ms). Raise it only where no sample is at stake")

    @model_validator(mode="after")
    def _box(self) -> Limits:
        box = self.stage_box_um
        if box is not None and not (box[0] < box[2] and box[1] < box[3]):
            raise ValueError(f"stage_box_um {box} is empty (x_min < x_max and y_min < y_max)")
        return self


class RigFile(_Model):
    name: str
    scenario: str = Field(description="the scenario whose optics, OEMs and calibration target "
                          "the rig has (and that the twin simulates); a name or a path")
    seed: Annotated[int, Field(ge=0)] = Field(0, description="the twin's seed, for check-rig and calibrate")
    devices: DeviceBackends = DeviceBackends()
    micromanager: MicroManagerConfig | None = None
    field: FieldConfig = FieldConfig()
    limits: Limits = Limits()
    _source_dir: str = PrivateAttr(default=".")

    @model_validator(mode="after")
    def _complete(self) -> RigFile:
        d = self.devices
        mm = [name for name in ("camera", "stage", "projector", "calibration_filter")
              if getattr(d, name) == "micromanager"]
        if mm and self.micromanager is None:
            raise ValueError(f"devices.{mm[0]} is 'micromanager' but there is no [micromanager] section")
        if self.micromanager is not None:
            m = self.micromanager
            if d.projector == "micromanager" and m.slm is None:
                raise ValueError("devices.projector is 'micromanager' but micromanager.slm names no SLM")
            if d.calibration_filter == "micromanager" and m.filter is None:
                raise ValueError("devices.calibration_filter is 'micromanager' but micromanager.filter "
                                 "names no device")
            if d.stage == "micromanager" and m.config != "twin" and self.limits.stage_box_um is None:
                raise ValueError("a Micro-Manager stage needs limits.stage_box_um (the travel that "
                                 "is safe for the sample)")
        if d.field == "visa" and self.field.visa is None:
            raise ValueError("devices.field is 'visa' but there is no [field.visa] section")
        return self

    def uses(self, backend: str) -> bool:
        return backend in self.devices.model_dump().values()

    def uses_twin(self) -> bool:
        """Whether the run builds the simulated rig: a device of it, or the twin served."""
        return self.uses("twin") or (self.micromanager is not None and self.micromanager.config == "twin")

    def resolve(self, relative: str) -> Path:
        """A path of the rig file, relative to the file's folder."""
        path = Path(relative)
        return path if path.is_absolute() else Path(self._source_dir) / path

    def config_path(self) -> Path | None:
        """The Micro-Manager configuration file, or None for a served one."""
        if self.micromanager is None or self.micromanager.config in SERVED_CONFIGS:
            return None
        return self.resolve(self.micromanager.config)

    def visa_library(self) -> str:
        """The VISA library argument with a pyvisa-sim definition's path resolved."""
        assert self.field.visa is not None
        library = self.field.visa.library
        if library.endswith("@sim") and len(library) > len("@sim"):
            return f"{self.resolve(library[:-len('@sim')])}@sim"
        return library

    def bound(self, scenario: Scenario) -> Scenario:
        """The scenario with this rig's interlock bounds (the run's record names them)."""
        lag_ms = self.limits.kinematics_max_lag_ms
        if lag_ms is None:
            return scenario
        periods = lag_ms / 1e3 * scenario.modules.kinematics.rate_hz
        return scenario.model_copy(update={"realtime": scenario.realtime.model_copy(
            update={"max_lag_periods": periods})})

    def scenario_ref(self) -> str:
        """The scenario: a built-in name as given, a path resolved against the rig file."""
        path = Path(self.scenario)
        return self.scenario if not path.suffix else str(self.resolve(self.scenario))


def _needed_packages(rig: RigFile) -> list[tuple[str, str, str]]:
    """(module, what needs it, the extra that brings it) for the rig's backends."""
    needed = []
    if rig.uses("micromanager"):
        needed.append(("pymmcore_plus", "the micromanager backend", "micromanager"))
        if rig.micromanager is not None and rig.micromanager.config == "demo":
            needed.append(("mm_test_adapters", "micromanager.config = \"demo\"", "micromanager"))
    if rig.uses("visa"):
        needed.append(("pyvisa", "the visa backend", "visa"))
        if rig.field.visa is not None and rig.field.visa.library.endswith("@sim"):
            needed.append(("pyvisa_sim", "a pyvisa-sim library", "visa"))
    return needed


def load_rig_file(path: str | Path) -> RigFile:
    """Read and validate a rig file, and check that the files it names exist; raises
    :class:`RigFileError` with one line."""
    path = Path(path)
    try:
        data = read_toml(path, "rig file")
    except ScenarioError as exc:
        raise RigFileError(str(exc)) from None
    try:
        rig = RigFile.model_validate(data)
    except ValidationError as exc:
        raise RigFileError(f"{path}: {validation_message(RigFile, exc)}") from None
    rig._source_dir = str(path.resolve().parent)
    for module, backend, extra in _needed_packages(rig):
        if importlib.util.find_spec(module) is None:
            raise RigFileError(f"{path}: {backend} needs the Python package {module}, which is not "
                               f"installed: pip install 'oemtwin[{extra}]'")
    config = rig.config_path()
    if config is not None and not config.is_file():
        raise RigFileError(f"{path}: micromanager.config: no such file {config}")
    if rig.field.visa is not None and rig.field.visa.library.endswith("@sim"):
        definition = Path(rig.visa_library()[:-len("@sim")])
        if definition.suffix and not definition.is_file():
            raise RigFileError(f"{path}: field.visa.library: no such file {definition}")
    return rig
