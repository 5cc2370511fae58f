"""The twin served as Micro-Manager devices (pymmcore-plus ``UniMMCore`` Python devices).

    core = serve_twin(rig, camera="Camera", xy_stage="XY", slm="DMD", filter="Filter")

The simulated rig's camera, XY stage, DMD and calibration filter become Micro-Manager
devices, so that a run goes loop -> Micro-Manager backend -> pymmcore-plus -> twin, and
Micro-Manager tools can look at the twin as at a microscope. The DMD sees only the SLM
images it is sent: it finds the ring patterns in them (:mod:`hardware.dmd_raster`) and
makes their traps; any other image (calibration spots) is light for the camera only.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from typing import Any

import numpy as np
from pymmcore_plus.experimental.unicore import (
    SimpleCameraDevice,
    StateDevice,
    UniMMCore,
    XYStageDevice,
)

from hardware.dmd_raster import find_rings, rasterise_rings, ring_radius_px
from hardware.memory_slm import MemorySLM
from hardware.simulated import SimulatedRig

FILTER_STATES = {0: "out", 1: "in"}
_MATCH_SHARE = 0.05  # lit pixels that the found rings may fail to reproduce


class TwinCamera(SimpleCameraDevice):
    """The twin's camera; a sequence acquisition renders one frame every ``interval_ms``."""

    def __init__(self, rig: SimulatedRig, interval_ms: float) -> None:
        super().__init__()
        self._camera = rig.camera
        self._interval_s = interval_ms / 1e3

    def sensor_shape(self) -> tuple[int, int]:
        return self._camera.get_shape_px()

    def dtype(self) -> Any:
        return np.uint16

    def get_exposure(self) -> float:
        return self._camera.get_exposure_ms()

    def set_exposure(self, exposure: float) -> None:
        self._camera.set_exposure_ms(exposure)

    def snap(self, buffer: np.ndarray) -> Mapping:
        frame = self._camera.snap()
        buffer[:] = frame.image
        return {"TwinTime-s": f"{frame.timestamp_s:.6f}"}

    def start_sequence(self, n: int | None,
                       get_buffer: Callable[[Sequence[int], Any], np.ndarray]) -> Iterator[Mapping]:
        # a real camera's frame rate, not as fast as the renderer goes (it would starve the loop)
        due = time.monotonic()
        limit = n if n is not None else 2**63
        for _ in range(limit):
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            due = max(due + self._interval_s, time.monotonic())
            yield self.snap(get_buffer(self.sensor_shape(), self.dtype()))


class TwinXYStage(XYStageDevice):
    """The twin's stage; moves take the time the simulated stage takes."""

    def __init__(self, rig: SimulatedRig) -> None:
        super().__init__()
        self._stage = rig.stage

    def set_position_um(self, x: float, y: float) -> None:
        self._stage.set_position_um(x, y)
        # a Python stage emits its own position events (pymmcore-plus does not)
        self.core.events.XYStagePositionChanged.emit(self.get_label(), x, y)

    def get_position_um(self) -> tuple[float, float]:
        return self._stage.get_position_um()

    def busy(self) -> bool:
        return self._stage.is_busy()

    def home(self) -> None:
        x0, y0, x1, y1 = self._stage.get_limits_um()
        self.set_position_um((x0 + x1) / 2, (y0 + y1) / 2)

    def stop(self) -> None:
        raise NotImplementedError("the twin's stage finishes every move it starts")

    def set_origin_x(self) -> None:
        raise NotImplementedError("the twin's stage odometry has a fixed origin")

    def set_origin_y(self) -> None:
        raise NotImplementedError("the twin's stage odometry has a fixed origin")


class TwinSLM(MemorySLM):
    """The twin's DMD as an 8-bit SLM: ``display_image`` turns the image into traps."""

    def __init__(self, rig: SimulatedRig) -> None:
        width, height = rig.projector.get_resolution_px()
        super().__init__(width, height)
        self._projector = rig.projector
        self._field = rig.field
        o = rig.optics.projector
        pattern_radius_um = rig.scenario.oems.pattern_diameter_um / 2
        self._radius_hint_px = pattern_radius_um / (float(o.um_per_px.mean()) * o.mean_scale)
        self._radius_px: float | None = None  # measured on the first image of rings
        self._check = np.zeros((height, width), np.uint8)
        self.decode_s = 0.0

    def display_image(self) -> None:
        super().display_image()
        started = time.perf_counter()
        image = self._shown
        if not image.any():
            self._projector.show_patterns_px(np.zeros((0, 2)), np.zeros(0), 0.0)
            return
        lit = (image > 0).astype(np.uint8)
        radius = self._radius_px if self._radius_px is not None else ring_radius_px(lit, self._radius_hint_px)
        uv, theta = find_rings(lit, radius)
        rings = False
        if len(uv):
            rasterise_rings(lit.shape, uv, theta, radius, out=self._check)
            rings = bool(np.count_nonzero((self._check > 0) != lit) <= _MATCH_SHARE * np.count_nonzero(lit))
        # with the field on, light makes traps only where it is a whole ring (the DEP model's
        # patterns): a ring cut by the DMD's edge holds nothing; with it off, any image is
        # light for the camera (calibration)
        if rings or self._field.get_output():
            if rings:
                self._radius_px = radius
            self._projector.show_patterns_px(uv, theta, radius)
        else:
            self._projector.show_image(lit.astype(bool))
        self.decode_s += time.perf_counter() - started


class TwinFilter(StateDevice):
    """The twin's calibration filter as a two-state slider: "out" (0) and "in" (1)."""

    def __init__(self, rig: SimulatedRig) -> None:
        super().__init__(FILTER_STATES)
        self._filter = rig.calibration_filter

    def get_state(self) -> int:
        return int(self._filter.is_in())

    def set_state(self, position: int) -> None:
        self._filter.set_in(bool(position))


def serve_twin(rig: SimulatedRig, camera: str, xy_stage: str, slm: str | None,
               filter_label: str | None, frame_interval_ms: float) -> UniMMCore:
    """A Micro-Manager core whose devices are the twin's, each current in its role."""
    core = UniMMCore()
    devices: list[tuple[str, Any]] = [(camera, TwinCamera(rig, frame_interval_ms)),
                                      (xy_stage, TwinXYStage(rig))]
    if slm is not None:
        devices.append((slm, TwinSLM(rig)))
    if filter_label is not None:
        devices.append((filter_label, TwinFilter(rig)))
    for label, device in devices:
        core.loadPyDevice(label, device)
        core.initializeDevice(label)
    core.setCameraDevice(camera)
    core.setXYStageDevice(xy_stage)
    if slm is not None:
        core.setSLMDevice(slm)
    core.setAutoShutter(False)  # no shutter: the stock MDA engine would wait for one
    return core
