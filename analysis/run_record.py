"""Run records read back for drawing and comparing: a run's result, events, trajectories and
its map M (``map.png``, ``map.json``, written by ``twin/map_record.py``); a sweep's results."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

MAP_SCHEMA = "oemtwin.map/1"


class RecordError(ValueError):
    """A run directory that cannot be drawn (not a record, or one without its map); one line."""


@dataclass(frozen=True)
class RunRecord:
    """What a drawing of a run needs, read from its directory."""

    result: dict[str, Any]
    events: list[dict[str, Any]]
    trajectories: np.ndarray  # (rows, 5): t_s, oem, x_um, y_um, theta_rad
    obstacles: np.ndarray  # bool (rows, cols), row 0 at y = 0
    map: dict[str, Any]


def read_run(run_dir: Path) -> RunRecord:
    """The record in ``run_dir``; raises RecordError (one line) when it cannot be drawn."""
    run_dir = Path(run_dir)
    if not (run_dir / "result.json").is_file():
        raise RecordError(f"{run_dir}: not a run directory (no result.json)")
    if not (run_dir / "map.json").is_file():
        raise RecordError(f"{run_dir}: the record has no map (map.json); runs recorded before "
                          "maps were recorded, or whose set-up failed, cannot be drawn")
    try:
        result = json.loads((run_dir / "result.json").read_text(encoding="utf-8"))
        description = json.loads((run_dir / "map.json").read_text(encoding="utf-8"))
        events = [json.loads(line) for line in
                  (run_dir / "events.jsonl").read_text(encoding="utf-8").splitlines() if line]
    except (OSError, ValueError) as exc:
        raise RecordError(f"{run_dir}: unreadable record ({exc})") from None
    obstacles = cv2.imread(str(run_dir / "map.png"), cv2.IMREAD_UNCHANGED)
    if obstacles is None:
        raise RecordError(f"{run_dir}/map.png: not an image")
    rows = np.loadtxt(run_dir / "trajectories.csv", delimiter=",", skiprows=1, ndmin=2)
    return RunRecord(result, events, rows.reshape(-1, 5), obstacles.astype(bool), description)


def sweep_results(sweep_dir: Path) -> list[dict[str, Any]]:
    """The complete run results under a sweep or cell directory (its ``seed-*`` directories),
    in seed order."""
    results = []
    for run_dir in sorted(Path(sweep_dir).glob("seed-*")):
        try:
            results.append(json.loads((run_dir / "result.json").read_text(encoding="utf-8")))
        except (OSError, ValueError):
            continue
    return results
