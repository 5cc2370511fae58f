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
    checked_patterns,
)

_FRAMES_IN_FLIGHT = 2  # frames that may have begun before the scene moved, not yet arrived
_POLL_S = 0.002


def _number(frame: tuple[Any, Any]) -> int:
    """The sequence number of a popped (image, metadata) frame (-1 without one)."""
    return int(frame[1].get("ImageNumber", -1))


def _call(what: str, action: Callable[..., Any], *args: Any) -> Any:
    """``action(*args)`` with Micro-Manager's errors as a DeviceError naming ``what``."""
    try:
        return action(*args)
    except RuntimeError as exc:
        lines = str(exc).strip().splitlines() or [type(exc).__name__]
        raise DeviceError(f"{what}: {lines[0]}") from None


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
    """Frames of a continuous sequence acquisition: ``snap`` gives the newest frame that it
    has not given before, waiting for one at most ``timeout_s``. After ``scene_moved()`` (the
    stage came to rest, the projector or a filter changed) it waits for the third frame to
    arrive after the change: the first two may have begun before it (one exposed while the
    one before it is read out, as sCMOS cameras overlap them). Frames are counted from the
    first arrival, not from the newest frame at hand when the scene moved: the circular
    buffer drops frames that nobody takes (Micro-Manager's when it fills; pymmcore-plus's
    Python buffer drops them all when its write position wraps), so the newest frame at hand
    may be seconds old while one begun before the change is still to come."""

    def __init__(self, core: Any, label: str, clock_s: Callable[[], float], timeout_s: float) -> None:
        self._core = core
        self._label = label
        self._clock_s = clock_s
        self._timeout_s = timeout_s
        self._last_number = -1  # the frame that snap gave last
        self._moved_number = -2  # the frame before the first to arrive after the scene moved
        self._moved_pending = False  # the scene moved and no frame has arrived since
        self._newest: tuple[np.ndarray, Any] | None = None  # the newest frame popped
        self._running = False
        self._start_s = 0.0
        self._lock = threading.Lock()
        _call(f"camera {label!r}", core.setCameraDevice, label)

    def _ensure_running(self) -> None:
        if not self._core.isSequenceRunning(self._label):
            if self._running:
                raise DeviceError(f"camera {self._label!r}: the sequence acquisition stopped")
            self._start_s = self._clock_s()
            _call(f"camera {self._label!r}", self._core.startContinuousSequenceAcquisition, 0.0)
            self._running = True

    def snap(self) -> Frame:
        with self._lock:
            self._ensure_running()
            deadline = time.monotonic() + self._timeout_s
            while True:
                self._drain()
                wanted = max(self._last_number + 1, self._moved_number + _FRAMES_IN_FLIGHT + 1)
                if (not self._moved_pending and self._newest is not None
                        and _number(self._newest) >= wanted):
                    image, metadata = self._newest
                    number = _number(self._newest)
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

    def _drain(self) -> None:
        """Pop every frame that has arrived, keeping the newest: each frame is copied once,
        and polling an empty buffer copies nothing."""
        while self._core.getRemainingImageCount() > 0:
            self._newest = _call(f"camera {self._label!r}", self._core.popNextImageAndMD)
            if self._moved_pending:  # the first frame since the scene moved: it may be stale
                self._moved_number = _number(self._newest) - 1
                self._moved_pending = False

    def scene_moved(self) -> None:
        """The scene has just changed at once (a stage move ended): frames begun before are stale."""
        with self._lock:
            self._drain()  # every frame at hand arrived before the change
            self._moved_pending = True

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
        self._moving = False
        self.on_rest: Callable[[], None] = lambda: None  # called once as each move ends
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
        self._moving = True
        _call(f"stage {self._label!r}", self._core.setXYPosition, self._label, float(x_um), float(y_um))
        return float(np.hypot(*(np.array([x_um, y_um]) - here))) / self._speed_um_s + self._settle_s

    def is_busy(self) -> bool:
        busy = bool(_call(f"stage {self._label!r}", self._core.deviceBusy, self._label))
        if not busy and self._moving:
            self._moving = False
            self.on_rest()
        return busy

    def get_limits_um(self) -> tuple[float, float, float, float]:
        return self._box


class MMSLMProjector(Projector):
    """The DMD as a Micro-Manager SLM: ring patterns rasterised into its image
    (:mod:`hardware.dmd_raster`) and sent by a thread of its own at most ``rate_hz`` times a
    second, the newest patterns each time: the control loop never waits for the device.
    A blank goes out at once; a whole image (calibration) is sent before ``show_image``
    returns. A send that failed, or that has not finished ``timeout_s`` after it was due,
    raises at the next call."""

    def __init__(self, core: Any, label: str, rate_hz: float, clock_s: Callable[[], float],
                 timeout_s: float = 1.0) -> None:
        self._core = core
        self._label = label
        self._interval_s = 1.0 / rate_hz
        self._timeout_s = timeout_s
        self._width = int(_call(f"projector {label!r}", core.getSLMWidth, label))
        self._height = int(_call(f"projector {label!r}", core.getSLMHeight, label))
        self._image = np.zeros((self._height, self._width), np.uint8)
        self._device_lock = threading.Lock()  # one send at a time
        self._wake = threading.Condition()
        self._request: tuple[np.ndarray, np.ndarray, float] | None = None  # newest unsent
        self._requested_at = 0.0  # time.monotonic() of the oldest unsent request
        self._shown_blank = False
        self._error: DeviceError | None = None
        self._stop = False
        self._last_send = -np.inf
        self.sends = 0
        self.superseded = 0
        self.raster_s = 0.0
        self.send_s = 0.0
        self.on_image: Callable[[], None] = lambda: None  # called as each whole image shows
        self._thread = threading.Thread(target=self._send_loop, name=f"oemtwin-slm-{label}", daemon=True)
        self._thread.start()

    def get_resolution_px(self) -> tuple[int, int]:
        return self._width, self._height

    def _send(self) -> None:
        started = time.perf_counter()
        _call(f"projector {self._label!r}", self._core.setSLMImage, self._label, self._image)
        _call(f"projector {self._label!r}", self._core.displaySLMImage, self._label)
        self.send_s += time.perf_counter() - started
        self.sends += 1
        self._last_send = time.monotonic()

    def _send_loop(self) -> None:
        while True:
            with self._wake:
                while self._request is None and not self._stop:
                    self._wake.wait()
                if self._stop:
                    return
                blank = self._request is not None and len(self._request[0]) == 0
            if not blank:  # the device's rate; newer patterns replace the waiting ones
                time.sleep(max(0.0, self._last_send + self._interval_s - time.monotonic()))
            with self._wake:
                request, self._request = self._request, None
            if request is None:
                continue
            uv, theta, radius = request
            try:
                with self._device_lock:
                    started = time.perf_counter()
                    rasterise_rings((self._height, self._width), uv, theta, radius, out=self._image)
                    self.raster_s += time.perf_counter() - started
                    self._send()
            except Exception as exc:  # noqa: BLE001 - any failure of a send is the device's fault
                self._error = exc if isinstance(exc, DeviceError) else DeviceError(
                    f"projector {self._label!r}: a send failed: {type(exc).__name__}: {exc}")
                return

    def _raise_pending(self) -> None:
        if self._error is not None:
            raise self._error
        if self._request is not None and time.monotonic() - self._requested_at > \
                self._interval_s + self._timeout_s:
            raise DeviceTimeout(f"projector {self._label!r}: an SLM image is {self._timeout_s} s late")

    def show_patterns_px(self, uv_px: np.ndarray, theta_rad: np.ndarray, radius_px: float) -> None:
        uv_px, theta_rad = checked_patterns(uv_px, theta_rad, radius_px)
        with self._wake:
            self._raise_pending()
            blank = len(uv_px) == 0
            if blank and self._shown_blank and self._request is None:
                return  # the DMD is dark already
            self._shown_blank = blank
            if self._request is None:
                self._requested_at = time.monotonic()
            else:
                self.superseded += 1
            self._request = (uv_px.copy(), theta_rad.copy(), float(radius_px))
            self._wake.notify()

    def show_image(self, mask: np.ndarray) -> None:
        mask = np.asarray(mask)
        if mask.shape != (self._height, self._width):
            raise ValueError(f"a DMD image must be {self._height} x {self._width} (rows x columns), "
                             f"got {mask.shape}")
        with self._wake:
            self._raise_pending()
            self._request = None
            self._shown_blank = not mask.any()
        with self._device_lock:
            np.multiply(mask.astype(bool), 255, out=self._image, casting="unsafe")
            self._send()
        self.on_image()

    def close(self) -> None:
        """The sender stopped, the DMD dark."""
        with self._wake:
            self._stop = True
            self._wake.notify()
        self._thread.join(timeout=self._timeout_s)
        with self._device_lock:
            self._image.fill(0)
            self._send()

    def timing(self) -> dict[str, Any]:
        """What timing.json reports: sends, superseded pattern sets, mean costs (ms)."""
        return {"rate_limit_hz": round(1.0 / self._interval_s, 3), "sends": self.sends,
                "superseded_pattern_sets": self.superseded,
                "mean_send_ms": round(1e3 * self.send_s / self.sends, 4) if self.sends else None,
                "mean_raster_ms": round(1e3 * self.raster_s / max(self.sends, 1), 4)}


class MMStateFilter(CalibrationFilter):
    """The calibration filter on a state device (a filter wheel or slider), by state label."""

    def __init__(self, core: Any, label: str, in_state: str, out_state: str) -> None:
        self.on_move: Callable[[], None] = lambda: None  # called as each move ends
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
        self.on_move()

    def is_in(self) -> bool:
        return _call(f"calibration filter {self._label!r}", self._core.getStateLabel,
                     self._label) == self._states[True]


class MMShutterFilter(CalibrationFilter):
    """The calibration filter on a shutter device: in when open."""

    def __init__(self, core: Any, label: str) -> None:
        self.on_move: Callable[[], None] = lambda: None  # called as each move ends
        self._core = core
        self._label = label

    def set_in(self, inserted: bool) -> None:
        _call(f"calibration filter {self._label!r}", self._core.setShutterOpen, self._label,
              bool(inserted))
        _call(f"calibration filter {self._label!r}", self._core.waitForDevice, self._label)
        self.on_move()

    def is_in(self) -> bool:
        return bool(_call(f"calibration filter {self._label!r}", self._core.getShutterOpen, self._label))
