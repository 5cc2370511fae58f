"""The loop with vision: it knows the device only through frames and odometry, and still works."""

from __future__ import annotations

import gc

import numpy as np

from scenarios import load_scenario
from twin.run import assemble, run_scenario


def test_vision_runs_without_the_ground_truth_sensor():
    scenario = load_scenario("paper-on-device").model_copy(update={"perception": "vision"})
    scheduler, rig, controller, _, _ = assemble(scenario, 1)
    assert rig is not None
    assert controller.devices.pose_sensor is None and controller.devices.camera is rig.camera
    scheduler.run(5.0)
    # The survey stitched M from frames: it holds the device's edge band, as the truth does.
    m = controller.state.map.obstacles
    edge = rig.device.obstacles.copy()
    edge[30:-30, 30:-30] = False  # the outer band only
    rows, cols = np.nonzero(edge)
    device_um = (np.column_stack([cols, rows]) + 0.5) * rig.device.resolution_um
    # the map has the camera's axes, the same as the device's here (no camera rotation)
    index = np.floor(device_um / controller.state.map.resolution_um).astype(int)
    inside = (index[:, 0] < m.shape[1]) & (index[:, 1] < m.shape[0])
    assert inside.mean() > 0.95
    found_edge = m[index[inside, 1], index[inside, 0]].mean()
    assert found_edge > 0.2  # the Laplacian marks the band's borders
    assert len(controller.state.oem_xy) == scenario.oems.count
    del scheduler, rig, controller
    gc.collect()


def test_paper_on_device_with_vision_tracks_its_oems():
    scenario = load_scenario("paper-on-device").model_copy(update={"perception": "vision"})
    record = run_scenario(scenario, 2, time_limit_s=60.0)
    gc.collect()
    vision = record["vision"]
    assert vision["cycles"] >= 400  # 8 Hz for most of a minute
    assert vision["tracking_accuracy"] >= 90.0
    assert vision["recall"] >= 98.0 and vision["precision"] >= 98.0
    assert vision["median_position_error_px"] <= 2.0
    assert record["metrics"]["tracking_accuracy"] == vision["tracking_accuracy"]
    assert any(event > 0 for event in [oem["collected"] for oem in record["oems"]])
    assert np.isfinite(record["metrics"]["speed_of_oems_mm_s"])


def test_glare_around_a_lost_oem_makes_it_non_observable():
    from hardware.interfaces import Frame
    from twin.calibration import LoopCalibration
    from twin.perception.pipeline import Observation, VisionPerception

    scenario = load_scenario("paper-on-device")
    calibration = LoopCalibration.nominal(scenario)

    class _Camera:  # only what VisionPerception asks of a camera here
        def get_bit_depth(self) -> int:
            return 16

    vision = VisionPerception(scenario, calibration, _Camera(), (0.0, 0.0, 3300.0, 2300.0))
    image = np.full((2048, 2048), 30000, np.uint16)
    image[900:1100, 900:1100] = 65535  # a saturated patch at the frame's centre
    axis = np.array([1650.0, 1150.0])
    observation = Observation(Frame(image, 0.0, 10.0), axis, [], np.zeros((0, 2)), np.zeros(0),
                              np.zeros((0, 8)), np.zeros((512, 512), np.uint8))
    centre = calibration.pixels_to_map_um(np.array([[1000.0, 1000.0]]), axis)[0]
    assert vision.overexposed_share(observation, centre) > 0.5
    assert vision.overexposed_share(observation, centre + [800.0, 0.0]) == 0.0


def test_an_oem_lost_behind_debris_is_found_again_instead_of_failed(tmp_path):
    """From 31 s to 43 s debris lies against OEM 0's rim (an injected fault): the detector's
    blob for it merges with the debris. When the stage comes to serve it (36.6 s), the paper's
    loop decides that it left the field (the rig's truth refutes it); with vision.redetect the
    loop finds it by its template around its last pose in every frame, and it goes on."""
    import json
    import subprocess
    import sys

    from tests.conftest import scenario_file

    scenario = scenario_file(tmp_path, "smoke", '\n[[faults]]\nkind = "debris_on_oem"\noem = 0\n'
                             "at_s = 31.0\nduration_s = 12.0\n")
    runs = {}
    for redetect in ("false", "true"):
        out = tmp_path / redetect
        result = subprocess.run(
            [sys.executable, "-m", "twin.cli", "run", str(scenario), "--perception", "vision",
             "--calibration", "truth", "--time-limit-s", "48", "--set",
             f"vision.redetect={redetect}", "--out", str(out), "--quiet"],
            capture_output=True, text=True, timeout=600, check=False)
        assert result.returncode == 0, result.stderr
        events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
        rows = np.loadtxt(out / "trajectories.csv", delimiter=",", skiprows=1)
        runs[redetect] = (json.loads((out / "result.json").read_text()), events, rows)
    record, events, _ = runs["false"]
    lost = [e for e in events if e["event"] == "failure" and e["oem"] == 0]
    assert [(e["cause"], e["t_s"] < 48) for e in lost] == [("oem_out_of_fov", True)]
    assert record["metrics"]["out_of_fov_confirmed"] == {"confirmed": 0, "decided": 1}
    record, events, rows = runs["true"]
    assert not [e for e in events if e["event"] == "failure" and e["t_s"] < 48]
    found = [e["t_s"] for e in events if e["event"] == "redetected"]
    assert len(found) > 20 and all(31 <= t < 43 for t in found)
    assert {e["oem"] for e in events if e["event"] == "redetected"} == {0}
    assert record["metrics"]["tracking_accuracy"] == 100.0
    oem0 = rows[rows[:, 1] == 0]
    then, last = oem0[oem0[:, 0] == 43.0][0], oem0[-1]
    assert last[0] >= 46 and np.hypot(*(last[2:4] - then[2:4])) > 100  # debris gone, it goes on


def test_an_oem_found_again_is_not_stitched_into_the_map_as_an_obstacle(tmp_path):
    """While debris lies against OEM 0's rim (the fault above) the detector misses it and
    vision.redetect finds it; its own dark body in the frame is no obstacle in M either (had
    it been stitched in, every path from where it stands would start inside an obstacle)."""
    from scenarios import load_scenario
    from tests.conftest import scenario_file
    from twin.grid import with_overrides
    from twin.run import assemble

    path = scenario_file(tmp_path, "smoke", '\n[[faults]]\nkind = "debris_on_oem"\noem = 0\n'
                         "at_s = 31.0\nduration_s = 12.0\n",
                         perception='"vision"', calibration='"truth"')
    scenario = with_overrides(load_scenario(path), {"vision.redetect": True})
    scheduler, _rig, controller, _, _ = assemble(scenario, 0)
    scheduler.run(40.0)
    state = controller.state
    assert [e for e in state.events.rows if e["event"] == "redetected" and e["t_s"] >= 39.5], \
        "OEM 0 is not being found again at 40 s: the test no longer tests what it says"
    stitcher = controller.vision.stitcher
    rows, cols = stitcher.obstacles.shape
    yy, xx = np.mgrid[0:rows, 0:cols]
    centre = (state.oem_xy[0] - stitcher.origin_um) / stitcher.resolution_um - 0.5
    body = np.hypot(xx - centre[0], yy - centre[1]) <= state.oem_radius_um / stitcher.resolution_um
    assert not stitcher.obstacles[body].any()
