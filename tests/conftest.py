import gc
import math
import os
import subprocess
import sys
from importlib import resources
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import settings

from numerics.threads import blas_on_one_thread_by_default

# The suite's two xdist workers share this machine's two cores: OpenCV's thread pool in each
# would only contend for them (it took a fifth of the suite's CPU time, for no gain in wall
# time). Frames and records are the same bits at any OpenCV thread count
# (tests/test_determinism.py runs processes with one and two), so each test process and the
# processes that tests start work on one OpenCV thread (oemtwin's pytest plugin has imported
# cv2 before this file runs: hence the call besides the variable).
os.environ.setdefault("OPENCV_FOR_THREADS_NUM", "1")
cv2.setNumThreads(int(os.environ["OPENCV_FOR_THREADS_NUM"]))
# BLAS likewise, as the command line has it (numerics/threads.py): its idle threads spun for
# a twentieth of the suite's CPU time (453 -> 432 s).
blas_on_one_thread_by_default()

# The suite's property tests draw the same examples on every run (derived from each test), so
# that CI passes or fails on the code, not on the draw; `pytest --hypothesis-profile=explore`
# searches afresh. (A search once found a DEP pile-up whose OEMs overlap by 1.04 um for one
# step: see the DEP section of the README.)
settings.register_profile("reproducible", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile("reproducible")

from tests import forked_cli
from twin.registry import Movers
from twin.steering import kinematics_ticks

pytest_plugins = ["pytester"]  # in-process pytest runs of the planner kit's plugin


def oemtwin(*args, timeout=900, cwd=None, env=None, fresh=False):
    """``oemtwin ARGS`` in a process of its own (text output captured, not checked).

    The process is forked from the suite's warm fork server (``tests/forked_cli.py``: it
    saves the 1.3 to 2.5 s of an interpreter's start and imports), or is a fresh interpreter
    (``python -m twin.cli``) where a fork would differ: ``fresh=True``, or another
    environment than the suite's."""
    if fresh or forked_cli.needs_fresh_interpreter(env):
        return subprocess.run([sys.executable, "-m", "twin.cli", *map(str, args)],
                              capture_output=True, text=True, timeout=timeout, check=False,
                              cwd=cwd, env=env)
    return forked_cli.run(list(args), timeout, cwd=cwd)


MEASURED_RIG_SEED = 11  # not looked at while building the calibration


@pytest.fixture(scope="session")
def measured_rig(tmp_path_factory):
    """``oemtwin calibrate paper-on-device --seed 11``: (the command's result, the path of its
    calibration.json; rig_truth.json lies beside it). One measured rig for the tests that need
    one (a calibration is 11 to 14 s of CPU), on one xdist worker
    (:func:`pytest_collection_modifyitems`); its files are not to be changed."""
    path = tmp_path_factory.mktemp("measured-rig") / "calibration.json"
    result = oemtwin("calibrate", "paper-on-device", "--seed", MEASURED_RIG_SEED, "--out", path)
    return result, path


# Thread counts that a result must not depend on: OpenCV's pool, and OpenBLAS's (numpy's and
# the LAPACK that opencv-python bundles); both default to the machine's cores. The two calls
# whose last bits follow them run on fixed counts (numerics/threads.py), and distance maps
# avoid OpenCV's IPP path (numerics/distance.py).
ONE_THREAD = {"OPENCV_FOR_THREADS_NUM": "1", "OPENBLAS_NUM_THREADS": "1"}
TWO_THREADS = {"OPENCV_FOR_THREADS_NUM": "2", "OPENBLAS_NUM_THREADS": "2"}
DEP_PAIR_SEED = 5


@pytest.fixture(scope="session")
def dep_pair(tmp_path_factory):
    """The record folders of ``oemtwin run paper-on-device --seed 5 --time-limit-s 30``, run
    twice, each in a fresh interpreter of another hash seed and thread count (one OpenCV and
    OpenBLAS thread, then two). Each run measured its rig first: calibration.json and
    rig_truth.json are among its files, which are not to be changed."""
    base = tmp_path_factory.mktemp("dep-pair")
    for name, hash_seed, threads in (("a", "7", ONE_THREAD), ("b", "9001", TWO_THREADS)):
        subprocess.run(
            [sys.executable, "-m", "twin.cli", "run", "paper-on-device", "--seed",
             str(DEP_PAIR_SEED), "--out", str(base / name), "--time-limit-s", "30", "--quiet"],
            capture_output=True, text=True, env={**os.environ, "PYTHONHASHSEED": hash_seed,
                                                 **threads}, timeout=600, check=True)
    return base / "a", base / "b"


def python(code, *args, timeout=300):
    """``python -c CODE ARGS`` in a fresh interpreter (text output captured, not checked)."""
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          timeout=timeout, check=False)


def pytest_collection_finish(session: pytest.Session) -> None:
    """What imports and collection made (the modules, hypothesis's strategies, the items)
    lives to the end: out of the collector's way (``gc.freeze``), so that the full
    collections that the tests' runs trigger walk only what the tests made: the two workers
    spent 8.4 s in the collector over the suite, 2.8 s with this. (A realtime run unfreezes
    everything at its end, as it undoes its own freeze: only the suite's time depends on
    this.)"""
    gc.collect()
    gc.freeze()


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Tests that share a module- or session-scoped fixture of this suite run on one xdist
    worker (so that it is built once); every other test may run on either (``--dist
    loadgroup``), which keeps both workers busy to the end instead of waiting for the longest
    file. Tests joined through any shared fixture form one group."""
    group_of: dict[str, str] = {}  # fixture -> a fixture of its group (union-find)

    def root(name: str) -> str:
        while group_of[name] != name:
            name = group_of[name]
        return name

    shared_by_item = []
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        shared = [] if info is None else sorted(
            f"{item.module.__name__ if defs[-1].scope == 'module' else 'session'}.{name}"
            for name in item.fixturenames
            if (defs := info.name2fixturedefs.get(name))
            and defs[-1].scope in ("module", "session") and defs[-1].baseid.startswith("tests"))
        for name in shared:
            group_of.setdefault(name, name)
        for name in shared[1:]:
            a, b = sorted((root(shared[0]), root(name)))
            group_of[b] = a
        shared_by_item.append((item, shared))
    for item, shared in shared_by_item:
        if shared:
            item.add_marker(pytest.mark.xdist_group(root(shared[0])))


NO_POSES_OUT, NO_THETAS_OUT = np.empty((1, 0, 2)), np.empty((1, 0))  # a tick that reports no pose


class Sim:
    """A tiny harness around the kinematics kernel, one tick a step: one map, some movers."""

    def __init__(self, movers: Movers, clearance_um: np.ndarray, resolution_um: float,
                 dt_s: float = 0.002, box: np.ndarray | None = None, seed: int = 0,
                 slack_um: float = math.inf) -> None:
        self.m = movers
        self.clearance = np.ascontiguousarray(clearance_um, np.float32)
        self.res = resolution_um
        self.slack_um = slack_um  # the map's LabeledMap.lipschitz_slack_um (inf: none)
        self.dt = dt_s
        self.box = np.array([-1e9, -1e9, 1e9, 1e9]) if box is None else box
        self.draws = np.random.default_rng(seed).uniform(-1, 1, (len(movers.pos), 1, 3))
        self.rng = np.random.default_rng(seed)
        self.travelled_um = np.zeros(len(movers.pos))  # each object's path length so far

    def step(self, wander_rate: float = 0.02, wander_strength: float = 100.0) -> None:
        m = self.m
        self.draws[:] = self.rng.uniform(-1, 1, self.draws.shape)
        before_um = m.pos.copy()
        kinematics_ticks(1, self.dt, m.pos, m.theta, m.vel, m.omega, m.acc, m.a_max, m.s_max,
                         m.alpha_max, m.omega_max, m.radius, m.kind, m.enabled, m.bounded, self.box,
                         m.allow_reverse, m.paths, m.path_len, m.path_node, m.path_radius,
                         self.clearance, self.res, self.slack_um, self.draws, 0, wander_rate,
                         wander_rate * 1e3, wander_strength, NO_POSES_OUT, NO_THETAS_OUT)
        self.travelled_um += np.hypot(*(m.pos - before_um).T)


@pytest.fixture
def strict_numpy():
    old = np.seterr(all="raise")
    yield
    np.seterr(**old)


def oem_movers(xy, theta=None, limits=(400.0, 400.0, 4.0, 4.0), radius=100.0, path_radius=200.0):
    xy = np.asarray(xy, float).reshape(-1, 2)
    theta = np.zeros(len(xy)) if theta is None else np.asarray(theta, float)
    return Movers.build(xy, theta, limits, radius, path_radius, True, np.zeros((0, 2)),
                        np.zeros(0), np.zeros((0, 2)), (100.0, 100.0, 0.1, 0.1))


def wanderer_movers(xy, semi_axes, limits=(100.0, 100.0, 0.1, 0.1)):
    xy = np.asarray(xy, float).reshape(-1, 2)
    return Movers.build(np.zeros((0, 2)), np.zeros(0), (400.0, 400.0, 4.0, 4.0), 100.0, 200.0,
                        True, xy, np.zeros(len(xy)), np.asarray(semi_axes, float).reshape(-1, 2),
                        limits)


def scenario_file(tmp_path: Path, base: str, extra: str, **top: str) -> Path:
    """A built-in scenario with top-level keys replaced and TOML appended."""
    lines = []
    for line in resources.files("scenarios").joinpath(f"{base}.toml").read_text().splitlines():
        key = line.split("=")[0].strip()
        if key in top:
            line = f"{key} = {top.pop(key)}"
        lines.append(line)
    header = "".join(f"{key} = {value}\n" for key, value in top.items())
    path = tmp_path / f"{base}-fault.toml"
    path.write_text(header + "\n".join(lines) + "\n" + extra)
    return path
