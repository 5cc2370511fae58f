"""What a simulated run's camera saw, recovered by running the run again from its record.

Frames are not part of a record (a run of paper-on-device would write gigabytes), but a run is
a function of its scenario and seed: ``scenario.json`` and the seed re-run it exactly, and the
camera is snapped at the times asked for. The re-run is checked against the recorded
trajectories, so a frame never shows a run other than the recorded one.
"""

from __future__ import annotations

import gc
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from analysis.run_record import RecordError
from scenarios import Scenario, ScenarioError, scenario_sha256
from scenarios.loader import parse_scenario
from twin.run import assemble


def recorded_scenario(run_dir: Path) -> tuple[Scenario, int]:
    """(scenario, seed) of the run in ``run_dir``; raises RecordError when the record cannot be
    re-run on the twin."""
    try:
        result = json.loads((run_dir / "result.json").read_text(encoding="utf-8"))
        data = json.loads((run_dir / "scenario.json").read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise RecordError(f"{run_dir}: no {Path(str(exc.filename)).name}; runs recorded before "
                          "records held their scenario cannot be re-run") from None
    except (OSError, ValueError) as exc:
        raise RecordError(f"{run_dir}: unreadable record ({exc})") from None
    if "rig" in result:
        raise RecordError(f"{run_dir}: a run on the devices of rig {result['rig'].get('name', '?')!r}:"
                          " its camera's frames were not recorded")
    try:
        scenario = parse_scenario(data, str(run_dir / "scenario.json"))
    except ScenarioError as exc:
        raise RecordError(str(exc)) from None
    if scenario_sha256(scenario) != result.get("scenario_sha256"):
        raise RecordError(f"{run_dir}: scenario.json is not the scenario of result.json (hashes "
                          "differ): a record of another version, or edited")
    scenario._source_dir = str(run_dir)
    return scenario, int(result["seed"])


def to_8_bit(image: np.ndarray, bit_depth: int) -> np.ndarray:
    """A fixed mapping, the same for every frame: the top 8 of the camera's bits."""
    return (image >> max(0, bit_depth - 8)).astype(np.uint8) if image.dtype != np.uint8 else image


def camera_frames(run_dir: Path, times_s: np.ndarray) -> Iterator[np.ndarray]:
    """The camera's 8-bit frame at each of ``times_s`` (ascending, simulated s) of the re-run.
    Raises RecordError at the end when the re-run's trajectories differ from the record's."""
    scenario, seed = recorded_scenario(Path(run_dir))
    scheduler, rig, controller, _, _ = assemble(scenario, seed)
    assert rig is not None
    try:
        bit_depth = rig.camera.get_bit_depth()
        for t in times_s:
            ahead_s = float(t) - scheduler.now_s()
            if ahead_s > 0:
                scheduler.run(ahead_s)  # the run's limit counts from where it stands
            yield to_8_bit(rig.camera.peek().image, bit_depth)
        recorded = (Path(run_dir) / "trajectories.csv").read_text(encoding="utf-8").splitlines()[1:]
        rerun = [f"{t:.3f},{i},{x:.3f},{y:.3f},{th:.5f}"
                 for t, i, x, y, th in controller.state.trajectory_rows]
        if rerun != recorded[:len(rerun)]:
            first = next(k for k, (a, b) in enumerate(zip(rerun, recorded)) if a != b) \
                if any(a != b for a, b in zip(rerun, recorded)) else min(len(rerun), len(recorded))
            raise RecordError(f"{run_dir}: the re-run differs from the record from trajectory row "
                              f"{first + 1} on (another version of oemtwin?); no video written")
    finally:
        controller.close()
        del scheduler, rig, controller
        gc.collect()
