"""Calibrating the rig of a rig file (``oemtwin calibrate --rig RIG``), in wall-clock time.

Where the procedure needs a person (the dot-grid target under the objective, the device
back, a calibration filter that no device moves), ``ask(question)`` prompts and waits;
on the twin the twin does it. The field stays off throughout.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from typing import Any

from hardware.interfaces import CalibrationFilter
from hardware.rig import OpenRig
from hardware.rig_file import RigFile
from scenarios import Scenario
from twin.calibration.procedure import RigDevices, calibrate_rig
from twin.calibration.simulated import rig_identity

_SAMPLES = {"target": "put the dot-grid calibration target under the objective",
            "device": "put the OET device back under the objective"}


class ManualFilter(CalibrationFilter):
    """A calibration filter that the operator moves by hand, prompted."""

    def __init__(self, ask: Callable[[str], None]) -> None:
        self._ask = ask
        self._in: bool | None = None

    def set_in(self, inserted: bool) -> None:
        if inserted is not self._in:
            self._ask("insert the calibration filter" if inserted else "take the calibration filter out")
            self._in = inserted

    def is_in(self) -> bool:
        return bool(self._in)


def calibrate_on_rig(rig_file: RigFile, scenario: Scenario, rig: OpenRig,
                     ask: Callable[[str], None], twin_is_sensed: bool,
                     progress: Callable[[str], None] = lambda _message: None
                     ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """(calibration file content, the twin's truth under the same names, or None on a
    real rig). Raises CalibrationError (one line) when a step cannot measure what it needs."""
    twin = rig.twin if twin_is_sensed else None
    if twin is not None:
        twin.warm_up(camera=True, light=True)  # the camera sees DMD images within its timeout
    scene_moved = getattr(rig.camera, "scene_moved", lambda: None)

    def place_sample(sample: str) -> None:
        if twin is not None:
            twin.place_sample(sample)
        else:
            ask(_SAMPLES[sample])
        scene_moved()  # no frame begun before the swap is of the new sample

    light_filter = rig.calibration_filter if rig.calibration_filter is not None else ManualFilter(ask)
    devices = RigDevices(rig.camera, rig.stage, rig.projector, rig.field, light_filter)
    content = calibrate_rig(devices, scenario, place_sample, time.sleep, progress)
    if twin is not None:
        provenance = {**rig_identity(scenario, rig_file.seed, twin), "rig_file": rig_file.name}
        truth = {**twin.calibration_truth(), "measured_on": provenance}
    else:
        provenance = {"rig": rig_file.name, "backends": rig_file.devices.model_dump(),
                      "rig_file_sha256": hashlib.sha256(
                          rig_file.model_dump_json().encode()).hexdigest()}
        truth = None
    content["measured_on"] = provenance
    return content, truth
