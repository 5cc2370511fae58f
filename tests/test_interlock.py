"""The safety interlock in wall-clock runs on the twin: every fault kind switches the field off
within 50 ms, latches, is recorded, and the run still writes a complete record and exits with
the documented status."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.conftest import oemtwin, scenario_file
from twin.interlock import EXIT_FAULT, EXIT_SIGINT

# Loose lag bounds in these tests: on a loaded CI machine a lag trip could pre-empt the fault
# under test (the lag bound has a test of its own).
LOOSE = "\n[realtime]\nmax_lag_periods = 500.0\ndevice_timeout_s = 0.3\n"


def run_realtime(scenario: Path, out: Path, limit_s: float, timeout: float = 300
                 ) -> subprocess.CompletedProcess:
    return oemtwin("run", scenario, "--realtime", "--time-limit-s", limit_s, "--out", out, "--quiet",
                   timeout=timeout)


def read_run(out: Path) -> tuple[dict, list[dict]]:
    record = json.loads((out / "result.json").read_text())
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    return record, events


def assert_tripped(out: Path, result: subprocess.CompletedProcess, cause: str,
                   status: int = EXIT_FAULT) -> dict:
    """The run ended on ``cause``: status, a complete record, the field off within 50 ms of
    the fault and never on again."""
    assert result.returncode == status, result.stderr
    assert "Traceback" not in result.stderr
    record, events = read_run(out)
    assert record["aborted"]["cause"] == cause, record["aborted"]
    assert record["aborted"]["field_off_confirmed"] is True
    assert {"metrics", "oems", "scenario_sha256", "seed"} <= set(record)
    trips = [e for e in events if e["event"] == "interlock_trip"]
    assert len(trips) == 1 and trips[0]["cause"] == cause
    assert 0 <= trips[0]["fault_to_off_s"] <= 0.05
    after = events[events.index(trips[0]) + 1:]
    assert not any(e["event"] == "field" and e["on"] for e in after)  # latched
    return record


def test_exception_in_perception_trips(tmp_path):
    scenario = scenario_file(tmp_path, "smoke", LOOSE + '[[faults]]\nkind = "module_raises"\n'
                             'at_s = 2.0\nmodule = "perception"\n')
    out = tmp_path / "run"
    record = assert_tripped(out, run_realtime(scenario, out, 10), "module_exception")
    assert "perception" in record["aborted"]["detail"]
    assert record["aborted"]["at_s"] >= 2.0


def test_stage_that_raises_trips(tmp_path):
    # smoke's stage moves at 0 s and 5 s: the second one raises
    scenario = scenario_file(tmp_path, "smoke", LOOSE + '[[faults]]\nkind = "stage_raises"\n'
                             'at_s = 1.5\n')
    out = tmp_path / "run"
    record = assert_tripped(out, run_realtime(scenario, out, 12), "device_error")
    assert "stage" in record["aborted"]["detail"]


def test_field_generator_that_stops_answering_trips(tmp_path):
    scenario = scenario_file(tmp_path, "smoke", LOOSE + '[[faults]]\nkind = '
                             '"field_generator_silent"\nat_s = 2.0\ndelay_s = 1.5\n')
    out = tmp_path / "run"
    record = assert_tripped(out, run_realtime(scenario, out, 10), "device_timeout")
    assert "field_generator" in record["aborted"]["detail"]


def test_a_module_that_stalls_trips(tmp_path):
    scenario = scenario_file(tmp_path, "smoke", "\n[realtime]\nmodule_timeout_s = 0.5\n"
                             'max_lag_periods = 500.0\n[[faults]]\nkind = "module_stalls"\n'
                             'at_s = 2.0\nmodule = "pathfinding"\ndelay_s = 3.0\n')
    out = tmp_path / "run"
    record = assert_tripped(out, run_realtime(scenario, out, 10), "module_stalled")
    assert "pathfinding" in record["aborted"]["detail"]


def test_kinematics_that_stalls_trips_on_lag(tmp_path):
    # The control thread itself hangs: the watchdog, on its own thread, switches the field off.
    # a bound of 1 s, as in the other fault tests: a bound of 200 ms was once tripped by the
    # load of the whole suite alone, at 1.33 s, before the stall
    scenario = scenario_file(tmp_path, "smoke", LOOSE + '[[faults]]\nkind = "module_stalls"\n'
                             'at_s = 2.0\nmodule = "kinematics"\ndelay_s = 2.0\n')
    out = tmp_path / "run"
    record = assert_tripped(out, run_realtime(scenario, out, 10), "kinematics_lag")
    # tripped once the bound had passed, while the 2 s step still hung
    assert 2.95 <= record["aborted"]["at_s"] < 3.5


def test_camera_that_stops_trips_on_the_frame_gap(tmp_path):
    scenario = scenario_file(tmp_path, "paper-on-device", LOOSE + '[[faults]]\nkind = '
                             '"camera_stops"\nat_s = 1.0\n', perception='"vision"',
                             calibration='"truth"')
    out = tmp_path / "run"
    record = assert_tripped(out, run_realtime(scenario, out, 30), "frame_gap")
    assert record["perception"] == "vision" and record["aborted"]["at_s"] >= 1.0


def test_sigint_to_a_running_realtime_run_trips_and_exits_130(tmp_path):
    out = tmp_path / "run"
    scenario = scenario_file(tmp_path, "smoke", LOOSE)
    # unbuffered bytes: what is read here before communicate() is not held in a reader's buffer
    process = subprocess.Popen([sys.executable, "-m", "twin.cli", "run", str(scenario), "--realtime",
                                "--time-limit-s", "60", "--out", str(out)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, bufsize=0,
                               env={**os.environ, "PYTHONUNBUFFERED": "1"})
    said = b""
    stuck = threading.Timer(300, process.kill)  # a run that never gets there fails, not hangs
    stuck.start()
    try:
        while b"running in wall-clock time" not in said:  # the operator's cue: set-up is done
            line = process.stderr.readline()
            assert line, f"the run ended before its cue: {said.decode()}"
            said += line
    finally:
        stuck.cancel()
    time.sleep(1.0)  # into the run
    process.send_signal(signal.SIGINT)
    stdout, stderr = process.communicate(timeout=60)
    result = subprocess.CompletedProcess(process.args, process.returncode, stdout.decode(),
                                         (said + stderr).decode())
    record = assert_tripped(out, result, "signal_SIGINT", status=EXIT_SIGINT)
    assert record["aborted"]["at_s"] > 0


@pytest.mark.parametrize("kind", ["camera_late", "stage_never_settles"])
def test_faults_in_simulated_time_trip_deterministically(tmp_path, kind):
    # In simulated time a late camera beyond its timeout raises at once, and a stage that
    # never settles is caught by the settle timeout: the same record in every process.
    extra = f'[[faults]]\nkind = "{kind}"\nat_s = 3.0\ndelay_s = 2.0\n'
    scenario = scenario_file(tmp_path, "paper-on-device", extra, perception='"vision"',
                             calibration='"truth"')
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        result = oemtwin("run", scenario, "--time-limit-s", "60", "--out", out, "--quiet",
                         timeout=600)
        assert result.returncode == EXIT_FAULT, result.stderr
        outs.append(out)
    record, events = read_run(outs[0])
    assert record["aborted"]["cause"] == {"camera_late": "device_timeout",
                                          "stage_never_settles": "stage_not_settled"}[kind]
    assert "fault_to_off_s" not in json.dumps(events)  # no wall time in simulated records
    for name in ("result.json", "events.jsonl", "trajectories.csv"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name


def test_the_field_is_never_on_while_the_stage_moves(tmp_path):
    """Over a run of more than 1000 stage moves (simulated time): at every move the field was
    switched off first, and no 'on' falls inside a move."""
    from scenarios import load_scenario
    from twin.run import run_scenario

    base = load_scenario("paper-simulation")
    scenario = base.model_copy(update={
        "modules": base.modules.model_copy(update={
            "stage_planning": base.modules.stage_planning.model_copy(update={"rate_hz": 4.0})}),
        "stage": base.stage.model_copy(update={"min_gain": 0.0, "settle_time_s": 0.05}),
        "pathfinding": base.pathfinding.model_copy(update={"roadmap_milestones": 1500}),
    })
    record = run_scenario(scenario, 0, tmp_path / "run", time_limit_s=330.0)  # 1216 moves
    assert record["stage_moves"] >= 1000
    _, events = read_run(tmp_path / "run")
    switches = [(e["t_s"], e["on"]) for e in events if e["event"] == "field"]
    moves = [(e["t_s"], e["t_s"] + e["duration_s"]) for e in events if e["event"] == "stage_move"]
    assert len(moves) == record["stage_moves"]
    k = 0
    for start, end in moves:
        while k < len(switches) and switches[k][0] <= start:
            k += 1
        assert switches[k - 1] == (start, False)  # switched off as the move began
        assert not any(on and start < t < end - 1e-6 for t, on in switches[k:k + 3])
    assert not any(e["event"] == "interlock_trip" for e in events)
