"""Calibration (III-C) of rigs with randomised true parameters, against their truth."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.conformance import check_devices
from hardware.simulated import SimulatedRig
from scenarios import load_scenario
from scenarios.rig import ProjectorGeometry, RigParameters, has_ranges
from tests.conftest import DEP_PAIR_SEED, MEASURED_RIG_SEED
from twin.calibration.accuracy import calibration_errors
from twin.calibration.camera import CalibrationError, calibrate_camera
from twin.calibration.file import CalibrationFileError, read_calibration, to_loop_calibration
from twin.calibration.projector import ProjectorMapping

# Neither was looked at while the calibration's accuracy was built (seed 5 was, later, for
# its bits at other thread counts).
SEEDS = (MEASURED_RIG_SEED, DEP_PAIR_SEED)


@pytest.fixture(scope="module")
def calibrated(measured_rig, dep_pair) -> dict[int, tuple[dict, dict]]:
    """(calibration, rig truth) of paper-on-device's rig of each seed, as the suite's measured
    rig (``oemtwin calibrate``) and the DEP pair's first run (``oemtwin run``) wrote them."""
    result, path = measured_rig
    assert result.returncode == 0, result.stderr

    def written(folder: Path, name: str) -> tuple[dict, dict]:
        return json.loads((folder / name).read_text()), \
            json.loads((folder / "rig_truth.json").read_text())

    return {MEASURED_RIG_SEED: written(path.parent, path.name),
            DEP_PAIR_SEED: written(dep_pair[0], "calibration.json")}


def test_paper_on_device_draws_each_rig_from_its_ranges():
    scenario = load_scenario("paper-on-device")
    assert has_ranges(scenario)
    rigs = [RigParameters.draw(scenario, seed) for seed in range(20)]
    assert all(1.5 <= r.pixel_size_um <= 1.8 for r in rigs)
    assert all(abs(r.stage_to_camera[1]) <= np.radians(5) for r in rigs)
    assert all(0.98 <= r.stage_scale <= 1.02 for r in rigs)
    assert len({r.pixel_size_um for r in rigs}) == 20
    assert RigParameters.draw(scenario, 3) == RigParameters.draw(scenario, 3)
    # a range given to one field leaves the other fields' draws as they were
    wider = scenario.model_copy(update={"optics": scenario.optics.model_copy(
        update={"projector_shear": (-0.02, 0.02)})})
    a, b = RigParameters.draw(scenario, 3), RigParameters.draw(wider, 3)
    assert a.pixel_size_um == b.pixel_size_um and a.stage_scale == b.stage_scale
    assert a.projector.shear != b.projector.shear


def test_ranges_in_a_scenario_file_are_validated(tmp_path):
    from scenarios import ScenarioError
    from scenarios.loader import BUILTIN_DIR

    source = (BUILTIN_DIR / "smoke.toml").read_text()
    path = tmp_path / "reversed.toml"
    path.write_text(source + "\n[optics]\npixel_size_um = [1.8, 1.5]\n")
    with pytest.raises(ScenarioError, match="pixel_size_um: low 1.8 is above high 1.5"):
        load_scenario(path)
    path.write_text(source + "\n[optics]\npixel_size_um = [1.5, 1.8]\ndistortion_k1 = [-0.03, 0.0]\n")
    assert has_ranges(load_scenario(path))
    assert not has_ranges(load_scenario("smoke"))


def test_measured_calibrations_meet_the_issue_bounds(calibrated):
    for seed, (content, truth) in calibrated.items():
        errors = calibration_errors(to_loop_calibration(content), to_loop_calibration(truth))
        assert abs(errors["pixel_size_error_pct"]) <= 0.2, seed
        assert content["quality"]["reprojection_rms_px"] <= 0.2, seed
        assert errors["undistortion_rms_px"] <= 0.2, seed
        assert abs(errors["stage_theta_error_deg"]) <= 0.05, seed
        assert abs(errors["stage_scale_error_pct"]) <= 0.1, seed
        assert errors["projector_rms_px"] <= 0.5, seed
        assert content["quality"]["projector_spots"] >= 100


def test_the_nominal_calibration_is_not_the_truth_of_a_drawn_rig(calibrated):
    # The scenario's centres are what an uncalibrated loop assumes: far from a drawn rig.
    from twin.calibration import LoopCalibration

    scenario = load_scenario("paper-on-device")
    _content, truth = calibrated[SEEDS[0]]
    errors = calibration_errors(LoopCalibration.nominal(scenario), to_loop_calibration(truth))
    assert abs(errors["pixel_size_error_pct"]) > 0.2 or abs(errors["stage_theta_error_deg"]) > 0.05
    assert errors["projector_rms_px"] > 1.0


def test_calibration_files_round_trip_and_bad_ones_fail_with_one_line(tmp_path, calibrated):
    content, _truth = calibrated[SEEDS[0]]
    good = tmp_path / "calibration.json"
    good.write_text(json.dumps(content))
    _data, loop = read_calibration(good)
    assert loop.kind == "measured" and loop.pixel_size_um == content["pixel_size_um"]
    cases = {
        "missing.json": None,
        "text.json": "not json",
        "other.json": json.dumps({"schema": "something/1"}),
        "short.json": json.dumps({**content, "dist_coeffs": [0.0, 1.0]}),
        "matrix.json": json.dumps({**content, "camera_matrix": [[1, 0], [0, 1]]}),
        "negative.json": json.dumps({**content, "pixel_size_um": -1.0}),
        "spots.json": json.dumps({**content, "projector": {**content["projector"],
                                                          "dmd_px": content["projector"]["dmd_px"][:5],
                                                          "camera_px": content["projector"]["camera_px"][:5]}}),
    }
    for name, text in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(CalibrationFileError) as error:
            read_calibration(path)
        assert "\n" not in str(error.value) and name in str(error.value)


def test_a_frame_without_the_target_or_with_few_dots_is_refused():
    scenario = load_scenario("smoke")
    rig = SimulatedRig(scenario, 0, clock_s=lambda: 0.0)
    with pytest.raises(CalibrationError, match="dot"):
        calibrate_camera(rig.camera.snap().image, 125.0, 62.5, 1.62)  # the device, no target
    rig.place_sample("target")
    image = rig.camera.snap().image
    few = np.full_like(image, int(np.median(image)))
    few[900:1100, 900:1100] = image[900:1100, 900:1100]  # a handful of dots only
    with pytest.raises(CalibrationError, match="too few dots"):
        calibrate_camera(few, 125.0, 62.5, 1.62)


def test_the_simulated_rig_with_its_filter_passes_conformance():
    scenario = load_scenario("paper-on-device")
    now = [0.0]
    rig = SimulatedRig(scenario, 0, clock_s=lambda: now[0])

    def wait(seconds: float) -> None:
        now[0] += seconds

    assert check_devices(rig.camera, rig.stage, rig.projector, rig.field, wait,
                         light_filter=rig.calibration_filter) == []
    rig.field.set_output(True)
    mask = np.zeros((1080, 1920), bool)
    mask[500:510, 900:910] = True
    with pytest.raises(ValueError, match="field"):
        rig.projector.show_image(mask)  # the twin has no DEP model of arbitrary images


def test_projected_light_is_seen_only_with_the_filter_in():
    scenario = load_scenario("smoke")
    rig = SimulatedRig(scenario, 0, clock_s=lambda: 0.0)
    rig.field.set_output(False)
    dark = rig.camera.snap().image.astype(np.float64)
    mask = np.zeros((1080, 1920), bool)
    mask[537:543, 957:963] = True  # a 6 x 6 group at the DMD's centre
    rig.projector.show_image(mask)
    out = rig.camera.snap().image.astype(np.float64)
    rig.calibration_filter.set_in(True)
    lit = rig.camera.snap().image.astype(np.float64)
    light = cv2.GaussianBlur(lit - dark, (0, 0), 1.0)
    assert np.abs(cv2.GaussianBlur(out - dark, (0, 0), 1.0)).max() < light.max() / 4
    v, u = np.unravel_index(np.argmax(light), light.shape)
    truth = rig.calibration_truth()
    expected = rig.optics.camera.distort_px(
        to_loop_calibration(truth).projector.dmd_to_camera_px(np.array([[959.5, 539.5]])))[0]
    assert np.hypot(u - expected[0], v - expected[1]) <= 1.5


@settings(max_examples=25, deadline=None)
@given(rotation=st.floats(-0.06, 0.06), offset=st.tuples(st.floats(-60, 60), st.floats(-60, 60)),
       scale=st.tuples(st.floats(0.97, 1.03), st.floats(0.97, 1.03)), shear=st.floats(-0.015, 0.015),
       k1=st.floats(-0.03, 0.03), pixel_um=st.floats(1.4, 1.9))
def test_the_projector_mapping_recovers_an_affine_distorted_projection(rotation, offset, scale, shear,
                                                                        k1, pixel_um):
    g = ProjectorGeometry((1920, 1080), (3000.0, 1700.0), rotation, offset, scale, shear, k1)
    grid = np.stack(np.meshgrid(np.linspace(3, 1916, 17), np.linspace(3, 1076, 10)), -1).reshape(-1, 2)
    camera = g.dmd_to_camera_um(grid) / pixel_um + 1023.5
    mapping = ProjectorMapping.fit((1920, 1080), grid, camera)
    probe = np.random.default_rng(0).uniform([0, 0], [1919, 1079], (200, 2))
    truth_px = g.dmd_to_camera_um(probe) / pixel_um + 1023.5
    assert np.abs(mapping.dmd_to_camera_px(probe) - truth_px).max() < 1e-6
    assert np.abs(mapping.camera_px_to_dmd(truth_px) - probe).max() < 0.05  # DMD px


def test_truth_perception_refuses_a_camera_turned_against_the_device():
    from scenarios import ScenarioError
    from twin.run import assemble

    base = load_scenario("smoke")
    turned = base.model_copy(update={"optics": base.optics.model_copy(
        update={"camera_rotation_rad": 0.02})})
    with pytest.raises(ScenarioError, match="camera_rotation_rad"):
        assemble(turned, 0)


def test_the_truth_calibration_is_the_rig_truth_and_is_recorded(tmp_path):
    from twin.run import run_scenario

    scenario = load_scenario("paper-on-device").model_copy(update={"calibration": "truth"})
    record = run_scenario(scenario, 5, tmp_path / "run", time_limit_s=1.0)
    assert record["calibration"]["source"] == "truth"
    assert all(abs(v) < 1e-6 for v in record["calibration"]["errors"].values())
    truth = json.loads((tmp_path / "run" / "rig_truth.json").read_text())
    assert truth["measured_on"]["seed"] == 5 and not (tmp_path / "run" / "calibration.json").exists()
