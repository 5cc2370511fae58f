"""The command line end to end: a sweep writes Table I; --realtime keeps wall-clock rates."""

import json

from tests.conftest import MEASURED_RIG_SEED, oemtwin, python


def test_sweep_writes_runs_and_table_one(tmp_path):
    out = tmp_path / "sweep"
    result = oemtwin("sweep", "smoke", "--repeats", "2", "--jobs", "2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert (out / "seed-0000" / "result.json").exists() and (out / "seed-0001" / "result.json").exists()
    table = (out / "table.md").read_text()
    assert "Task success rate (%)" in table and "OEM path-finding (%)" in table
    assert table == result.stdout
    csv = (out / "table.csv").read_text().splitlines()
    assert csv[0] == "metric,mean,std,ci95_low,ci95_high,runs,failed_runs"
    assert csv[1].startswith("Task success rate (%),")
    assert "2 runs (0 already recorded)" in result.stderr
    for seed in (0, 1):
        record = json.loads((out / f"seed-{seed:04d}" / "result.json").read_text())
        metrics = record["metrics"]
        assert record["seed"] == seed and record["schema"] == "oemtwin.result/1"
        assert 0 <= metrics["task_success_rate"] <= 100
        assert metrics["task_success_rate"] + metrics["task_failure_rate"] == 100
        assert set(metrics["failure_rates"]) >= {"unreachable_destination", "fov_blocked_by_oem",
                                                 "unstable_path_planning"}


def test_realtime_run_reports_module_rates_and_lags(tmp_path):
    from tests.conftest import scenario_file

    out = tmp_path / "rt"
    # A loose lag bound: a loaded test machine must not trip the interlock here (the bound has
    # tests of its own in test_interlock.py).
    scenario = scenario_file(tmp_path, "smoke", "\n[realtime]\nmax_lag_periods = 500.0\n")
    result = oemtwin("run", str(scenario), "--realtime", "--time-limit-s", "2", "--out", str(out),
                     "--quiet")
    assert result.returncode == 0, result.stderr
    timing = json.loads((out / "timing.json").read_text())
    assert timing["realtime"] is True
    assert timing["sim_s_per_wall_s"] <= 1.05  # wall-clock time never runs ahead
    kinematics = timing["modules"]["kinematics"]
    assert kinematics["calls"] > 100 and kinematics["achieved_rate_hz"] > 0
    for key in ("mean_lag_s", "p50_lag_s", "p99_lag_s", "max_lag_s", "p99_compute_s",
                "missed_starts"):
        assert key in kinematics, key
    assert kinematics["p50_lag_s"] <= kinematics["p99_lag_s"] <= kinematics["max_lag_s"]
    # one summary line: every module's rate and p99 lag
    summary = [line for line in result.stderr.splitlines() if "kinematics" in line]
    assert len(summary) == 1 and "p99 lag" in summary[0]
    record = json.loads((out / "result.json").read_text())
    assert "aborted" not in record


def test_dataset_exports_frames_with_coco_annotations(tmp_path):
    out = tmp_path / "data"
    result = oemtwin("dataset", "paper-on-device", "--frames", "2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    coco = json.loads((out / "annotations.json").read_text())
    assert [image["file_name"] for image in coco["images"]] == ["images/frame_00000.tif",
                                                                "images/frame_00001.tif"]
    assert all((out / image["file_name"]).exists() for image in coco["images"])
    names = {c["id"]: c["name"] for c in coco["categories"]}
    oems = [a for a in coco["annotations"] if names[a["category_id"]] == "oem"]
    assert len(oems) == 12  # 6 OEMs a frame, the whole small device in view
    assert all(len(a["bbox"]) == 4 and "theta_rad" in a for a in oems)
    assert "[2/2]" in result.stderr


def test_snap_and_dataset_refuse_bad_options_with_one_line(tmp_path):
    for args in (("snap", "paper-on-device", "--time", "-1", "--out", str(tmp_path / "x")),
                 ("dataset", "paper-on-device", "--frames", "0", "--out", str(tmp_path / "y")),
                 ("snap", "no-such-scenario", "--out", str(tmp_path / "z"))):
        result = oemtwin(*args)
        assert result.returncode == 2
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert not any(tmp_path.iterdir())  # nothing written


def test_calibrate_writes_the_calibration_and_the_rig_truth_and_detect_uses_it(tmp_path,
                                                                               measured_rig):
    result, calibration = measured_rig  # oemtwin calibrate paper-on-device --seed 11
    assert result.returncode == 0, result.stderr
    content = json.loads(calibration.read_text())
    truth = json.loads((calibration.parent / "rig_truth.json").read_text())
    assert content["schema"] == truth["schema"] == "oemtwin.calibration/1"
    assert content["kind"] == "measured" and truth["kind"] == "rig_truth"
    for key in ("pixel_size_um", "camera_matrix", "dist_coeffs", "stage_scale", "stage_theta_rad",
                "projector"):
        assert key in content and key in truth
    assert content["measured_on"] == truth["measured_on"]
    errors = json.loads(result.stdout)["errors_against_rig_truth"]
    assert abs(errors["pixel_size_error_pct"]) <= 0.2 and errors["projector_rms_px"] <= 0.5
    # The rig's pixel size is drawn from 1.5-1.8 um: the detector needs the measured one.
    out = tmp_path / "snap"
    assert oemtwin("snap", "paper-on-device", "--seed", MEASURED_RIG_SEED, "--out",
                   str(out)).returncode == 0
    result = oemtwin("detect", str(out / "frame.tif"), "--scenario", "paper-on-device",
                     "--calibration", str(calibration))
    assert result.returncode == 0, result.stderr
    found = json.loads(result.stdout)
    truth = json.loads((out / "truth.json").read_text())["oems"]
    assert len(found) == len(truth)
    assert all({"x_px", "y_px", "theta_rad", "score"} <= set(f) for f in found)
    for t in truth:
        nearest = min(((f["x_px"] - t["x_px"]) ** 2 + (f["y_px"] - t["y_px"]) ** 2) ** 0.5 for f in found)
        assert nearest <= 2.0
    # This calibration describes seed 11's rig: a run of seed 3 refuses it, with one line.
    refused = oemtwin("run", "paper-on-device", "--seed", "3", "--calibration", str(calibration),
                      "--out", str(tmp_path / "run3"), "--quiet")
    assert refused.returncode == 2 and "another rig" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and not (tmp_path / "run3").exists()


def test_calibrate_refuses_bad_options_with_one_line(tmp_path):
    for args in (("calibrate", "smoke", "--out", str(tmp_path / "calibration.txt")),
                 ("calibrate", "smoke", "--seed", "-1", "--out", str(tmp_path / "c.json")),
                 ("run", "smoke", "--calibration", str(tmp_path / "missing.json"),
                  "--out", str(tmp_path / "r")),
                 ("run", "smoke", "--calibration", "guess", "--out", str(tmp_path / "r")),
                 ("sweep", "paper-on-device", "--repeats", "2", "--calibration",
                  str(tmp_path / "one.json"), "--out", str(tmp_path / "s"))):
        result = oemtwin(*args)
        assert result.returncode == 2, args
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert not any(tmp_path.iterdir())  # nothing written


def test_detect_refuses_unreadable_and_wrong_sized_images(tmp_path):
    import cv2
    import numpy as np

    garbage = tmp_path / "garbage.tif"
    garbage.write_text("not an image")
    small = tmp_path / "small.tif"
    cv2.imwrite(str(small), np.zeros((100, 120), np.uint16))
    colour = tmp_path / "colour.png"
    cv2.imwrite(str(colour), np.zeros((2048, 2048, 3), np.uint8))
    for path, words in ((garbage, "not an image"), (small, "120 x 100 px"),
                        (colour, "3-channel"), (tmp_path / "missing.tif", "no such image")):
        result = oemtwin("detect", str(path), "--scenario", "paper-on-device")
        assert result.returncode == 2 and words in result.stderr
        assert len(result.stderr.strip().splitlines()) == 1 and result.stdout == ""


def test_detect_without_a_calibration_finds_the_oems_of_an_uncalibrated_rig(tmp_path):
    # seed 6003's rig draws a pixel size 8 % below the scenario's nominal 1.65 um
    out = tmp_path / "snap"
    assert oemtwin("snap", "paper-on-device", "--seed", "6003", "--out", str(out)).returncode == 0
    result = oemtwin("detect", str(out / "frame.tif"), "--scenario", "paper-on-device")
    assert result.returncode == 0, result.stderr
    truth = json.loads((out / "truth.json").read_text())
    found = json.loads(result.stdout)
    assert len(found) == len(truth["oems"]) > 0
    for t in truth["oems"]:
        assert min(((f["x_px"] - t["x_px"]) ** 2 + (f["y_px"] - t["y_px"]) ** 2) ** 0.5
                   for f in found) <= 2.0
    estimate = float(result.stderr.split("pixel size ")[1].split(" um")[0])
    assert abs(estimate / truth["optics"]["pixel_size_um"] - 1) < 0.015


def test_the_bad_input_errors_that_the_command_line_names_exist():
    """twin.cli looks these up by name (so that it need not import them): each must be there."""
    import importlib

    from twin.cli import _BAD_INPUT_ERRORS

    for module, name in _BAD_INPUT_ERRORS:
        error = getattr(importlib.import_module(module), name)
        assert isinstance(error, type) and issubclass(error, Exception), (module, name)


def test_help_and_a_bad_scenario_file_need_neither_opencv_nor_numba(tmp_path):
    """Both answer without importing the heavy libraries (which costs about a second)."""
    broken = tmp_path / "broken.toml"
    broken.write_text('name = "x"\ntime_limit_s = "soon"\n')
    probe = ("import sys, twin.cli\n"
             "try:\n    code = twin.cli.main(sys.argv[1:])\n"
             "except SystemExit as exit:\n    code = exit.code\n"
             "print(code, 'cv2' in sys.modules, 'numba' in sys.modules)\n")
    for args, code in ((("run", str(broken)), "2"), (("--help",), "0")):
        result = python(probe, *args)
        assert result.stdout.split()[-3:] == [code, "False", "False"], result.stdout + result.stderr
    assert result.stderr == ""


def test_a_run_loads_scipy_stats_only_for_tables():
    """A run's process (and the sweep's fork server) imports twin.run: scipy.stats (half a
    second) waits until a table needs a confidence interval, then works."""
    from scipy import stats

    probe = ("import sys, twin.run\n"
             "print('scipy.stats' in sys.modules)\n"
             "from analysis.statistics import mean_ci\n"
             "low, high = mean_ci([1.0, 2.0, 3.0])\n"
             "print(low, high, 'scipy.stats' in sys.modules)\n")
    result = python(probe)
    assert result.returncode == 0, result.stderr
    before, after = result.stdout.splitlines()
    low, high, loaded = after.split()
    assert before == "False" and loaded == "True"
    half = stats.t.ppf(0.975, 2) / 3**0.5  # Student's t, 2 degrees of freedom; sd 1
    assert (float(low), float(high)) == (2 - half, 2 + half)


def test_a_command_forked_by_the_suite_answers_as_a_fresh_interpreter_does(tmp_path):
    """The suite forks its commands from a warm server (tests/forked_cli.py): the same status,
    stdout, stderr and record bytes as ``python -m twin.cli``, for a run and for bad input."""
    answers = {}
    for fresh in (False, True):
        out = tmp_path / f"fresh-{fresh}"
        run = oemtwin("run", "smoke", "--time-limit-s", "3", "--out", out, fresh=fresh)
        bad = oemtwin("run", "smoke", "--set", "oems.count=zero", "--out", tmp_path / "x",
                      fresh=fresh)
        crash = oemtwin("run", "smoke", "--planner", "tests.raising_planner:Raises", "--out",
                        tmp_path / f"crash-{fresh}", "--quiet", fresh=fresh)
        files = {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.name != "timing.json"}
        answers[fresh] = (run.returncode, run.stdout, bad.returncode, bad.stderr,
                          crash.returncode, crash.stderr.splitlines()[-1:], files)
    assert answers[False][0] == 0 and answers[False][2] == 2
    assert "Traceback" not in answers[False][3] and answers[False][3].count("\n") == 1
    assert answers[False][4] not in (0, 2)
    assert answers[False] == answers[True]
    assert not (tmp_path / "x").exists()
