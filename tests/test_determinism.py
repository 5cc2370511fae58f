"""Same scenario and seed: byte-identical result.json across processes and hash seeds."""

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

FILES = ("result.json", "events.jsonl", "trajectories.csv")


def run(out: Path, seed: int, hash_seed: str) -> subprocess.CompletedProcess:
    """``oemtwin run smoke --seed SEED`` in a fresh interpreter of this hash seed."""
    env = {**os.environ, "PYTHONHASHSEED": hash_seed}
    return subprocess.run(
        [sys.executable, "-m", "twin.cli", "run", "smoke", "--seed", str(seed), "--out", str(out),
         "--quiet"],
        capture_output=True, text=True, env=env, timeout=600, check=True)


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """Records of smoke seed 0 (hash seeds 1 and 4242) and seed 1 (hash seed 1), each run in
    a fresh interpreter."""
    base = tmp_path_factory.mktemp("runs")
    a, b, c = base / "a", base / "b", base / "c"
    first = run(a, 0, "1")
    run(b, 0, "4242")
    run(c, 1, "1")
    return a, b, c, first


def test_same_seed_gives_identical_records(records):
    a, b, _, _ = records
    for name in FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_another_seed_gives_another_result(records):
    a, _, c, _ = records
    assert (a / "result.json").read_bytes() != (c / "result.json").read_bytes()


def test_a_run_leaves_no_ompl_leak_lines_on_stderr(records):
    assert "leaked" not in records[3].stderr


def test_timing_is_kept_out_of_the_result(records):
    a = records[0]
    text = (a / "result.json").read_text()
    assert "wall" not in text
    assert (a / "timing.json").exists()


# The bytes of `oemtwin run smoke --seed 0` (to its end at 52.125 s). A change that alters
# them alters what the simulation computes: say why in its commit and re-measure the README's
# tables, then record the new hashes here. (Speed work must leave them alone.)
SMOKE_SEED_0_SHA256 = {
    "result.json": "444b711f6bf173456882c916e747b6c052f5b81ecb6e9d959eed1c301ea31f87",
    "events.jsonl": "bbcb4a1db2aadd01722fa1d66ed70e7350d549694f978bc071d1749b3bc5a9c3",
    "trajectories.csv": "f62a4eec69db13e19990d7f2dc8c38c16cde2ab349f152d5f51b3c9c55f1fc81",
}


def test_smoke_seed_0_gives_the_recorded_bytes(records):
    seed_0 = records[0]
    digests = {name: hashlib.sha256((seed_0 / name).read_bytes()).hexdigest()
               for name in SMOKE_SEED_0_SHA256}
    assert digests == SMOKE_SEED_0_SHA256


def test_dep_physics_runs_are_byte_identical_across_processes_and_thread_counts(dep_pair):
    # paper-on-device draws its rig and measures it first: the calibration is part of the run
    # (seed 5: without fixed thread counts its camera and stage calibrations both differ)
    a, b = dep_pair
    for name in (*FILES, "calibration.json", "rig_truth.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


@pytest.fixture(scope="module")
def snapshots(tmp_path_factory):
    """`oemtwin snap paper-on-device --seed 1 --time 10` in two processes of other hash seeds and
    thread counts, the loop given the rig's true calibration: that a measured calibration is
    the same in any process is the DEP test's above (calibration.json compared), and two
    measurements more would double these snaps' time for no other code."""
    from tests.conftest import ONE_THREAD, TWO_THREADS, scenario_file

    base = tmp_path_factory.mktemp("snaps")
    scenario = scenario_file(base, "paper-on-device", "", calibration='"truth"')
    results = []
    for name, hash_seed, threads in (("a", "3", TWO_THREADS), ("b", "77", ONE_THREAD)):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed, **threads}
        results.append(subprocess.run(
            [sys.executable, "-m", "twin.cli", "snap", str(scenario), "--seed", "1", "--time",
             "10", "--out", str(base / name)], capture_output=True, text=True, env=env, timeout=600,
            check=False))
    return base / "a", base / "b", results


def test_snap_writes_a_16_bit_frame_and_its_truth(snapshots):
    import cv2

    out, _, (result, _) = snapshots
    assert result.returncode == 0, result.stderr
    frame = cv2.imread(str(out / "frame.tif"), cv2.IMREAD_UNCHANGED)
    assert frame.dtype.name == "uint16" and frame.shape == (2048, 2048)
    truth = json.loads((out / "truth.json").read_text())
    assert truth["t_s"] == 10.0 and truth["seed"] == 1
    assert {"stage_um", "optics", "oems", "debris", "cells"} <= set(truth)
    assert {"camera_matrix", "dist_coeffs", "pixel_size_um"} <= set(truth["optics"])
    oem = truth["oems"][0]
    assert {"id", "x_px", "y_px", "theta_rad", "x_um", "y_um"} <= set(oem)
    assert 0 <= oem["x_px"] < 2048 and 0 <= oem["y_px"] < 2048


def test_snapshots_are_byte_identical_across_processes_and_thread_counts(snapshots):
    a, b, results = snapshots
    assert all(result.returncode == 0 for result in results), [r.stderr for r in results]
    for name in ("frame.tif", "truth.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_a_run_looked_at_on_the_way_gives_the_record_of_a_run_from_the_start(tmp_path):
    """run_scenario(assembled=...) goes on from where an assembled run stands: stopping at a
    time that is no module's tick (7.3 s) and going on changes no byte of the record."""
    from scenarios import load_scenario
    from twin.run import assemble, run_scenario

    scenario = load_scenario("smoke")
    run_scenario(scenario, 0, tmp_path / "straight", time_limit_s=40.0)
    parts = assemble(scenario, 0)
    parts[0].run(7.3)
    assert parts[0].now_s() == 7.3
    run_scenario(scenario, 0, tmp_path / "paused", time_limit_s=40.0, assembled=parts)
    del parts
    for name in (*FILES, "map.json"):
        assert (tmp_path / "straight" / name).read_bytes() == \
            (tmp_path / "paused" / name).read_bytes(), name
