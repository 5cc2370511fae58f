"""The loop with vision: it knows the device only through frames and odometry, and still works."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from scenarios import load_scenario
from tests.conftest import MEASURED_RIG_SEED
from twin.run import assemble, run_scenario


@pytest.fixture(scope="module")
def vision_run(measured_rig):
    """paper-on-device seed 11 with vision: what the loop holds after 5 s (the survey), then the
    run's record at 60 s (one run, looked at on the way). The loop takes the suite's measured
    rig (`oemtwin calibrate`'s file) for the calibration that the run would measure first."""
    result, calibration = measured_rig
    assert result.returncode == 0, result.stderr
    scenario = load_scenario("paper-on-device").model_copy(
        update={"perception": "vision", "calibration": str(calibration)})
    parts = assemble(scenario, MEASURED_RIG_SEED)
    scheduler, rig, controller, _, _ = parts
    assert rig is not None
    scheduler.run(5.0)
    survey = {"pose_sensor": controller.devices.pose_sensor,
              "camera_is_the_rigs": controller.devices.camera is rig.camera,
              "map": controller.state.map.obstacles.copy(),
              "map_resolution_um": controller.state.map.resolution_um,
              "device_obstacles": rig.device.obstacles.copy(),
              "device_resolution_um": rig.device.resolution_um,
              "tracked": len(controller.state.oem_xy), "oems": scenario.oems.count}
    record = run_scenario(scenario, MEASURED_RIG_SEED, time_limit_s=60.0, assembled=parts)
    del parts, scheduler, rig, controller
    gc.collect()
    return survey, record


def test_vision_runs_without_the_ground_truth_sensor(vision_run):
    survey, _ = vision_run
    assert survey["pose_sensor"] is None and survey["camera_is_the_rigs"]
    # The survey stitched M from frames: it holds the device's edge band, as the truth does.
    m = survey["map"]
    edge = survey["device_obstacles"].copy()  # the fixture stays as it was
    edge[30:-30, 30:-30] = False  # the outer band only
    rows, cols = np.nonzero(edge)
    device_um = (np.column_stack([cols, rows]) + 0.5) * survey["device_resolution_um"]
    # the map has the camera's axes, the same as the device's here (no camera rotation)
    index = np.floor(device_um / survey["map_resolution_um"]).astype(int)
    inside = (index[:, 0] < m.shape[1]) & (index[:, 1] < m.shape[0])
    assert inside.mean() > 0.95
    found_edge = m[index[inside, 1], index[inside, 0]].mean()
    assert found_edge > 0.2  # the Laplacian marks the band's borders
    assert survey["tracked"] == survey["oems"]


def test_paper_on_device_with_vision_tracks_its_oems(vision_run):
    _, record = vision_run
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


@pytest.fixture(scope="module")
def debris_runs(tmp_path_factory):
    """smoke with vision, seed 0, to 48 s: from 31 s to 43 s debris lies against OEM 0's rim
    (an injected fault). Every frame analysed whole (``vision.whole_frame_every = 1``, the
    detector that the fault was seen against), for each vision.redetect: (result, events,
    trajectory rows) under False and True; with redetect also M around OEM 0 at 40 s, while
    it is being found again. Under "windowed": the default, one frame in eight whole, with
    redetect."""
    import json

    from tests.conftest import scenario_file
    from twin.grid import with_overrides

    base = tmp_path_factory.mktemp("debris")
    path = scenario_file(base, "smoke", '\n[[faults]]\nkind = "debris_on_oem"\noem = 0\n'
                         "at_s = 31.0\nduration_s = 12.0\n",
                         perception='"vision"', calibration='"truth"')
    runs, at_40_s = {}, {}
    for redetect in (False, True, "windowed"):
        scenario = with_overrides(load_scenario(path), {
            "vision.redetect": bool(redetect),
            "vision.whole_frame_every": 8 if redetect == "windowed" else 1})
        out = base / str(redetect)
        parts = assemble(scenario, 0)
        if redetect is True:
            scheduler, _rig, controller, _, _ = parts
            scheduler.run(40.0)
            state, stitcher = controller.state, controller.vision.stitcher
            at_40_s = {"redetected_lately": [e for e in state.events.rows if e["event"] == "redetected"
                                             and e["t_s"] >= 39.5],
                       "obstacles": stitcher.obstacles.copy(), "origin_um": stitcher.origin_um.copy(),
                       "resolution_um": stitcher.resolution_um, "oem_um": state.oem_xy[0].copy(),
                       "radius_um": state.oem_radius_um}
            del scheduler, _rig, controller, state, stitcher
        record = run_scenario(scenario, 0, out, time_limit_s=48.0, assembled=parts)
        del parts
        gc.collect()
        events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
        rows = np.loadtxt(out / "trajectories.csv", delimiter=",", skiprows=1)
        runs[redetect] = (record, events, rows)
    return runs, at_40_s


def test_an_oem_lost_behind_debris_is_found_again_instead_of_failed(debris_runs):
    """The detector's blob for OEM 0 merges with the debris. When the stage comes to serve it
    (36.6 s), the paper's loop decides that it left the field (the rig's truth refutes it);
    with vision.redetect the loop finds it by its template around its last pose in every
    frame, and it goes on."""
    runs, _ = debris_runs
    record, events, _ = runs[False]
    lost = [e for e in events if e["event"] == "failure" and e["oem"] == 0]
    assert [(e["cause"], e["t_s"] < 48) for e in lost] == [("oem_out_of_fov", True)]
    assert record["metrics"]["out_of_fov_confirmed"] == {"confirmed": 0, "decided": 1}
    record, events, rows = runs[True]
    assert not [e for e in events if e["event"] == "failure" and e["t_s"] < 48]
    found = [e["t_s"] for e in events if e["event"] == "redetected"]
    assert len(found) > 20 and all(31 <= t < 43 for t in found)
    assert {e["oem"] for e in events if e["event"] == "redetected"} == {0}
    assert record["metrics"]["tracking_accuracy"] == 100.0
    oem0 = rows[rows[:, 1] == 0]
    then, last = oem0[oem0[:, 0] == 43.0][0], oem0[-1]
    assert last[0] >= 46 and np.hypot(*(last[2:4] - then[2:4])) > 100  # debris gone, it goes on


def test_with_windows_an_oem_behind_debris_is_found_between_whole_frames(debris_runs):
    """The default: windows around the tracked OEMs between whole frames. A window cuts the
    debris from OEM 0's blob, so that the detector finds it there; the whole frames in
    between (one a second) need the re-detection. OEM 0 is not lost, and every OEM is
    seen where it truly is in every frame."""
    runs, _ = debris_runs
    record, events, rows = runs["windowed"]
    assert not [e for e in events if e["event"] == "failure" and e["t_s"] < 48]
    found = [e["t_s"] for e in events if e["event"] == "redetected"]
    assert found and all(31 <= t < 43 for t in found)
    assert {e["oem"] for e in events if e["event"] == "redetected"} == {0}
    assert record["metrics"]["tracking_accuracy"] == 100.0
    assert record["vision"]["whole_frames"] < record["vision"]["cycles"] / 4
    oem0 = rows[rows[:, 1] == 0]
    then, last = oem0[oem0[:, 0] == 43.0][0], oem0[-1]
    assert last[0] >= 46 and np.hypot(*(last[2:4] - then[2:4])) > 100  # debris gone, it goes on


def test_an_oem_found_again_is_not_stitched_into_the_map_as_an_obstacle(debris_runs):
    """While debris lies against OEM 0's rim (the fault above) the detector misses it and
    vision.redetect finds it; its own dark body in the frame is no obstacle in M either (had
    it been stitched in, every path from where it stands would start inside an obstacle)."""
    _, at_40_s = debris_runs
    assert at_40_s["redetected_lately"], \
        "OEM 0 is not being found again at 40 s: the test no longer tests what it says"
    obstacles = at_40_s["obstacles"]
    rows, cols = obstacles.shape
    yy, xx = np.mgrid[0:rows, 0:cols]
    centre = (at_40_s["oem_um"] - at_40_s["origin_um"]) / at_40_s["resolution_um"] - 0.5
    body = np.hypot(xx - centre[0], yy - centre[1]) <= at_40_s["radius_um"] / at_40_s["resolution_um"]
    assert not obstacles[body].any()
