"""``oemtwin detect``: OEMs in one brightfield frame, or over a data set scored as COCO scores.

On one image it prints one JSON object per OEM found. On a directory that holds
``annotations.json`` (as ``oemtwin dataset`` writes it) it detects in every image, writes
the detections in COCO results format and prints COCO AP, AP50, AP75 and AR (boxes, and
keypoints for the direction) beside the project's own precision, recall and pose errors.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from scenarios import Scenario, load_scenario
from scenarios.oem_geometry import CogwheelGeometry
from scenarios.schema import central
from twin.perception.detection import Detection, DetectorSettings, OemDetector

EXIT_BAD_INPUT = 2


class FrameError(ValueError):
    """An image that the detector cannot take; the message is one line naming it."""


def read_frame(path: Path, scenario: Scenario) -> tuple[np.ndarray, int]:
    """(a single-channel frame of the scenario's camera, its bit depth); FrameError if not."""
    import cv2

    if not path.is_file():
        raise FrameError(f"{path}: no such image file")
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise FrameError(f"{path}: not an image that OpenCV can read")
    optics = scenario.optics
    expected = (optics.sensor_height_px, optics.sensor_width_px)
    if image.ndim != 2:
        raise FrameError(f"{path}: a {image.shape[2]}-channel image; the detector needs a "
                         "single-channel brightfield frame")
    if image.shape != expected:
        raise FrameError(f"{path}: {image.shape[1]} x {image.shape[0]} px, but scenario "
                         f"{scenario.name!r} has a {expected[1]} x {expected[0]} px camera")
    if image.dtype not in (np.uint8, np.uint16):
        raise FrameError(f"{path}: {image.dtype} pixels; expected 8- or 16-bit")
    return image, 8 if image.dtype == np.uint8 else optics.bit_depth


_DEFAULT_SETTINGS = DetectorSettings()


def confidence(detection: Detection, settings: DetectorSettings = _DEFAULT_SETTINGS) -> float:
    """A detection's score for ranking, in [0, 1]: 1 at a perfect APT match, 0 at the cut-off."""
    return max(0.0, 1.0 - detection.score / settings.t_apt_d)


def _detect_frame(image: np.ndarray, bit_depth: int, scenario: Scenario,
                  pixel_size_um: float | None) -> tuple[list[Detection], float, str]:
    """(detections, the pixel size used, how it was found)."""
    geometry = CogwheelGeometry.from_config(scenario.oems)
    if pixel_size_um is not None:
        return (OemDetector(geometry, pixel_size_um, bit_depth=bit_depth).detect(image),
                pixel_size_um, "calibration")
    from twin.perception.scale_search import detect_at_unknown_scale

    search = detect_at_unknown_scale(image, geometry, central(scenario.optics.pixel_size_um),
                                     bit_depth=bit_depth)
    low, high = search.searched_um
    how = (f"no calibration: pixel size {search.pixel_size_um:.4f} um found (searched "
           f"{low:.3f}-{high:.3f} um)")
    return search.detections, search.pixel_size_um, how


def run(path: Path, scenario_name: str, calibration_path: Path | None,
        out: Path | None) -> int:
    """The command; bad input exits 2 with one line on stderr and writes nothing."""
    scenario = load_scenario(scenario_name)
    pixel_size_um = None
    if calibration_path is not None:
        from twin.calibration.file import read_calibration

        pixel_size_um = read_calibration(calibration_path)[1].pixel_size_um
    try:
        if path.is_dir():
            return _score_dataset(path, scenario, pixel_size_um, out)
        if out is not None:
            raise FrameError("--out names the detections file of a data set; on one image the "
                             "detections go to stdout")
        image, bit_depth = read_frame(path, scenario)
    except FrameError as exc:
        print(f"oemtwin: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    detections, _, how = _detect_frame(image, bit_depth, scenario, pixel_size_um)
    if calibration_path is None:
        print(f"oemtwin: {how}", file=sys.stderr)
    print(json.dumps([d.as_dict() for d in detections], indent=2))
    return 0


def _read_dataset(directory: Path) -> dict[str, Any]:
    path = directory / "annotations.json"
    if not path.is_file():
        raise FrameError(f"{directory}: a directory without annotations.json; give an image, "
                         "or a data set that oemtwin dataset wrote")
    try:
        dataset = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FrameError(f"{path}: not a readable JSON file: {exc}") from None
    if not isinstance(dataset, dict) or not {"images", "annotations", "categories"} <= set(dataset):
        raise FrameError(f"{path}: not a COCO data set (needs images, annotations, categories)")
    return dataset


def _score_dataset(directory: Path, scenario: Scenario, pixel_size_um: float | None,
                   out: Path | None) -> int:
    from analysis.coco_eval import OEM_CATEGORY_ID, coco_results, coco_scores
    from analysis.detection import detection_scores, summarise
    from twin.records import dumps_json, write_text_atomic

    dataset = _read_dataset(directory)
    out = out if out is not None else directory / "detections.json"
    radius_um = scenario.oems.outer_diameter_um / 2
    results: list[dict[str, Any]] = []
    frames = []
    images = sorted(dataset["images"], key=lambda image: image["id"])
    for k, entry in enumerate(images):
        image, bit_depth = read_frame(directory / entry["file_name"], scenario)
        detections, used_um, _ = _detect_frame(image, bit_depth, scenario, pixel_size_um)
        found = [d.as_dict() | {"confidence": confidence(d)} for d in detections]
        results += coco_results(entry["id"], found, radius_um / used_um)
        truth = [a for a in dataset["annotations"]
                 if a["image_id"] == entry["id"] and a["category_id"] == OEM_CATEGORY_ID]
        # gate: an OEM's radius at the frame's true pixel size, if the data set knows it
        gate_px = radius_um / entry.get("pixel_size_um", used_um)
        frames.append(detection_scores(found, truth, gate_px))
        print(f"[{k + 1}/{len(images)}] {entry['file_name']}: {len(found)} OEMs found, "
              f"{len(truth)} labelled", file=sys.stderr, flush=True)
    write_text_atomic(out, dumps_json(results))
    own = summarise(frames)
    report = {"frames": len(images), "detections": len(results), "results_file": str(out),
              "coco": coco_scores(dataset, results),
              # NaN (no OEM matched) is not JSON: null
              "oemtwin": {key: None if math.isnan(value) else round(value, 4)
                          for key, value in own.items()}}
    print(json.dumps(report, indent=2))
    return 0
