"""The loop's map M in a run record: ``map.png`` (its static obstacles, 1 = obstacle, row 0 at
y = 0) and ``map.json`` (resolution, targets, drop-off and parking areas, parking slots, the
camera's field and the projector's operating space), so that a run can be drawn from its
record alone (``oemtwin plot``, ``oemtwin video``). Map frame, micrometres."""

from __future__ import annotations

import json
from typing import Any

import cv2
import numpy as np

from analysis.run_record import MAP_SCHEMA


def map_files(state: Any) -> dict[str, str | bytes]:
    """``map.png`` and ``map.json`` of a prepared loop state; nothing when the loop never got
    as far as its map (a run that a fault ended during set-up)."""
    if not getattr(state, "ready", False):
        return {}
    harvest = state.harvest
    ok, png = cv2.imencode(".png", state.map.obstacles.astype(np.uint8))
    assert ok
    rounded = lambda values: [[round(float(v), 3) for v in row] for row in np.atleast_2d(values)]
    description = {
        "schema": MAP_SCHEMA,
        "resolution_um": state.map.resolution_um,
        "size_um": [round(v, 3) for v in state.map.size_um],
        "targets_um": rounded(harvest.targets_xy) if len(harvest.targets_xy) else [],
        "dropoff_um": [round(v, 3) for v in harvest.dropoff.as_tuple()],
        "parking_um": [round(v, 3) for v in harvest.parking.as_tuple()],
        "parking_slots_um": rounded(harvest.slots) if len(harvest.slots) else [],
        "camera_field_um": [round(v, 3) for v in state.calibration.field_um()],
        "operating_half_um": [round(state.space.half_width_um, 3),
                              round(state.space.half_height_um, 3)],
        "oem_radius_um": state.oem_radius_um,
        "pattern_radius_um": state.scenario.oems.pattern_diameter_um / 2,
    }
    return {"map.png": png.tobytes(),
            "map.json": json.dumps(description, indent=2, sort_keys=True) + "\n"}
