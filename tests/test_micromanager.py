"""The Micro-Manager backends end to end: on the twin served as UniMMCore Python devices,
and on Micro-Manager's C++ demo devices (mm-test-adapters) in a subprocess, judged by its
own output (processes that loaded the C++ DemoCamera were seen to abort at exit)."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from hardware.check_rig import check_rig
from hardware.dmd_raster import find_rings
from hardware.interfaces import DeviceError
from hardware.rig import open_rig
from hardware.rig_file import load_rig_file
from scenarios import load_scenario
from tests.conftest import oemtwin

ROOT = Path(__file__).resolve().parent.parent


def _twin_rig(tmp_path: Path, **replace: str) -> Path:
    text = (ROOT / "rigs" / "twin-mm.toml").read_text().replace('scenario = "paper-on-device"',
                                                                'scenario = "smoke"')
    for old, new in replace.items():
        text = text.replace(old, new)
    path = tmp_path / "rig.toml"
    path.write_text(text)
    return path


def _clock() -> object:
    start = time.monotonic()
    return lambda: time.monotonic() - start


def test_the_twin_served_through_micromanager_passes_check_rig(tmp_path: Path) -> None:
    rig_file = load_rig_file(_twin_rig(tmp_path))
    rig = open_rig(rig_file, load_scenario("smoke"), 0, _clock())  # type: ignore[arg-type]
    try:
        rows, timings = check_rig(rig, rig_file.devices.model_dump())
        assert [row.failures for row in rows] == [[]] * 5
        assert 50 < timings["frame_interval_ms"] < 400  # the configured 100 ms, give or take
        assert rig.field.get_output() is False
    finally:
        rig.close()


def test_the_micromanager_backends_keep_every_promise_of_the_interfaces(tmp_path: Path) -> None:
    from hardware.conformance import check_devices

    rig = open_rig(load_rig_file(_twin_rig(tmp_path)), load_scenario("smoke"), 0, _clock())  # type: ignore[arg-type]
    try:
        assert check_devices(rig.camera, rig.stage, rig.projector, rig.field, time.sleep,
                             rig.calibration_filter) == []
        assert rig.field.get_output() is False
    finally:
        rig.close()


def test_micromanagers_own_acquisition_engine_images_the_twin(tmp_path: Path) -> None:
    """What Micro-Manager tools do with a microscope: a multi-dimensional acquisition."""
    import useq

    rig = open_rig(load_rig_file(_twin_rig(tmp_path)), load_scenario("smoke"), 0, _clock())  # type: ignore[arg-type]
    frames: list[np.ndarray] = []
    try:
        rig.core.mda.events.frameReady.connect(lambda image, *_: frames.append(image))
        x, y = rig.stage.get_position_um()
        sequence = useq.MDASequence(time_plan={"interval": 0, "loops": 3},
                                    stage_positions=[(x, y, None), (x + 100.0, y, None)])
        rig.core.mda.run(sequence)
        assert len(frames) == 6
        assert all(f.shape == rig.camera.get_shape_px() and f.dtype == np.uint16 for f in frames)
        assert np.allclose(rig.stage.get_position_um(), (x + 100.0, y), atol=0.5)
    finally:
        rig.close()


def test_patterns_reach_the_twins_traps_through_the_slm(tmp_path: Path) -> None:
    rig = open_rig(load_rig_file(_twin_rig(tmp_path)), load_scenario("smoke"), 0, _clock())  # type: ignore[arg-type]
    try:
        assert rig.twin is not None and rig.core is not None
        uv = np.array([[500.0, 400.0], [900.0, 600.0]])
        theta = np.array([0.5, -2.0])
        rig.projector.show_patterns_px(uv, theta, 60.0)
        deadline = time.monotonic() + 5.0
        while rig.projector.sends < 1 and time.monotonic() < deadline:  # type: ignore[attr-defined]
            time.sleep(0.01)
        found_uv, found_theta = find_rings(rig.core.getSLMImage("DMD"), 60.0)
        assert np.allclose(found_uv, uv, atol=1.0)
        assert np.allclose(np.angle(np.exp(1j * (found_theta - theta))), 0.0, atol=0.1)
    finally:
        rig.close()


def test_a_stopped_camera_sequence_is_a_device_error(tmp_path: Path) -> None:
    rig = open_rig(load_rig_file(_twin_rig(tmp_path)), load_scenario("smoke"), 0, _clock())  # type: ignore[arg-type]
    try:
        rig.camera.snap()
        rig.core.stopSequenceAcquisition()
        with pytest.raises(DeviceError, match="the sequence acquisition stopped"):
            rig.camera.snap()
    finally:
        rig.close()


def _check_rig_subprocess(rig: Path) -> subprocess.CompletedProcess[str]:
    return oemtwin("check-rig", rig, timeout=300, cwd=ROOT)


def test_micromanagers_demo_devices_pass_check_rig() -> None:
    done = _check_rig_subprocess(ROOT / "rigs" / "mm-demo.toml")
    rows = [line for line in done.stdout.splitlines()[1:6]]
    assert [row.split()[-1] for row in rows] == ["pass"] * 5, done.stdout + done.stderr
    assert "mm-demo: 5 of 5 devices passed; the field is off" in done.stderr


def test_a_demo_stage_label_that_does_not_exist_exits_2_with_one_line(tmp_path: Path) -> None:
    text = (ROOT / "rigs" / "mm-demo.toml").read_text().replace('xy_stage = "XY"', 'xy_stage = "XYZ"')
    (tmp_path / "rig.toml").write_text(text)
    done = _check_rig_subprocess(tmp_path / "rig.toml")
    assert done.returncode == 2 and done.stdout == ""
    assert "no device labelled 'XYZ' (micromanager.xy_stage)" in done.stderr
    assert "the field is off" in done.stderr and done.stderr.count("\n") == 1


@pytest.mark.parametrize("rig", ["visa-sim-keysight", "visa-sim-siglent"])
def test_the_visa_backend_passes_check_rig_over_pyvisa_sim(rig: str) -> None:
    done = _check_rig_subprocess(ROOT / "rigs" / f"{rig}.toml")
    assert done.returncode == 0, done.stdout + done.stderr
    assert "field generator     visa          pass" in done.stdout


def test_calibration_steps_need_an_operator_on_a_real_rig(tmp_path: Path) -> None:
    done = oemtwin("calibrate", "--rig", ROOT / "rigs" / "mm-demo.toml", "--out", tmp_path / "c.json",
                   timeout=300, cwd=ROOT)  # stdin: /dev/null, so that no operator answers
    assert done.returncode == 2, done.stderr
    last = done.stderr.strip().splitlines()[-1]
    assert "put the dot-grid calibration target under the objective: no operator answered" in last
    assert "use --yes" in last and "the field is off" in last
    assert not (tmp_path / "c.json").exists()


def test_a_camera_sequence_that_stops_mid_run_trips_the_interlock(tmp_path: Path, monkeypatch) -> None:
    import threading

    import hardware.rig
    import twin.run
    from twin.run import run_scenario

    opened = []

    def capture(*args, **kwargs):
        rig = hardware.rig.open_rig(*args, **kwargs)
        opened.append(rig)

        def stop_once_the_loop_sees() -> None:  # whatever set-up costs on a cold numba cache
            deadline = time.monotonic() + 120.0
            while rig.camera._last_number < 10 and time.monotonic() < deadline:
                time.sleep(0.05)
            rig.core.stopSequenceAcquisition()

        threading.Thread(target=stop_once_the_loop_sees, daemon=True).start()
        return rig

    monkeypatch.setattr(twin.run, "open_rig", capture)
    scenario = load_scenario("smoke").model_copy(update={"perception": "vision"})
    # the fault under test, not the lag bound that a loaded test machine may cross first
    scenario = scenario.model_copy(update={"realtime": scenario.realtime.model_copy(
        update={"max_lag_periods": 1e5})})
    rig_file = load_rig_file(_twin_rig(tmp_path))
    record = run_scenario(scenario, 0, tmp_path / "run", realtime=True,
                          time_limit_s=120.0, rig_file=rig_file)
    assert record["aborted"]["cause"] in ("device_error", "frame_gap")
    assert record["rig"]["name"] == "twin-mm"
    assert opened and opened[0].twin is not None and opened[0].twin.field.get_output() is False


def test_a_camera_of_another_size_than_the_scenarios_is_refused_before_the_run(tmp_path: Path) -> None:
    done = oemtwin("run", "smoke", "--rig", ROOT / "rigs" / "mm-demo.toml", "--realtime",
                   "--perception", "vision", "--out", tmp_path / "run", "--quiet", timeout=300,
                   cwd=ROOT)
    assert done.returncode == 2
    assert "the camera gives 512 x 512 px frames, but scenario 'smoke' has a 2048 x 2048 px camera" \
        in done.stderr.strip().splitlines()[-1]
    assert not (tmp_path / "run").exists()


def test_calibrating_the_twin_through_micromanager_meets_the_calibration_bounds(tmp_path: Path) -> None:
    import json
    from importlib import resources

    from twin.cli import main

    # The twin's stage keeps wall-clock time: smoke's (5 mm/s^2, 0.2 s to settle) spent 9 s of
    # this test's 23 waiting for its moves; a more agile one takes the same frames.
    smoke = resources.files("scenarios").joinpath("smoke.toml").read_text()
    agile = smoke.replace("[stage]\n", "[stage]\nsettle_time_s = 0.05\n").replace(
        "max_acceleration_mm_s2 = 5.0\nmax_speed_mm_s = 5.0", "max_acceleration_mm_s2 = 50.0\n"
        "max_speed_mm_s = 20.0")
    assert agile.count("= 50.0") == 1 and "settle_time_s = 0.05" in agile
    (tmp_path / "agile.toml").write_text(agile)
    rig = _twin_rig(tmp_path, **{'scenario = "smoke"': f'scenario = "{tmp_path / "agile.toml"}"'})
    out = tmp_path / "cal" / "calibration.json"
    assert main(["calibrate", "--rig", str(rig), "--out", str(out)]) == 0
    content = json.loads(out.read_text())
    assert content["measured_on"]["rig_file"] == "twin-mm"
    from twin.calibration.accuracy import calibration_errors
    from twin.calibration.file import to_loop_calibration

    truth = json.loads((out.parent / "rig_truth.json").read_text())
    errors = calibration_errors(to_loop_calibration(content), to_loop_calibration(truth))
    assert abs(errors["pixel_size_error_pct"]) <= 0.2
    assert errors["undistortion_rms_px"] <= 0.2
    assert abs(errors["stage_theta_error_deg"]) <= 0.05
    assert abs(errors["stage_scale_error_pct"]) <= 0.1
    assert errors["projector_rms_px"] <= 0.5


class _ScriptedCore:
    """The few calls of Micro-Manager's core that MMCamera makes, over a scripted circular
    buffer: frames arrive one a poll from ``to_come``; numbers left out of it are frames that
    a full buffer dropped unseen. Each frame's pixels hold its sequence number."""

    def __init__(self) -> None:
        self.buffer: list[int] = []
        self.to_come: list[int] = []
        self.running = False
        self.polled = False

    def setCameraDevice(self, label: str) -> None:
        pass

    def isSequenceRunning(self, label: str) -> bool:
        return self.running

    def startContinuousSequenceAcquisition(self, interval_ms: float) -> None:
        self.running = True

    def getRemainingImageCount(self) -> int:
        if not self.buffer:  # the first look finds nothing new; the next, a poll later, a frame
            if self.polled and self.to_come:
                self.buffer.append(self.to_come.pop(0))
            self.polled = not self.polled
        return len(self.buffer)

    def popNextImageAndMD(self) -> tuple[np.ndarray, dict[str, str]]:
        number = self.buffer.pop(0)
        return np.full((2, 2), number, np.uint16), {"ImageNumber": str(number)}

    def getExposure(self, label: str) -> float:
        return 10.0


def test_after_the_scene_moves_the_camera_gives_the_third_frame_to_arrive_even_if_frames_were_dropped() -> None:
    from hardware.micromanager import MMCamera

    core = _ScriptedCore()
    camera = MMCamera(core, "Camera", lambda: 0.0, timeout_s=2.0)
    core.to_come = [0, 1]
    assert int(camera.snap().image[0, 0]) == 1  # the first frame may have begun before the start
    # frames at hand when the stage comes to rest arrived before: the third after them counts
    core.buffer = [2, 3]
    camera.scene_moved()
    core.to_come = [4, 5, 6, 7]
    assert int(camera.snap().image[0, 0]) == 6
    # frames 7 to 40 were dropped unseen (a buffer nobody emptied for seconds), and frame 41
    # was being exposed as the stage came to rest: the newest frame at hand (6) says nothing
    camera.scene_moved()
    core.to_come = [41, 42, 43, 44]
    assert int(camera.snap().image[0, 0]) == 43
