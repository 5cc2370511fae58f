"""Fault injection in the twin: simulated devices that misbehave from a given time on.

A scenario's ``[[faults]]`` (``scenarios.schema.FaultConfig``) makes the
devices of the simulated rig fail as real ones do, so that the safety
interlock can be tested here and a lab can rehearse a run before a sample is
under the objective. Times are the rig's clock: simulated seconds, or wall
seconds since the run started in a wall-clock run.

* ``camera_stops``: the camera delivers its last frame again (no new frame).
* ``camera_late``: each frame comes ``delay_s`` late (in simulated time, where
  nothing can be late, a delay beyond the camera's timeout raises at once).
* ``stage_raises``: every move command raises :class:`DeviceError`.
* ``stage_never_settles``: the stage reports busy for ever.
* ``field_generator_silent``: every command and query waits ``delay_s`` and then
  raises :class:`DeviceTimeout` (at once in simulated time); the direct path
  (``emergency_off``, a device clear on a real instrument) still works.
* ``debris_on_oem``: for ``duration_s`` (default: to the end) a dark bar of debris, three
  OEM radii long and as dark as the OEM's body, lies against the rim of OEM ``oem`` in every
  frame that shows it: their blobs merge and the full-frame detector loses the OEM (it was
  lost so against a structure's edge band in vision sweeps), while the OEM itself moves on.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from collections.abc import Callable

import numpy as np

from hardware.interfaces import Camera, DeviceError, DeviceTimeout, FieldGenerator, Frame, XYStage
from scenarios.schema import FaultConfig


class FaultClock:
    """Which faults are due: ``due(kind)`` the first fault of that kind whose time has come."""

    def __init__(self, faults: list[FaultConfig], clock_s: Callable[[], float], realtime: bool,
                 timeout_s: float) -> None:
        self.faults = faults
        self.clock_s = clock_s
        self.realtime = realtime
        self.timeout_s = timeout_s
        self.released = threading.Event()  # set at the run's end: hung calls give up at once

    def due(self, kind: str) -> FaultConfig | None:
        now = self.clock_s()
        for fault in self.faults:
            if fault.kind == kind and now >= fault.at_s:
                return fault
        return None

    def late(self, fault: FaultConfig, what: str) -> None:
        """Be ``fault.delay_s`` late: wait it out on the wall clock, or in simulated time raise
        at once when it exceeds the timeout."""
        if self.realtime:
            self.released.wait(fault.delay_s)
            return
        if fault.delay_s > self.timeout_s:
            raise DeviceTimeout(f"{what}: no answer within {self.timeout_s} s (injected fault)")


# Where an OEM is in the frame now: (x_px, y_px, radius_px), or None if out of view.
OemPixels = Callable[[int], tuple[float, float, float] | None]


class FaultyCamera(Camera):
    def __init__(self, camera: Camera, faults: FaultClock, oem_pixels: OemPixels | None = None
                 ) -> None:
        self._camera = camera
        self._faults = faults
        self._oem_pixels = oem_pixels
        self._last: Frame | None = None

    def snap(self) -> Frame:
        if self._faults.due("camera_stops") is not None and self._last is not None:
            return self._last
        late = self._faults.due("camera_late")
        if late is not None:
            self._faults.late(late, "camera")
        self._last = self._with_debris(self._camera.snap())
        return self._last

    def _with_debris(self, frame: Frame) -> Frame:
        now = self._faults.clock_s()
        image = frame.image
        for fault in self._faults.faults:
            if fault.kind != "debris_on_oem" or fault.oem is None or self._oem_pixels is None:
                continue
            if not fault.at_s <= now < fault.at_s + (fault.duration_s or np.inf):
                continue
            seen = self._oem_pixels(fault.oem)
            if seen is None:
                continue
            x, y, r = seen
            h, w = image.shape
            patch = image[max(int(y - r), 0):int(y + r) + 1, max(int(x - r), 0):int(x + r) + 1]
            if image is frame.image:
                image = image.copy()
            body = np.percentile(patch, 10) if patch.size else 0  # the OEM's body's level
            x0, x1 = int(np.clip(x + 0.98 * r, 0, w)), int(np.clip(x + 3 * r, 0, w))
            y0, y1 = int(np.clip(y - 1.5 * r, 0, h)), int(np.clip(y + 1.5 * r, 0, h))
            image[y0:y1, x0:x1] = body
        return frame if image is frame.image else dataclasses.replace(frame, image=image)

    def get_shape_px(self) -> tuple[int, int]:
        return self._camera.get_shape_px()

    def get_bit_depth(self) -> int:
        return self._camera.get_bit_depth()

    def get_exposure_ms(self) -> float:
        return self._camera.get_exposure_ms()

    def set_exposure_ms(self, exposure_ms: float) -> None:
        self._camera.set_exposure_ms(exposure_ms)


class FaultyStage(XYStage):
    def __init__(self, stage: XYStage, faults: FaultClock) -> None:
        self._stage = stage
        self._faults = faults

    def get_position_um(self) -> tuple[float, float]:
        return self._stage.get_position_um()

    def set_position_um(self, x_um: float, y_um: float) -> float:
        if self._faults.due("stage_raises") is not None:
            raise DeviceError(f"stage: move to ({x_um:.1f}, {y_um:.1f}) um failed (injected fault)")
        return self._stage.set_position_um(x_um, y_um)

    def is_busy(self) -> bool:
        return self._faults.due("stage_never_settles") is not None or self._stage.is_busy()

    def get_limits_um(self) -> tuple[float, float, float, float]:
        return self._stage.get_limits_um()


class FaultyFieldGenerator(FieldGenerator):
    def __init__(self, field: FieldGenerator, faults: FaultClock) -> None:
        self._field = field
        self._faults = faults

    def _answer(self, what: str) -> None:
        silent = self._faults.due("field_generator_silent")
        if silent is None:
            return
        if self._faults.realtime:
            self._faults.released.wait(silent.delay_s)
        raise DeviceTimeout(f"field generator: no answer to {what} (injected fault)")

    def set_output(self, on: bool) -> None:
        self._answer(f"output {'on' if on else 'off'}")
        self._field.set_output(on)

    def get_output(self) -> bool:
        self._answer("an output query")
        return self._field.get_output()

    def emergency_off(self) -> None:
        self._field.emergency_off()

    def set_frequency_hz(self, frequency_hz: float) -> None:
        self._answer("a frequency command")
        self._field.set_frequency_hz(frequency_hz)

    def set_amplitude_vpp(self, amplitude_vpp: float) -> None:
        self._answer("an amplitude command")
        self._field.set_amplitude_vpp(amplitude_vpp)


def module_fault(faults: list[FaultConfig], clock_s: Callable[[], float]
                 ) -> Callable[[str], None]:
    """``check(module)``: raises for a due ``module_raises`` fault of that module, hangs
    ``delay_s`` (wall clock, once) for a due ``module_stalls``."""
    stalled: set[int] = set()

    def check(module: str) -> None:
        now = clock_s()
        for k, fault in enumerate(faults):
            if fault.module != module or now < fault.at_s:
                continue
            if fault.kind == "module_raises":
                raise RuntimeError(f"{module}: injected fault at {fault.at_s} s")
            if fault.kind == "module_stalls" and k not in stalled:
                stalled.add(k)
                time.sleep(fault.delay_s)

    return check

