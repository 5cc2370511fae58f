"""Micro-Manager backends (pymmcore-plus): camera, XY stage, DMD (an SLM) and the
calibration filter, on one core loaded from the lab's configuration.

    core = open_core(rig_file)                        # or the twin served: hardware.twin_mm
    camera = MMCamera(core, "Camera", clock_s, timeout_s=1.0)

Frames come from a continuous sequence acquisition, newest first; positions are polled
(stage events lag); the SLM image is sent at the rate the device takes, and every send
is ``setSLMImage`` then ``displaySLMImage`` (adapters differ on whether the first
displays). Micro-Manager's errors become :class:`DeviceError` naming the device, a
frame that does not come in time a :class:`DeviceTimeout`: the interlock's faults.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from hardware.dmd_raster import rasterise_rings
from hardware.interfaces import (
    CalibrationFilter,
    Camera,
    DeviceError,
    DeviceTimeout,
    Frame,
    Projector,
    XYStage,
)

_POLL_S = 0.002


def _call(what: str, action: Callable[..., Any], *args: Any) -> Any:
    """``action(*args)`` with Micro-Manager's errors as a DeviceError naming ``what``."""
    try:
        return action(*args)
    except RuntimeError as exc:
        raise DeviceError(f"{what}: {str(exc).strip().splitlines()[0]}") from None


def require_labels(core: Any, labels: dict[str, str], source: str) -> None:
    """Every label that the rig file names is a loaded device of the right type; raises
    DeviceError naming the first that is not."""
    from pymmcore_plus import DeviceType

    loaded = set(core.getLoadedDevices())
    kinds = {"camera": DeviceType.Camera, "xy_stage": DeviceType.XYStage, "slm": DeviceType.SLM,
             "filter": (DeviceType.State, DeviceType.Shutter)}
    for role, label in labels.items():
        if label not in loaded:
            raise DeviceError(f"micromanager: {source} has no device labelled {label!r} "
                              f"(micromanager.{role}); it has: {', '.join(sorted(loaded - {'Core'}))}")
        wanted = kinds[role]
        wanted = wanted if isinstance(wanted, tuple) else (wanted,)
        if core.getDeviceType(label) not in wanted:
            raise DeviceError(f"micromanager: {label!r} (micromanager.{role}) is a "
                              f"{core.getDeviceType(label).name}, not a "
                              f"{' or '.join(w.name for w in wanted)}")


class MMCamera(Camera):
    """The newest frame of a continuous sequence acquisition; ``snap`` waits for a frame
    newer than the one it gave last, at most ``timeout_s``."""

    def __init__(self, core: Any, label: str, clock_s: Callable[[], float], timeout_s: float) -> None:
        self._core = core
        self._label = label
        self._clock_s = clock_s
        self._timeout_s = timeout_s
        self._last_number: str | None = None
        self._start_s = 0.0
        self._lock = threading.Lock()
        _call(f"camera {label!r}", core.setCameraDevice, label)

    def _ensure_running(self) -> None:
        if not self._core.isSequenceRunning(self._label):
            if self._last_number is not None:
                raise DeviceError(f"camera {self._label!r}: the sequence acquisition stopped")
            self._start_s = self._clock_s()
            _call(f"camera {self._label!r}", self._core.startContinuousSequenceAcquisition, 0.0)

    def snap(self) -> Frame:
        with self._lock:
            self._ensure_running()
            deadline = time.monotonic() + self._timeout_s
            while True:
                if self._core.getRemainingImageCount() > 0:
                    image, metadata = _call(f"camera {self._label!r}", self._core.getLastImageAndMD)
                    number = metadata.get("ImageNumber")
                    if number != self._last_number:
                        break
                if not self._core.isSequenceRunning(self._label):
                    raise DeviceError(f"camera {self._label!r}: the sequence acquisition stopped")
                if time.monotonic() > deadline:
                    raise DeviceTimeout(f"camera {self._label!r}: no new frame within "
                                        f"{self._timeout_s} s")
                time.sleep(_POLL_S)
            self._last_number = number
            elapsed = metadata.get("ElapsedTime-ms")
            stamp = self._start_s + float(elapsed) / 1e3 if elapsed is not None else self._clock_s()
            return Frame(np.asarray(image).astype(np.uint16, copy=False), stamp, self.get_exposure_ms())

    def get_shape_px(self) -> tuple[int, int]:
        return int(self._core.getImageHeight()), int(self._core.getImageWidth())

    def get_bit_depth(self) -> int:
        return int(self._core.getImageBitDepth())

    def get_exposure_ms(self) -> float:
        return float(_call(f"camera {self._label!r}", self._core.getExposure, self._label))

    def set_exposure_ms(self, exposure_ms: float) -> None:
        if not exposure_ms > 0:
            raise ValueError(f"exposure must be positive (got {exposure_ms} ms)")
        _call(f"camera {self._label!r}", self._core.setExposure, self._label, float(exposure_ms))

    def close(self) -> None:
        if self._core.isSequenceRunning(self._label):
            self._core.stopSequenceAcquisition(self._label)


class MMXYStage(XYStage):
    """A Micro-Manager XY stage held inside the rig file's travel box; the expected move
    duration is distance / ``speed_um_s`` plus ``settle_s``."""

    def __init__(self, core: Any, label: str, box_um: tuple[float, float, float, float],
                 speed_um_s: float, settle_s: float) -> None:
        self._core = core
        self._label = label
        self._box = box_um
        self._speed_um_s = speed_um_s
        self._settle_s = settle_s
        _call(f"stage {label!r}", core.setXYStageDevice, label)

    def get_position_um(self) -> tuple[float, float]:
        x, y = _call(f"stage {self._label!r}", self._core.getXYPosition, self._label)
        return float(x), float(y)

    def set_position_um(self, x_um: float, y_um: float) -> float:
        x0, y0, x1, y1 = self._box
        if not (x0 <= x_um <= x1 and y0 <= y_um <= y1):
            raise ValueError(f"stage target ({x_um:.1f}, {y_um:.1f}) um is outside the travel box "
                             f"{self._box}")
        here = np.asarray(self.get_position_um())
        _call(f"stage {self._label!r}", self._core.setXYPosition, self._label, float(x_um), float(y_um))
        return float(np.hypot(*(np.array([x_um, y_um]) - here))) / self._speed_um_s + self._settle_s

    def is_busy(self) -> bool:
        return bool(_call(f"stage {self._label!r}", self._core.deviceBusy, self._label))

    def get_limits_um(self) -> tuple[float, float, float, float]:
        return self._box


class MMSLMProjector(Projector):
    """The DMD as a Micro-Manager SLM: ring patterns rasterised into its image
    (:mod:`hardware.dmd_raster`), sent at most ``rate_hz`` times a second. Patterns that
    come sooner wait for the next call after the interval; a blank or a whole image
    (calibration) is sent at once."""

    def __init__(self, core: Any, label: str, rate_hz: float, clock_s: Callable[[], float]) -> None:
        self._core = core
        self._label = label
        self._interval_s = 1.0 / rate_hz
        self._clock_s = clock_s
        self._width = int(_call(f"projector {label!r}", core.getSLMWidth, label))
        self._height = int(_call(f"projector {label!r}", core.getSLMHeight, label))
        self._image = np.zeros((self._height, self._width), np.uint8)
        self._last_send_s = -np.inf
        self.sends = 0
        self.deferred = 0
        self.raster_s = 0.0
        self.send_s = 0.0

    def get_resolution_px(self) -> tuple[int, int]:
        return self._width, self._height

    def _send(self) -> None:
        started = time.perf_counter()
        _call(f"projector {self._label!r}", self._core.setSLMImage, self._label, self._image)
        _call(f"projector {self._label!r}", self._core.displaySLMImage, self._label)
        self.send_s += time.perf_counter() - started
        self.sends += 1
        self._last_send_s = self._clock_s()

    def show_patterns_px(self, uv_px: np.ndarray, theta_rad: np.ndarray, radius_px: float) -> None:
        uv_px = np.asarray(uv_px, float)
        theta_rad = np.asarray(theta_rad, float)
        if uv_px.ndim != 2 or uv_px.shape[1] != 2 or theta_rad.shape != (len(uv_px),):
            raise ValueError(f"patterns need uv (n, 2) and theta (n,), got {uv_px.shape} and "
                             f"{theta_rad.shape}")
        if not radius_px >= 0:
            raise ValueError(f"pattern radius must not be negative (got {radius_px} px)")
        if len(uv_px) and self._clock_s() - self._last_send_s < self._interval_s:
            self.deferred += 1
            return
        started = time.perf_counter()
        rasterise_rings((self._height, self._width), uv_px, theta_rad, radius_px, out=self._image)
        self.raster_s += time.perf_counter() - started
        self._send()

    def show_image(self, mask: np.ndarray) -> None:
        mask = np.asarray(mask)
        if mask.shape != (self._height, self._width):
            raise ValueError(f"a DMD image must be {self._height} x {self._width} (rows x columns), "
                             f"got {mask.shape}")
        np.multiply(mask.astype(bool), 255, out=self._image, casting="unsafe")
        self._send()

    def timing(self) -> dict[str, Any]:
        """What timing.json reports: sends, deferred pattern sets, mean costs (ms)."""
        return {"rate_limit_hz": round(1.0 / self._interval_s, 3), "sends": self.sends,
                "deferred_pattern_sets": self.deferred,
                "mean_send_ms": round(1e3 * self.send_s / self.sends, 4) if self.sends else None,
                "mean_raster_ms": round(1e3 * self.raster_s / max(self.sends, 1), 4)}


class MMStateFilter(CalibrationFilter):
    """The calibration filter on a state device (a filter wheel or slider), by state label."""

    def __init__(self, core: Any, label: str, in_state: str, out_state: str) -> None:
        self._core = core
        self._label = label
        self._states = {True: in_state, False: out_state}
        known = set(_call(f"calibration filter {label!r}", core.getStateLabels, label))
        for state in (in_state, out_state):
            if state not in known:
                raise DeviceError(f"calibration filter {label!r} has no state {state!r}; it has: "
                                  f"{', '.join(sorted(known))}")

    def set_in(self, inserted: bool) -> None:
        _call(f"calibration filter {self._label!r}", self._core.setStateLabel, self._label,
              self._states[bool(inserted)])
        _call(f"calibration filter {self._label!r}", self._core.waitForDevice, self._label)

    def is_in(self) -> bool:
        return _call(f"calibration filter {self._label!r}", self._core.getStateLabel,
                     self._label) == self._states[True]


class MMShutterFilter(CalibrationFilter):
    """The calibration filter on a shutter device: in when open."""

    def __init__(self, core: Any, label: str) -> None:
        self._core = core
        self._label = label

    def set_in(self, inserted: bool) -> None:
        _call(f"calibration filter {self._label!r}", self._core.setShutterOpen, self._label,
              bool(inserted))

    def is_in(self) -> bool:
        return bool(_call(f"calibration filter {self._label!r}", self._core.getShutterOpen, self._label))
