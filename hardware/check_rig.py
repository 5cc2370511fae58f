"""``oemtwin check-rig``: the conformance checks that are safe on a rig with a sample, and
the timings that matter to the loop.

Safe: the stage moves ``stage_step_um`` and back, inside its travel box; the DMD shows
only blank images; the field generator's output is only ever switched off. Each device's
checks are one row: passed, or the first broken promise (an exception is a failure too).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hardware.conformance import (
    check_calibration_filter,
    check_camera,
    check_field_generator,
    check_projector,
    check_stage,
)
from hardware.dmd_raster import rasterise_rings
from hardware.interfaces import DeviceError
from hardware.rig import OpenRig


@dataclass(frozen=True)
class CheckRow:
    device: str
    backend: str
    failures: list[str]

    @property
    def passed(self) -> bool:
        return not self.failures


def _run(check: Callable[[], list[str]], device: str) -> list[str]:
    try:
        return check()
    except (DeviceError, ValueError, RuntimeError) as exc:
        return [f"{device}: {exc}"]


def _frame_interval_ms(rig: OpenRig, frames: int = 6) -> float:
    stamps = [rig.camera.snap().timestamp_s for _ in range(frames)]
    return float(np.median(np.diff(stamps)) * 1e3)


def _settle_s(rig: OpenRig, step_um: float) -> float:
    """Wall time from a move command of ``step_um`` until the stage is no longer busy (and back)."""
    x, y = rig.stage.get_position_um()
    x0, _y0, x1, _y1 = rig.stage.get_limits_um()
    goal = x + step_um if x + step_um <= x1 else x - step_um
    times = []
    for target in (goal, x):
        started = time.perf_counter()
        rig.stage.set_position_um(float(np.clip(target, x0, x1)), y)
        while rig.stage.is_busy():
            time.sleep(0.001)
        times.append(time.perf_counter() - started)
    return float(np.mean(times))


def _slm_update_ms(rig: OpenRig, repeats: int = 5) -> float:
    width, height = rig.projector.get_resolution_px()
    blank = np.zeros((height, width), bool)
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        rig.projector.show_image(blank)
        times.append(time.perf_counter() - started)
    return float(np.median(times) * 1e3)


def raster_ms(shape_px: tuple[int, int] = (1080, 1920), patterns: int = 6, repeats: int = 20) -> float:
    """The cost of rasterising ``patterns`` rings into a DMD image of ``shape_px`` (ms)."""
    rng = np.random.default_rng(0)
    uv = rng.uniform([100, 100], [shape_px[1] - 100, shape_px[0] - 100], (patterns, 2))
    theta = rng.uniform(-np.pi, np.pi, patterns)
    out = np.zeros(shape_px, np.uint8)
    started = time.perf_counter()
    for _ in range(repeats):
        rasterise_rings(shape_px, uv, theta, 80.0, out=out)
    return (time.perf_counter() - started) / repeats * 1e3


def check_rig(rig: OpenRig, backends: dict[str, str], stage_step_um: float = 50.0
              ) -> tuple[list[CheckRow], dict[str, Any]]:
    """(one row per device, timings); the field is off at the end, whatever happened."""
    rows = []
    timings: dict[str, Any] = {}
    try:
        rig.field.set_output(False)
        rows.append(CheckRow("camera", backends["camera"], _run(lambda: check_camera(rig.camera), "camera")))
        if rows[-1].passed:
            timings["frame_interval_ms"] = round(_frame_interval_ms(rig), 3)
        rows.append(CheckRow("stage", backends["stage"], _run(
            lambda: check_stage(rig.stage, time.sleep, step_um=stage_step_um), "stage")))
        if rows[-1].passed:
            timings["stage_move_and_settle_s"] = round(_settle_s(rig, stage_step_um), 4)
        rows.append(CheckRow("projector", backends["projector"], _run(
            lambda: check_projector(rig.projector, show_light=False), "projector")))
        if rows[-1].passed:
            timings["slm_update_ms"] = round(_slm_update_ms(rig), 3)
            width, height = rig.projector.get_resolution_px()
            timings["ring_raster_ms"] = round(raster_ms((height, width)), 3)
        if rig.calibration_filter is not None:
            light_filter = rig.calibration_filter
            rows.append(CheckRow("calibration filter", backends["calibration_filter"], _run(
                lambda: check_calibration_filter(light_filter), "calibration filter")))
        rows.append(CheckRow("field generator", backends["field"], _run(
            lambda: check_field_generator(rig.field, switch_on=False) + _limit(rig), "field generator")))
    finally:
        rig.field.emergency_off()
    return rows, timings


def _limit(rig: OpenRig) -> list[str]:
    limit = getattr(rig.field, "max_amplitude_vpp", None)
    if limit is None:
        return []
    try:
        rig.field.set_amplitude_vpp(limit * 1.5)
    except ValueError:
        return []
    return [f"field generator: an amplitude above the rig's limit {limit} Vpp is accepted"]
