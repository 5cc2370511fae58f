"""Pictures from records: a run's plot (PNG, SVG), its replay (MP4), and clear errors."""

import json
from xml.etree import ElementTree

import cv2
import numpy as np
import pytest

from tests.conftest import oemtwin


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "smoke-seed0"
    result = oemtwin("run", "smoke", "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    return out


def test_the_record_holds_its_map(run_dir):
    description = json.loads((run_dir / "map.json").read_text())
    obstacles = cv2.imread(str(run_dir / "map.png"), cv2.IMREAD_UNCHANGED)
    width_um, height_um = description["size_um"]
    assert obstacles.shape == (round(height_um / description["resolution_um"]),
                               round(width_um / description["resolution_um"]))
    assert set(np.unique(obstacles)) == {0, 1}  # the device's edge band is an obstacle
    assert obstacles[0].all() and obstacles[:, 0].all()
    record = json.loads((run_dir / "result.json").read_text())
    assert len(description["targets_um"]) == record["targets"]["count"]


def test_plot_of_a_run_draws_trajectories_in_their_colours(run_dir, tmp_path):
    result = oemtwin("plot", str(run_dir), "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == [str(tmp_path / "plot.png"), str(tmp_path / "plot.svg")]
    image = cv2.imread(str(tmp_path / "plot.png"))
    assert image is not None and image.shape[0] > 500 and image.std() > 20
    # OEM 0 and OEM 1 in tab10's blue and orange, the drop-off box in green
    for bgr in ((180, 119, 31), (14, 127, 255), (44, 160, 44)):
        near = np.abs(image.astype(int) - bgr).sum(axis=2) < 40
        assert near.sum() > 200, bgr
    root = ElementTree.parse(tmp_path / "plot.svg").getroot()
    assert root.tag.endswith("svg") and len(list(root.iter())) > 100


def decoded_frames(path):
    """Every frame of a video, decoded by OpenCV's FFmpeg (not the writer's own library)."""
    capture = cv2.VideoCapture(str(path))
    frames = []
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            frames.append(frame)
    finally:
        capture.release()
    return np.array(frames)


def test_video_replays_the_run(run_dir, tmp_path):
    out = tmp_path / "run.mp4"
    result = oemtwin("video", str(run_dir), "--out", str(out), "--speed", "10", "--fps", "10",
                     "--width-px", "480")
    assert result.returncode == 0, result.stderr
    frames = decoded_frames(out)
    end_s = json.loads((run_dir / "result.json").read_text())["sim_time_s"]
    assert abs(len(frames) - end_s) <= 2  # one frame per simulated second at 10x and 10 fps
    assert frames.shape[1:] == (320, 480, 3)
    assert all(frame.std() > 20 for frame in frames[:: max(1, len(frames) // 5)])
    # the OEMs move: the first and last frames differ where they were
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).max() > 100


def test_a_record_without_a_map_or_a_bad_option_is_one_line(run_dir, tmp_path):
    bare = tmp_path / "bare"
    bare.mkdir()
    for name in ("result.json", "events.jsonl", "trajectories.csv"):
        (bare / name).write_bytes((run_dir / name).read_bytes())
    for args, message in (
            (("plot", str(bare)), "the record has no map"),
            (("plot", str(tmp_path / "missing")), "no such run or sweep directory"),
            (("plot", str(tmp_path)), "no finished runs"),
            (("video", str(run_dir), "--out", str(tmp_path / "x.avi")), "must name an .mp4 file"),
            (("video", str(run_dir), "--out", str(tmp_path / "x.mp4"), "--fps", "0"),
             "--fps must be positive")):
        result = oemtwin(*args)
        assert result.returncode == 2, args
        assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1, args
    assert not (tmp_path / "x.mp4").exists()


def test_video_with_the_camera_re_runs_the_recorded_run(run_dir, tmp_path):
    out = tmp_path / "camera.mp4"
    result = oemtwin("video", str(run_dir), "--out", str(out), "--camera", "--speed", "13",
                     "--fps", "1", "--width-px", "480")
    assert result.returncode == 0, result.stderr
    frames = decoded_frames(out)
    assert frames.shape[1:] == (320, 480 + 320, 3)  # the map, and the square camera beside it
    camera = frames[:, :, 480:]
    assert all(frame.std() > 10 for frame in camera)
    # the camera follows the stage: its view changes over the run
    assert np.abs(camera[0].astype(int) - camera[-1].astype(int)).mean() > 5


def test_a_replay_that_is_not_the_recorded_run_writes_nothing(run_dir, tmp_path):
    edited = tmp_path / "edited"
    edited.mkdir()
    for file in run_dir.iterdir():
        (edited / file.name).write_bytes(file.read_bytes())
    rows = (edited / "trajectories.csv").read_text().splitlines()
    t, oem, x, *rest = rows[7].split(",")
    rows[7] = ",".join([t, oem, f"{float(x) + 1:.3f}", *rest])
    (edited / "trajectories.csv").write_text("\n".join(rows) + "\n")
    out = tmp_path / "x.mp4"
    result = oemtwin("video", str(edited), "--out", str(out), "--camera", "--speed", "26",
                     "--fps", "1", "--width-px", "256")
    assert result.returncode == 2
    assert "the re-run differs from the record from trajectory row 7 on" in result.stderr
    assert not out.exists() and not list(tmp_path.glob(".*.mp4"))
    scenario = json.loads((edited / "scenario.json").read_text())
    scenario["oems"]["max_speed_mm_s"] = 0.3
    (edited / "scenario.json").write_text(json.dumps(scenario))
    result = oemtwin("video", str(edited), "--out", str(out), "--camera")
    assert result.returncode == 2 and "scenario.json is not the scenario of result.json" in result.stderr
