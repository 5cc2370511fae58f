"""Failure causes that the physics produces, decided by the loop and checked against the truth."""

from __future__ import annotations

import gc

from scenarios import load_scenario
from twin.run import run_scenario


def test_untrapped_oems_that_drift_out_of_a_small_field_fail_as_out_of_fov():
    base = load_scenario("paper-on-device")
    # A camera field half as wide as the device's and a strong drift: OEMs waiting outside
    # the projector field drift out of the camera's view. The loop is given the rig's true
    # calibration: this is about the physics and the loop's rule, not calibration errors.
    scenario = base.model_copy(update={
        "optics": base.optics.model_copy(update={
            "sensor_width_px": 1024, "sensor_height_px": 1024,
            "projector_field_width_um": 1500.0, "projector_field_height_um": 1000.0}),
        "dep": base.dep.model_copy(update={"drift_speed_um_s": 30.0}),
        "calibration": "truth",
    })
    lost_anywhere = 0
    # Which OEMs are lost, and when, depends on the run: seeds 1 and 2 lose three OEMs in
    # their first 70 s (seed 0 none in 200 s).
    for seed in (1, 2):
        record = run_scenario(scenario, seed, time_limit_s=70.0)
        gc.collect()
        lost = [oem for oem in record["oems"] if oem["failure_cause"] == "oem_out_of_fov"]
        lost_anywhere += len(lost)
        for oem in lost:
            assert oem["truth_at_failure"]["in_camera"] is False  # the loop's decision was right
        assert record["metrics"]["out_of_fov_confirmed"] == {"decided": len(lost),
                                                            "confirmed": len(lost)}
    assert lost_anywhere, "no OEM drifted out of view"
