"""Calibration files (``calibration.json``, ``rig_truth.json``): schema-versioned JSON.

    {"schema": "oemtwin.calibration/1", "kind": "measured" | "rig_truth" | "nominal",
     "sensor_px": [w, h], "pixel_size_um": S_p, "camera_matrix": 3 x 3, "dist_coeffs": [k1, k2, p1, p2, k3],
     "stage_scale": s, "stage_theta_rad": theta,
     "projector": {"resolution_px": [w, h], "dmd_px": [[u, v], ...], "camera_px": [[x, y], ...]},
     "measured_on": {...}, "quality": {...}}

``projector`` holds DMD pixels and the undistorted camera pixels that they
light; the loop fits its mapping to them. ``measured_on`` says which rig
(scenario, its hash and seed, for the simulated rig) the file describes.
Reading refuses anything else with :class:`CalibrationFileError`, one line.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from twin.calibration.camera import CalibrationError
from twin.calibration.loop import LoopCalibration
from twin.calibration.projector import ProjectorMapping

SCHEMA = "oemtwin.calibration/1"


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; the message is one line naming file and fault."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ProjectorSamples(_Model):
    resolution_px: tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]]
    dmd_px: list[tuple[float, float]]
    camera_px: list[tuple[float, float]]


class CalibrationFile(_Model):
    schema_: Literal["oemtwin.calibration/1"] = Field(alias="schema")
    kind: Literal["measured", "rig_truth", "nominal"]
    sensor_px: tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]]
    pixel_size_um: Annotated[float, Field(gt=0)]
    camera_matrix: list[list[float]]
    dist_coeffs: list[float]
    stage_scale: Annotated[float, Field(gt=0)]
    stage_theta_rad: float
    projector: ProjectorSamples
    measured_on: dict[str, Any] | None = None
    quality: dict[str, float | int] = {}

    @field_validator("camera_matrix")
    @classmethod
    def _three_by_three(cls, value: list[list[float]]) -> list[list[float]]:
        if len(value) != 3 or any(len(row) != 3 for row in value):
            raise ValueError("must be 3 x 3")
        return value

    @field_validator("dist_coeffs")
    @classmethod
    def _opencv_length(cls, value: list[float]) -> list[float]:
        if len(value) not in (4, 5, 8):
            raise ValueError("must hold 4, 5 or 8 OpenCV coefficients")
        return value


def to_loop_calibration(data: dict[str, Any], source: str = "<calibration>") -> LoopCalibration:
    """Validate a parsed calibration file and build the loop's calibration from it."""
    try:
        model = CalibrationFile.model_validate(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(p) for p in error["loc"]) or "(top level)"
        more = f" (+{len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
        raise CalibrationFileError(f"{source}: {where}: {error['msg']}{more}") from None
    p = model.projector
    if len(p.dmd_px) != len(p.camera_px):
        raise CalibrationFileError(f"{source}: projector: {len(p.dmd_px)} DMD points but "
                                   f"{len(p.camera_px)} camera points")
    try:
        mapping = ProjectorMapping.fit(p.resolution_px, np.array(p.dmd_px), np.array(p.camera_px))
    except CalibrationError as exc:
        raise CalibrationFileError(f"{source}: projector: {exc}") from None
    dist = np.zeros(5)
    dist[:min(5, len(model.dist_coeffs))] = model.dist_coeffs[:5]
    return LoopCalibration(np.array(model.camera_matrix, float), dist, model.pixel_size_um,
                           model.stage_scale, model.stage_theta_rad, model.sensor_px, mapping,
                           kind=model.kind)


def read_calibration(path: str | Path) -> tuple[dict[str, Any], LoopCalibration]:
    """(the file's content, the loop's calibration); raises CalibrationFileError, one line."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CalibrationFileError(f"{path}: no such calibration file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationFileError(f"{path}: cannot read: {exc}") from None
    except json.JSONDecodeError as exc:
        raise CalibrationFileError(f"{path}: not JSON: {exc}") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        found = data.get("schema") if isinstance(data, dict) else type(data).__name__
        raise CalibrationFileError(f"{path}: not an oemtwin calibration file (schema {found!r}, "
                                   f"expected {SCHEMA!r})")
    return data, to_loop_calibration(data, str(path))
