"""A Python Micro-Manager SLM that holds the last image it was sent (``python_slm`` in a
rig file): for a configuration without a DMD, such as Micro-Manager's demo, so that the
loop's patterns still go through Micro-Manager, and stop there."""

from __future__ import annotations

from typing import Any

import numpy as np
from pymmcore_plus.experimental.unicore import SLMDevice


class MemorySLM(SLMDevice):
    def __init__(self, width_px: int, height_px: int) -> None:
        super().__init__()
        self._shown = np.zeros((height_px, width_px), np.uint8)
        self._loaded = self._shown.copy()
        self._exposure_ms = 0.0
        self.displays = 0

    def shape(self) -> tuple[int, int]:
        return self._shown.shape  # (rows, columns), whatever the base class's docstring says

    def dtype(self) -> Any:
        return np.uint8

    def set_image(self, pixels: np.ndarray) -> None:
        self._loaded[:] = pixels

    def get_image(self) -> np.ndarray:
        return self._shown.copy()

    def display_image(self) -> None:
        self._shown[:] = self._loaded
        self.displays += 1

    def set_exposure(self, interval_ms: float) -> None:
        self._exposure_ms = float(interval_ms)

    def get_exposure(self) -> float:
        return self._exposure_ms
