"""Labelled synthetic frames that detector frameworks load as they are: ``oemtwin dataset``.

COCO (``annotations.json``, read by pycocotools as the reference API): every annotation has a
polygon ``segmentation`` clipped to the frame, its ``area``, a ``bbox`` that bounds it and
``iscrowd``; OEMs are also COCO keypoints (centre, aperture point). COCO geometry puts (0, 0)
at the top-left corner of the top-left pixel, so a pixel's centre is at +0.5; the extra
fields ``x_px``, ``y_px`` (and the frame truth) keep the pixel-centre convention.

Ultralytics YOLO (``--labels yolo`` for segments, ``yolo-pose`` for OEMs with keypoints):
``images/{train,val}/``, ``labels/{train,val}/`` (one ``.txt`` an image) and ``data.yaml``.

Images: ``tiff16`` is the camera's frame as it is; ``png8`` maps a level v of a b-bit
camera to round(255 v / (2^b - 1)), the same for every frame, so frames stay comparable.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import shapely

from scenarios import Scenario, scenario_sha256
from twin.records import dumps_json, write_record
from twin.snapshot import encode_image, frame_at

ImageFormat = Literal["tiff16", "png8"]
Labels = Literal["coco", "yolo", "yolo-pose"]
IMAGE_FORMATS: tuple[ImageFormat, ...] = ("tiff16", "png8")
LABELS: tuple[Labels, ...] = ("coco", "yolo", "yolo-pose")

OEM_KEYPOINTS = ["centre", "aperture"]
COCO_CATEGORIES: list[dict[str, Any]] = [
    {"id": 1, "name": "oem", "supercategory": "microrobot", "keypoints": OEM_KEYPOINTS,
     "skeleton": [[1, 2]]},
    {"id": 2, "name": "debris", "supercategory": "particle"},
    {"id": 3, "name": "cell", "supercategory": "particle"},
]
# YOLO class indices: the COCO categories in order, from 0
YOLO_NAMES = {category["id"] - 1: category["name"] for category in COCO_CATEGORIES}
_LICENCE = {"id": 1, "name": "MIT (synthetic frames made by oemtwin)",
            "url": "https://opensource.org/licenses/MIT"}


@dataclass(frozen=True)
class Region:
    """An object's visible part in COCO pixels: polygons (x0, y0, x1, y1, ...), area, box."""

    polygons: list[list[float]]
    area_px2: float
    bbox: list[float]  # x, y, width, height

    def largest(self) -> list[float]:
        return max(self.polygons, key=lambda p: abs(_shoelace(np.reshape(p, (-1, 2)))))


def _shoelace(points: np.ndarray) -> float:
    x, y = points[:, 0], points[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def visible_region(outline_px: Sequence[Sequence[float]], width_px: int, height_px: int
                   ) -> Region | None:
    """The part of an outline (pixel-centre convention) inside the frame, or None if none is."""
    corners = np.asarray(outline_px, float) + 0.5  # to COCO's corner convention
    shape = shapely.make_valid(shapely.Polygon(corners))
    visible = shape.intersection(shapely.box(0.0, 0.0, float(width_px), float(height_px)))
    pieces = [g for g in getattr(visible, "geoms", [visible])
              if isinstance(g, shapely.Polygon) and g.area > 0]
    if not pieces:
        return None
    polygons = [[round(float(v), 2) for xy in np.asarray(p.exterior.coords)[:-1] for v in xy]
                for p in pieces]
    x0, y0, x1, y1 = shapely.MultiPolygon(pieces).bounds
    return Region(polygons, round(float(sum(p.area for p in pieces)), 2),
                  [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)])


def oem_keypoints(oem: dict[str, Any], width_px: int, height_px: int) -> list[float]:
    """COCO keypoints (x, y, v) of centre and aperture point; v = 2 in the frame, else all 0."""
    values: list[float] = []
    for u, v in ((oem["x_px"], oem["y_px"]), tuple(oem["aperture_px"])):
        x, y = u + 0.5, v + 0.5
        inside = 0 <= x < width_px and 0 <= y < height_px
        values += [round(x, 3), round(y, 3), 2] if inside else [0, 0, 0]
    return values


def png8(image: np.ndarray, bit_depth: int) -> np.ndarray:
    """The fixed 8-bit mapping of a ``bit_depth``-bit frame: round(255 v / (2^b - 1))."""
    scale = 255.0 / (2**bit_depth - 1)
    return np.clip(np.rint(image.astype(np.float64) * scale), 0, 255).astype(np.uint8)


def in_validation(k: int, val_share: float) -> bool:
    """Whether frame ``k`` (counted from the first seed) is in the validation split: the
    frames where floor(k * share) steps, spread evenly (every fifth at 0.2)."""
    return int((k + 1) * val_share) > int(k * val_share)


def _yolo_segment(category_id: int, region: Region, width_px: int, height_px: int) -> str:
    points = np.reshape(region.largest(), (-1, 2)) / (width_px, height_px)
    return " ".join([str(category_id - 1)] + [f"{v:.6f}" for v in points.ravel()])


def _yolo_pose(region: Region, keypoints: list[float], width_px: int, height_px: int) -> str:
    x, y, w, h = region.bbox
    box = [(x + w / 2) / width_px, (y + h / 2) / height_px, w / width_px, h / height_px]
    points: list[str] = []
    for k in range(0, len(keypoints), 3):
        u, v, seen = keypoints[k:k + 3]
        points += [f"{u / width_px:.6f}", f"{v / height_px:.6f}", str(int(seen))]
    return " ".join(["0"] + [f"{value:.6f}" for value in box] + points)


def _data_yaml(root: Path, labels: Labels, scenario: Scenario, seeds: tuple[int, int]) -> str:
    names = {0: "oem"} if labels == "yolo-pose" else YOLO_NAMES
    kind = "pose" if labels == "yolo-pose" else "segment"
    lines = [f"# Ultralytics YOLO data set ({kind} labels) written by oemtwin: scenario "
             + f"{scenario.name}, seeds {seeds[0]}-{seeds[1]}",
             "# the root is absolute: Ultralytics resolves a relative one against its "
             + "datasets_dir setting; edit it if the folder moves",
             f"path: {json.dumps(str(root.resolve()))}",
             "train: images/train", "val: images/val", "names:"]
    lines += [f"  {k}: {name}" for k, name in names.items()]
    if labels == "yolo-pose":
        # flipping an image left-right leaves the centre the centre and the aperture the aperture
        lines += ["kpt_shape: [2, 3]", "flip_idx: [0, 1]"]
    return "\n".join(lines) + "\n"


def dataset(scenario: Scenario, frames: int, out_dir: Path, time_s: float = 0.0,
            first_seed: int = 0, image_format: ImageFormat = "tiff16", labels: Labels = "coco",
            val_share: float = 0.2, progress: bool = True) -> dict[str, int]:
    """``frames`` frames, one a seed from ``first_seed``, each at ``time_s``; written atomically.

    Always ``annotations.json`` (COCO); with YOLO labels also the Ultralytics layout, the
    images under ``images/train`` or ``images/val`` (split by seed) for both.
    """
    files: dict[str, str | bytes] = {}
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    yolo = labels != "coco"
    extension = ".png" if image_format == "png8" else ".tif"
    for k in range(frames):
        seed = first_seed + k
        image, truth = frame_at(scenario, seed, time_s)
        height, width = image.shape
        split = "val" if in_validation(k, val_share) else "train"
        stem = f"frame_{k:05d}"
        name = f"images/{split}/{stem}{extension}" if yolo else f"images/{stem}{extension}"
        pixels = png8(image, truth["bit_depth"]) if image_format == "png8" else image
        files[name] = encode_image(pixels, extension)
        entry = {"id": k, "file_name": name, "width": width, "height": height, "license": 1,
                 "seed": seed, "t_s": truth["t_s"],
                 "pixel_size_um": truth["optics"]["pixel_size_um"]}
        images.append(entry | ({"split": split} if yolo else {}))
        label_lines: list[str] = []
        seen = [(oem, True) for oem in truth["oems"]]
        for oem, centre_in_frame in seen + [(oem, False) for oem in truth["oems_cut_by_frame"]]:
            region = visible_region(oem["outline_px"], width, height)
            if region is None:
                continue
            keypoints = oem_keypoints(oem, width, height)
            annotations.append({
                "id": len(annotations) + 1, "image_id": k, "category_id": 1,
                "segmentation": region.polygons, "area": region.area_px2, "bbox": region.bbox,
                "iscrowd": 0, "keypoints": keypoints, "num_keypoints": sum(keypoints[2::3]) // 2,
                "oem_id": oem["id"], "x_px": oem["x_px"], "y_px": oem["y_px"],
                "theta_rad": oem["theta_rad"], "damaged": oem["damaged"],
                "centre_in_frame": centre_in_frame})
            if labels == "yolo":
                label_lines.append(_yolo_segment(1, region, width, height))
            elif labels == "yolo-pose":
                label_lines.append(_yolo_pose(region, keypoints, width, height))
        for category, key in ((2, "debris"), (3, "cells")):
            for body in truth[key]:
                region = visible_region(body["outline_px"], width, height)
                if region is None:
                    continue
                annotations.append({"id": len(annotations) + 1, "image_id": k,
                                    "category_id": category, "segmentation": region.polygons,
                                    "area": region.area_px2, "bbox": region.bbox, "iscrowd": 0})
                if labels == "yolo":
                    label_lines.append(_yolo_segment(category, region, width, height))
        if yolo:  # an image without objects still gets its (empty) label file
            files[f"labels/{split}/{stem}.txt"] = "".join(line + "\n" for line in label_lines)
        if progress:
            print(f"[{k + 1}/{frames}] seed {seed}: {len(truth['oems'])} OEMs in view",
                  file=sys.stderr, flush=True)
    seeds = (first_seed, first_seed + frames - 1)
    files["annotations.json"] = dumps_json({
        "info": {"description": f"oemtwin synthetic brightfield frames of {scenario.name}",
                 "contributor": "oemtwin", "version": "1", "scenario": scenario.name,
                 "scenario_sha256": scenario_sha256(scenario), "seeds": list(seeds),
                 "t_s": time_s, "image_format": image_format,
                 "intensity_mapping": ("round(255 * v / (2^bit_depth - 1))"
                                       if image_format == "png8" else "the camera's levels"),
                 "coordinates": "COCO: (0, 0) is the top-left corner of the top-left pixel; "
                                "x_px, y_px: pixel centres at integers"},
        "licenses": [_LICENCE], "images": images, "annotations": annotations,
        "categories": COCO_CATEGORIES})
    if yolo:
        files["data.yaml"] = _data_yaml(Path(out_dir), labels, scenario, seeds)
    write_record(Path(out_dir), files)
    return {"images": len(images), "annotations": len(annotations)}
