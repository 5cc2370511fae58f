"""Device interfaces that the control framework talks to, simulated or real.

Units are in the method names. Every backend must pass
:func:`hardware.conformance.check_devices`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class DeviceError(RuntimeError):
    """A device failed a call (a backend's error, named for its device)."""


class DeviceTimeout(DeviceError):
    """A device did not answer a call in time."""


@dataclass(frozen=True)
class Frame:
    """One camera image: ``image`` is (height, width) uint16, read out at ``timestamp_s``."""

    image: np.ndarray
    timestamp_s: float
    exposure_ms: float


class Camera(ABC):
    """A monochrome scientific camera."""

    @abstractmethod
    def snap(self) -> Frame:
        """Expose and read out one frame now."""

    @abstractmethod
    def get_shape_px(self) -> tuple[int, int]:
        """(height, width) of a frame."""

    @abstractmethod
    def get_bit_depth(self) -> int: ...

    @abstractmethod
    def get_exposure_ms(self) -> float: ...

    @abstractmethod
    def set_exposure_ms(self, exposure_ms: float) -> None: ...


class XYStage(ABC):
    """A motorised XY sample stage; positions are its own odometry (um)."""

    @abstractmethod
    def get_position_um(self) -> tuple[float, float]: ...

    @abstractmethod
    def set_position_um(self, x_um: float, y_um: float) -> float:
        """Start an absolute move; returns the expected move duration (s), settling included."""

    def set_relative_position_um(self, dx_um: float, dy_um: float) -> float:
        x, y = self.get_position_um()
        return self.set_position_um(x + dx_um, y + dy_um)

    @abstractmethod
    def is_busy(self) -> bool: ...

    @abstractmethod
    def get_limits_um(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of reachable positions."""


class Projector(ABC):
    """A DMD light projector; light patterns are drawn in DMD pixels."""

    @abstractmethod
    def get_resolution_px(self) -> tuple[int, int]:
        """(width, height) of the DMD."""

    @abstractmethod
    def show_patterns_px(self, uv_px: np.ndarray, theta_rad: np.ndarray, radius_px: float) -> None:
        """Show one ring pattern per row of ``uv_px`` (DMD pixels); an empty array shows nothing."""

    @abstractmethod
    def show_image(self, mask: np.ndarray) -> None:
        """Show a binary image of the whole DMD: bool (height, width), True lit (calibration,
        III-C3); it replaces any patterns until the next ``show_patterns_px``."""


def checked_patterns(uv_px: np.ndarray, theta_rad: np.ndarray, radius_px: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(uv, theta) as float arrays; raises ValueError for what ``show_patterns_px`` refuses."""
    uv_px = np.asarray(uv_px, float)
    theta_rad = np.asarray(theta_rad, float)
    if uv_px.ndim != 2 or uv_px.shape[1] != 2 or theta_rad.shape != (len(uv_px),):
        raise ValueError(f"patterns need uv (n, 2) and theta (n,), got {uv_px.shape} and "
                         f"{theta_rad.shape}")
    if not radius_px >= 0:
        raise ValueError(f"pattern radius must not be negative (got {radius_px} px)")
    return uv_px, theta_rad


@runtime_checkable
class PatternSequenceProjector(Protocol):
    """A projector that takes a run of pattern sets at once, each shown at its own time: the
    simulated rig in simulated time, where the loop batches its 500 Hz ticks."""

    def show_pattern_sequence_px(self, times_s: np.ndarray, counts: np.ndarray, uv_px: np.ndarray,
                                 theta_rad: np.ndarray, radius_px: float) -> None:
        """Pattern set k (``counts[k]`` consecutive rows of ``uv_px`` and ``theta_rad``) is
        shown at ``times_s[k]`` (s, the rig's clock, ascending), as ``show_patterns_px``
        would show it then."""


class CalibrationFilter(ABC):
    """The filter in the camera path: in, the camera sees the projected light (III-C3);
    out, as in operation, the projector's light is blocked."""

    @abstractmethod
    def set_in(self, inserted: bool) -> None: ...

    @abstractmethod
    def is_in(self) -> bool: ...


class FieldGenerator(ABC):
    """The function generator that drives the OET electrodes."""

    @abstractmethod
    def set_output(self, on: bool) -> None: ...

    @abstractmethod
    def get_output(self) -> bool: ...

    def emergency_off(self) -> None:
        """Output off by the most direct path the device has (the safety interlock's trip).

        The default is ``set_output(False)``; a backend overrides it where a hung command
        channel can be bypassed (for example a device clear before the off command).
        """
        self.set_output(False)

    @abstractmethod
    def set_frequency_hz(self, frequency_hz: float) -> None: ...

    @abstractmethod
    def set_amplitude_vpp(self, amplitude_vpp: float) -> None: ...


class PoseSensor(ABC):
    """Simulated-only ground truth: what a perfect detector would report (paper IV-A).

    Real rigs have no such device; the vision pipeline replaces it.
    """

    @abstractmethod
    def oem_poses_um(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(xy (n, 2) in device-map um, theta (n,), seen (n,) bool), indexed by OEM identity.

        Rows where ``seen`` is False hold no information (the OEM is not observable).
        """

    @abstractmethod
    def device_obstacles(self) -> tuple[np.ndarray, float]:
        """(bool obstacle raster, resolution um) of the static device map."""
