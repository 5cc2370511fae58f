"""Calibration (III-C): what the loop assumes (``loop``) and how it is measured (``stage``)."""

from twin.calibration.loop import LoopCalibration

__all__ = ["LoopCalibration"]
