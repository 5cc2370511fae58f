"""Sweeps: parameter grids, resuming after SIGKILL, failed runs, Dask, and compare."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest
from scipy import stats

from analysis.statistics import compare_samples, mean_ci, mean_std
from tests.conftest import oemtwin

TABLES = ("table.md", "table.csv", "summary.md", "summary.csv")
RECORD = ("result.json", "events.jsonl", "trajectories.csv")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted sweep of smoke, seeds 0-3, on local processes."""
    out = tmp_path_factory.mktemp("reference") / "sweep"
    result = oemtwin("sweep", "smoke", "--repeats", "4", "--jobs", "2", "--out", str(out))
    failed = {str(p): p.read_text() for p in sorted(out.rglob("failed.json"))}
    assert result.returncode == 0, (result.stderr, failed)
    return out


def same_sweep(a, b, seeds=range(4)):
    for name in TABLES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    for seed in seeds:
        for name in RECORD:
            assert (a / f"seed-{seed:04d}" / name).read_bytes() == \
                (b / f"seed-{seed:04d}" / name).read_bytes(), (seed, name)


def test_a_sweep_says_what_it_ran_and_a_second_one_reuses_every_run(reference):
    table = (reference / "table.md").read_text()
    assert table.startswith("| Avg. per experiment (x4) | smoke (oemtwin) | 95 % CI |")
    manifest = json.loads((reference / "sweep.json").read_text())
    assert manifest["repeats"] == 4 and manifest["settings"] == []
    stamps = {p: p.stat().st_mtime_ns for p in reference.glob("seed-*/result.json")}
    again = oemtwin("sweep", "smoke", "--repeats", "4", "--out", str(reference))
    assert again.returncode == 0, again.stderr
    assert "0 runs (4 already recorded)" in again.stderr
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


def test_dask_local_cluster_gives_the_local_executors_bytes(reference, tmp_path):
    out = tmp_path / "dask"
    result = oemtwin("sweep", "smoke", "--repeats", "4", "--dask", "local:2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "Dask LocalCluster of 2 workers" in result.stderr
    same_sweep(reference, out)
    # the workers write the records themselves into a directory that they share
    shared = tmp_path / "shared"
    result = oemtwin("sweep", "smoke", "--repeats", "4", "--dask", "local:2", "--shared-records",
                     "--out", str(shared))
    assert result.returncode == 0, result.stderr
    same_sweep(reference, shared)


@pytest.mark.parametrize("args, message", [
    (("--shared-records",), "--shared-records needs --dask"),
    (("--dask", "local:2", "--jobs", "2"), "--jobs is for local processes"),
    (("--dask", "local:zero"), "expected local:N with N >= 1 workers"),
    (("--dask", "localhost"), "expected local:N or a scheduler address"),
    (("--dask", "tcp://127.0.0.1:9"), "no scheduler answered (connection refused)"),
    (("--dask", "tcp://127.0.0.1"), "not a scheduler address (missing port number"),
    (("--dask", "tls://127.0.0.1:9"), "TLS expects a `ssl_context`"),
])
def test_a_bad_executor_is_one_line_before_anything_runs(tmp_path, args, message):
    out = tmp_path / "sweep"
    result = oemtwin("sweep", "smoke", "--repeats", "2", *args, "--out", str(out))
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_sigkill_then_the_same_command_finishes_only_what_is_missing(reference, tmp_path):
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "twin.cli", "sweep", "smoke", "--repeats", "4", "--jobs", "1",
               "--out", str(out)]
    sweep = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while len(list(out.glob("seed-*/result.json"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        # Stopped mid-sweep (a smoke run takes well under a second, less than a second
        # command takes to start): it holds the directory and records nothing more.
        sweep.send_signal(signal.SIGSTOP)
        # while it holds it, a second sweep into the same directory is refused
        second = oemtwin("sweep", "smoke", "--repeats", "4", "--out", str(out))
        assert second.returncode == 2 and "another sweep is writing into it" in second.stderr
    finally:
        sweep.send_signal(signal.SIGKILL)
        sweep.wait()
    finished = sorted(out.glob("seed-*/result.json"))
    assert 2 <= len(finished) < 4
    time.sleep(1.0)  # the run under way notices that its parent died, and exits unrecorded
    assert sorted(out.glob("seed-*/result.json")) == finished
    stamps = {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in finished}
    resumed = oemtwin("sweep", "smoke", "--repeats", "4", "--jobs", "2", "--out", str(out))
    assert resumed.returncode == 0, resumed.stderr
    assert f"{4 - len(finished)} runs ({len(finished)} already recorded)" in resumed.stderr
    assert {p: (p.stat().st_ino, p.stat().st_mtime_ns) for p in finished} == stamps
    same_sweep(reference, out)
    assert not [p for p in out.iterdir() if p.name.startswith(".seed-")]


def test_a_2_x_2_grid_has_a_row_a_cell_and_settings_per_cell(tmp_path):
    out = tmp_path / "grid"
    result = oemtwin("sweep", "smoke", "--repeats", "2", "--set", "stage.max_speed_mm_s=2,5",
                     "--set", "oems.count=1,2", "--set", "time_limit_s=60", "--out", str(out))
    assert result.returncode == 0, result.stderr
    cells = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert cells == [f"stage.max_speed_mm_s={v}__oems.count={n}__time_limit_s=60"
                     for v in (2, 5) for n in (1, 2)]
    assert result.stdout == (out / "summary.md").read_text()
    rows = (out / "summary.csv").read_text().splitlines()
    assert rows[0].startswith("stage.max_speed_mm_s,oems.count,time_limit_s,runs,failed_runs,")
    assert [r.split(",")[:5] for r in rows[1:]] == [[v, n, "60", "2", "0"] for v in ("2", "5")
                                                     for n in ("1", "2")]
    for cell in cells:
        settings = json.loads((out / cell / "cell.json").read_text())["settings"]
        for seed in (0, 1):
            record = json.loads((out / cell / f"seed-{seed:04d}" / "result.json").read_text())
            assert len(record["oems"]) == settings["oems.count"]
            assert record["sim_time_s"] <= 60
        assert "stage.max_speed_mm_s=" in (out / cell / "table.md").read_text().splitlines()[0]

    a, b = out / cells[1], out / cells[3]  # two OEMs: stage at 2 and at 5 mm/s
    compared = oemtwin("compare", str(a), str(b))
    assert compared.returncode == 0, compared.stderr
    times = [[json.loads((c / f"seed-{s:04d}" / "result.json").read_text())["metrics"]["time_s"]
              for s in (0, 1)] for c in (a, b)]
    row = next(line for line in compared.stdout.splitlines() if line.startswith("| Time (s) |"))
    difference = sum(times[1]) / 2 - sum(times[0]) / 2
    assert f"{difference:+.4g}" in row
    p = stats.mannwhitneyu(times[1], times[0], alternative="two-sided").pvalue
    assert row.rstrip(" |").endswith(f"{p:.3g}")
    assert "the same seeds" in compared.stdout
    refused = oemtwin("compare", str(out), str(a))
    assert refused.returncode == 2 and "a grid sweep; name one of its cells" in refused.stderr
    pictures = oemtwin("plot", str(out))
    assert pictures.returncode == 0, pictures.stderr
    names = sorted(line.rsplit("/", 1)[1] for line in pictures.stdout.split())
    assert names == ["against_stage_max_speed_mm_s.png", "against_stage_max_speed_mm_s.svg",
                     "distributions.png", "distributions.svg"]
    for name in ("distributions.png", "against_stage_max_speed_mm_s.png"):
        image = cv2.imread(str(out / "plots" / name))
        assert image is not None and image.shape[1] > 1000 and image.std() > 20, name
    other = oemtwin("sweep", "smoke", "--repeats", "2", "--set", "oems.count=1", "--out", str(out))
    assert other.returncode == 2 and "holds a sweep of another settings" in other.stderr


@pytest.mark.parametrize("spec, message", [
    ("stage.max_sped=1", "stage.max_sped: unknown key; did you mean 'stage.max_speed_mm_s'?"),
    ("oems.count=2,zero", "oems.count: Input should be a valid integer"),
    ("oems.count=0", "oems.count: Input should be greater than or equal to 1"),
    ("oems.count", "expected KEY=VALUE"),
    ("oems.count=1,1", "a value given twice"),
    ("oems.count.x=1", "oems.count is a value, not a table"),
])
def test_a_bad_setting_is_one_line_and_nothing_is_written(tmp_path, spec, message):
    out = tmp_path / "sweep"
    result = oemtwin("sweep", "smoke", "--repeats", "2", "--set", spec, "--out", str(out))
    assert result.returncode == 2
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_run_takes_set_with_one_value(tmp_path):
    out = tmp_path / "run"
    result = oemtwin("run", "smoke", "--set", "oems.count=1", "--set", "targets.count=1",
                     "--set", "time_limit_s=30", "--out", str(out), "--quiet")
    assert result.returncode == 0, result.stderr
    record = json.loads((out / "result.json").read_text())
    assert len(record["oems"]) == 1 and record["targets"]["count"] == 1
    assert record["sim_time_s"] <= 30
    two = oemtwin("run", "smoke", "--set", "oems.count=1,2", "--out", str(tmp_path / "x"))
    assert two.returncode == 2 and "run takes one value" in two.stderr


def test_runs_that_raise_are_recorded_failed_and_the_sweep_goes_on(tmp_path, capsys):
    from scenarios import load_scenario
    from twin.executors import LocalProcesses
    from twin.grid import with_overrides
    from twin.sweep import run_sweep

    scenario = with_overrides(load_scenario("smoke"), {
        "pathfinding.planner": "tests.raising_planner:Raises"})
    out = tmp_path / "failing"
    report = run_sweep(scenario, 2, out, executor=LocalProcesses(2), progress=True)
    assert report.failed == 2 and report.ran == 2
    err = capsys.readouterr().err
    assert "2/2" in err and "failed 2" in err  # the progress bar
    for seed in (0, 1):
        failed = json.loads((out / f"seed-{seed:04d}" / "failed.json").read_text())
        assert failed["error"] == "RuntimeError: this planner always raises"
        assert "raising_planner.py" in failed["detail"]
    assert (out / "table.md").read_text().startswith("| Avg. per experiment (x0, 2 failed) |")
    assert report.markdown == (out / "table.md").read_text()
    # the failed runs are tried again by the next sweep of the same directory
    again = run_sweep(scenario, 2, out, executor=LocalProcesses(2), progress=False)
    assert again.ran == 2 and again.reused == 0


def test_the_command_line_names_each_failed_run_and_exits_1(tmp_path):
    out = tmp_path / "failing"
    result = oemtwin("sweep", "smoke", "--set", "pathfinding.planner=tests.raising_planner:Raises",
                     "--repeats", "2", "--quiet", "--out", str(out))
    assert result.returncode == 1
    for seed in (0, 1):
        run_dir = out / "pathfinding.planner=tests.raising_planner_Raises" / f"seed-{seed:04d}"
        assert (run_dir / "failed.json").is_file()
        assert (f"oemtwin: {run_dir} failed: RuntimeError: this planner always raises"
                in result.stderr)


class KillsItsReader:
    """Unpickled in the run's process, it kills that process (as the OOM killer would)."""

    def __reduce__(self):
        return os.system, ("kill -9 $PPID",)


@pytest.mark.parametrize("how", ["fresh interpreter", "forked from the fork server"])
def test_a_process_that_dies_is_a_failed_run_not_a_crash(how):
    from twin.sweep_worker import RunTask, run_in_forked_process, run_in_fresh_process

    run = run_in_fresh_process if how == "fresh interpreter" else run_in_forked_process
    outcome = run(RunTask(KillsItsReader(), 0))
    assert outcome.failed and outcome.files == {}
    assert outcome.error == "the run's process killed by SIGKILL"


class ExitsWithStatus3:
    """Unpickled in the run's process, it ends that process at once with status 3."""

    def __reduce__(self):
        return os._exit, (3,)


def test_runs_forked_from_threads_side_by_side_each_report_their_own_exit_status():
    """A sweep starts and joins its forked runs from a thread a job; multiprocessing's
    processes are not thread-safe there (CPython gh-130895: a run's status read by two
    threads at once came out as 255 for about one process in ten)."""
    from concurrent.futures import ThreadPoolExecutor

    from twin.sweep_worker import RunTask, run_in_forked_process

    with ThreadPoolExecutor(4) as pool:
        outcomes = list(pool.map(run_in_forked_process,
                                 [RunTask(ExitsWithStatus3(), seed) for seed in range(120)]))
    errors = [outcome.error for outcome in outcomes]
    assert errors == ["the run's process exited with status 3"] * 120


def _running(pid: int) -> bool:
    """Whether process ``pid`` exists and has not ended (a zombie has)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


_REQUESTER = """
import sys
from tests.long_run import NotesItsPidAndSleeps
from twin.sweep_worker import RunTask, run_in_forked_process, run_in_fresh_process
run = run_in_fresh_process if sys.argv[1] == "fresh interpreter" else run_in_forked_process
run(RunTask(NotesItsPidAndSleeps(sys.argv[2]), 0))
"""


@pytest.mark.parametrize("how", ["fresh interpreter", "forked from the fork server"])
def test_a_run_ends_when_the_process_that_asked_for_it_is_killed(how, tmp_path):
    """A sweep killed with SIGKILL leaves no run computing: a forked run's parent, the fork
    server, outlives the sweep while that run holds the server's pipe, so the run watches the
    sweep itself."""
    marker = tmp_path / "pid"
    requester = subprocess.Popen([sys.executable, "-c", _REQUESTER, how, str(marker)])
    try:
        deadline = time.monotonic() + 60
        while not (marker.exists() and marker.read_text()) and time.monotonic() < deadline:
            time.sleep(0.05)
        run_pid = int(marker.read_text())
        assert _running(run_pid)
    finally:
        requester.kill()
        requester.wait()
    deadline = time.monotonic() + 5
    while _running(run_pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _running(run_pid), f"the run's process {run_pid} outlived its sweep"


def test_a_forked_run_gives_a_fresh_interpreter_s_bytes():
    from scenarios import load_scenario
    from twin.sweep_worker import RunTask, run_in_forked_process, run_in_fresh_process

    task = RunTask(load_scenario("smoke"), 3)
    forked, fresh = run_in_forked_process(task), run_in_fresh_process(task)
    assert not forked.failed and not fresh.failed
    def record(outcome):  # timing.json holds wall times
        return {name: data for name, data in outcome.files.items() if name != "timing.json"}

    assert record(forked) == record(fresh)
    assert {"result.json", "events.jsonl", "trajectories.csv", "timing.json"} <= set(forked.files)


def test_confidence_intervals_and_comparisons_are_scipys():
    values = [96.0, 100.0, 91.0, 100.0, 98.0]
    low, high = mean_ci(values)
    mean, _std = mean_std(values)
    expected = stats.t.interval(0.95, len(values) - 1, loc=mean, scale=stats.sem(values))
    assert (low, high) == pytest.approx(expected)
    assert mean_ci([1.0]) is None
    a, b = [1.0, 2.0, 3.0, 4.0], [3.0, 5.0, 6.0, 8.0]
    c = compare_samples(a, b)
    assert c.difference == pytest.approx(3.0)
    welch = stats.ttest_ind(b, a, equal_var=False).confidence_interval(0.95)
    assert c.ci == pytest.approx((welch.low, welch.high))
    assert c.p_value == pytest.approx(stats.mannwhitneyu(b, a, alternative="two-sided").pvalue)
    same = compare_samples([100.0] * 3, [100.0] * 3)
    assert same.ci == (0.0, 0.0) and same.p_value == 1.0
    # a table's interval stays within what the metric can be
    from analysis.metrics import FAILURE_CAUSES
    from analysis.table import table_rows

    runs = [{"task_success_rate": v, "task_failure_rate": 100 - v,
             "failure_rates": dict.fromkeys(FAILURE_CAUSES, 0.0),
             "pathfinding_success_rate": 100.0, "displacement_mm": 1.0, "time_s": 10.0,
             "speed_of_oems_mm_s": 0.1, "speed_per_oem_mm_s": 0.1} for v in (100.0, 90.0, 100.0)]
    rows = {row.label: row for row in table_rows(runs)}
    assert rows["Task success rate (%)"].ci[1] == 100.0
    assert rows["Task failure rate (%)"].ci[0] == 0.0
