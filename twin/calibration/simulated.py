"""Calibrating the simulated rig of a scenario and seed, as ``oemtwin calibrate`` does.

The calibration runs on its own copy of the run's rig (same scenario, same
seed, so the same true parameters and the same device) on a clock of its own,
before the experiment: the experiment's world is not touched by it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from hardware.simulated import SimulatedRig
from scenarios import Scenario, scenario_sha256
from twin.calibration.procedure import RigDevices, calibrate_rig


class _ManualClock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s

    def wait_s(self, seconds: float) -> None:
        self.now_s += seconds


def calibrate_simulated(scenario: Scenario, seed: int,
                        progress: Callable[[str], None] = lambda _message: None
                        ) -> tuple[dict[str, Any], dict[str, Any]]:
    """(calibration file content, the rig's truth under the same names)."""
    clock = _ManualClock()
    rig = SimulatedRig(scenario, seed, clock_s=clock)
    devices = RigDevices(rig.camera, rig.stage, rig.projector, rig.field, rig.calibration_filter)
    content = calibrate_rig(devices, scenario, rig.place_sample, clock.wait_s, progress)
    provenance = rig_identity(scenario, seed, rig)
    content["measured_on"] = provenance
    truth = rig.calibration_truth()
    truth["measured_on"] = provenance
    return content, truth


def rig_identity(scenario: Scenario, seed: int, rig: SimulatedRig) -> dict[str, Any]:
    """Which simulated rig a calibration describes."""
    return {"rig": "simulated", "scenario": scenario.name, "scenario_sha256": scenario_sha256(scenario),
            "seed": seed, "rig_parameters_sha256": rig.parameters_sha256()}
