"""Camera frames with their ground truth: ``oemtwin snap`` and ``oemtwin dataset``."""

from __future__ import annotations

import gc
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from hardware.simulated import SimulatedRig
from scenarios import Scenario, scenario_sha256
from twin.control import Controller
from twin.engine import Scheduler
from twin.records import dumps_json, write_record
from twin.run import assemble

COCO_CATEGORIES = [{"id": 1, "name": "oem"}, {"id": 2, "name": "debris"}, {"id": 3, "name": "cell"}]


def _encode_tiff(image: np.ndarray) -> bytes:
    ok, buffer = cv2.imencode(".tif", image)
    if not ok:
        raise RuntimeError("OpenCV could not encode the frame as TIFF")
    return buffer.tobytes()


def frame_at(scenario: Scenario, seed: int, time_s: float) -> tuple[np.ndarray, dict[str, Any]]:
    """Run the loop to ``time_s`` (simulated s), snap the rig's camera; (frame, truth).

    At time 0 nothing has moved yet: the rig alone is built (no loop, no calibration).
    """
    scheduler: Scheduler | None = None
    controller: Controller | None = None
    if time_s > 0:
        scheduler, rig, controller, _, _ = assemble(scenario, seed)
        end_s = scheduler.run(time_s)
        assert rig is not None
    else:
        rig, end_s = SimulatedRig(scenario, seed, clock_s=lambda: 0.0), 0.0
    frame = rig.camera.snap()
    truth = rig.frame_truth()
    truth.update({"scenario": scenario.name, "scenario_sha256": scenario_sha256(scenario),
                  "seed": seed, "t_s": round(end_s, 6), "exposure_ms": frame.exposure_ms,
                  "bit_depth": rig.camera.get_bit_depth()})
    del scheduler, rig, controller
    gc.collect()
    return frame.image, truth


def snap(scenario: Scenario, seed: int, time_s: float, out_dir: Path) -> dict[str, Any]:
    """Write ``frame.tif`` (16-bit) and ``truth.json`` to ``out_dir``, atomically."""
    image, truth = frame_at(scenario, seed, time_s)
    write_record(Path(out_dir), {"frame.tif": _encode_tiff(image), "truth.json": dumps_json(truth)})
    return truth


def _bbox(points: np.ndarray) -> list[float]:
    x0, y0 = points.min(axis=0)
    x1, y1 = points.max(axis=0)
    return [round(float(x0), 2), round(float(y0), 2), round(float(x1 - x0), 2), round(float(y1 - y0), 2)]


def dataset(scenario: Scenario, frames: int, out_dir: Path, time_s: float = 0.0,
            first_seed: int = 0, progress: bool = True) -> dict[str, Any]:
    """``frames`` frames, one per seed from ``first_seed``, each at ``time_s``, with COCO annotations.

    Layout: ``images/frame_NNNNN.tif`` and ``annotations.json`` (COCO: images,
    annotations with bbox and polygon segmentation, categories; an OEM's
    annotation also carries its centre and aperture direction). Written atomically.
    """
    files: dict[str, str | bytes] = {}
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    for k in range(frames):
        seed = first_seed + k
        image, truth = frame_at(scenario, seed, time_s)
        radius_px = scenario.oems.outer_diameter_um / 2 / truth["optics"]["pixel_size_um"]
        name = f"images/frame_{k:05d}.tif"
        files[name] = _encode_tiff(image)
        images.append({"id": k, "file_name": name, "width": int(image.shape[1]),
                       "height": int(image.shape[0]), "seed": seed, "t_s": truth["t_s"]})
        for oem in truth["oems"]:
            centre = np.array([oem["x_px"], oem["y_px"]])
            box = np.array([centre - radius_px, centre + radius_px])
            annotations.append({"id": len(annotations) + 1, "image_id": k, "category_id": 1,
                                "bbox": _bbox(box), "area": round(float(np.pi * radius_px**2), 2),
                                "iscrowd": 0, "oem_id": oem["id"], "x_px": oem["x_px"],
                                "y_px": oem["y_px"], "theta_rad": oem["theta_rad"]})
        for category, key in ((2, "debris"), (3, "cells")):
            for body in truth[key]:
                outline = np.array(body["outline_px"])
                area = float(cv2.contourArea(outline.astype(np.float32)))
                annotations.append({"id": len(annotations) + 1, "image_id": k,
                                    "category_id": category, "bbox": _bbox(outline),
                                    "area": round(area, 2), "iscrowd": 0,
                                    "segmentation": [[v for point in body["outline_px"] for v in point]]})
        if progress:
            print(f"[{k + 1}/{frames}] seed {seed}: {len(truth['oems'])} OEMs in view",
                  file=sys.stderr, flush=True)
    files["annotations.json"] = dumps_json({
        "info": {"description": f"oemtwin synthetic brightfield frames of {scenario.name}",
                 "scenario_sha256": scenario_sha256(scenario)},
        "images": images, "annotations": annotations, "categories": COCO_CATEGORIES})
    write_record(Path(out_dir), files)
    return {"images": len(images), "annotations": len(annotations)}
