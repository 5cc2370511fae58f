"""The command line end to end: a sweep writes Table I; --realtime keeps wall-clock rates."""

import json
import subprocess
import sys


def oemtwin(*args, timeout=900):
    return subprocess.run([sys.executable, "-m", "twin.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def test_sweep_writes_runs_and_table_one(tmp_path):
    out = tmp_path / "sweep"
    result = oemtwin("sweep", "smoke", "--repeats", "2", "--jobs", "2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert (out / "seed-0000" / "result.json").exists() and (out / "seed-0001" / "result.json").exists()
    table = (out / "table.md").read_text()
    assert "Task success rate (%)" in table and "OEM path-finding (%)" in table
    assert table == result.stdout
    csv = (out / "table.csv").read_text().splitlines()
    assert csv[0] == "metric,mean,std,runs" and csv[1].startswith("Task success rate (%),")
    assert "[2/2]" in result.stderr  # progress
    for seed in (0, 1):
        record = json.loads((out / f"seed-{seed:04d}" / "result.json").read_text())
        metrics = record["metrics"]
        assert record["seed"] == seed and record["schema"] == "oemtwin.result/1"
        assert 0 <= metrics["task_success_rate"] <= 100
        assert metrics["task_success_rate"] + metrics["task_failure_rate"] == 100
        assert set(metrics["failure_rates"]) >= {"unreachable_destination", "fov_blocked_by_oem",
                                                 "unstable_path_planning"}


def test_realtime_run_reports_module_rates_and_lags(tmp_path):
    out = tmp_path / "rt"
    result = oemtwin("run", "smoke", "--realtime", "--time-limit-s", "2", "--out", str(out),
                     "--quiet")
    assert result.returncode == 0, result.stderr
    timing = json.loads((out / "timing.json").read_text())
    assert timing["realtime"] is True
    assert timing["sim_s_per_wall_s"] <= 1.05  # wall-clock time never runs ahead
    kinematics = timing["modules"]["kinematics"]
    assert kinematics["calls"] > 100 and kinematics["achieved_rate_hz"] > 0
    assert "mean_lag_s" in kinematics and "max_lag_s" in kinematics
