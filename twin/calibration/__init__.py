"""Calibration (III-C): what the loop uses (``loop``), how it is measured on any rig (``camera``,
``stage``, ``projector``, ``procedure``), stored (``file``), run on the simulated rig
(``simulated``) and scored against the rig's truth (``accuracy``)."""

from twin.calibration.loop import LoopCalibration

__all__ = ["LoopCalibration"]
