"""The simulated backends pass the device conformance checker, and the checker can fail."""

from __future__ import annotations

import numpy as np
import pytest

from hardware.conformance import check_devices, check_stage
from hardware.simulated import SimulatedRig
from scenarios import load_scenario


@pytest.mark.parametrize("scenario_name", ["smoke", "paper-on-device"])
def test_the_simulated_rig_passes_conformance(scenario_name):
    clock = [0.0]
    rig = SimulatedRig(load_scenario(scenario_name), 0, clock_s=lambda: clock[0])

    def wait_s(seconds: float) -> None:
        clock[0] += seconds

    assert check_devices(rig.camera, rig.stage, rig.projector, rig.field, wait_s) == []


def test_a_stage_that_ignores_its_limits_fails_conformance():
    clock = [0.0]
    rig = SimulatedRig(load_scenario("smoke"), 0, clock_s=lambda: clock[0])
    stage = rig.stage
    original = stage.set_position_um

    def unchecked(x_um: float, y_um: float) -> float:
        stage._limits = (-np.inf, -np.inf, np.inf, np.inf)
        try:
            return original(x_um, y_um)
        finally:
            stage._limits = (0.0, 0.0, 6000.0, 4000.0)

    stage.set_position_um = unchecked  # type: ignore[method-assign]

    def wait_s(seconds: float) -> None:
        clock[0] += seconds

    failures = check_stage(stage, wait_s)
    assert any("outside its limits is accepted" in f for f in failures)
