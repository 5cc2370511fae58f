"""Detections scored as detector frameworks score them: COCO AP and AR through pycocotools.

Detections come as dicts with ``x_px``, ``y_px`` (pixel centres at integers), ``theta_rad``
and a ``confidence`` in [0, 1]; ground truth is a COCO data set as ``oemtwin dataset``
writes it (OEMs with boxes, polygons and centre / aperture keypoints).
"""

from __future__ import annotations

import contextlib
import io
from typing import Any

import numpy as np
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

OEM_CATEGORY_ID = 1
# OKS sigmas of the centre and the aperture point: with COCO's OKS, 2 sigma sqrt(area) is the
# error at which a keypoint scores exp(-1/2); for a 120 px OEM that is about 5 px, ten times
# the detector's median centre error and the rim's displacement at a 5-degree heading error.
OEM_OKS_SIGMAS = (0.025, 0.025)


def coco_results(image_id: int, detections: list[dict[str, float]], radius_px: float
                 ) -> list[dict[str, Any]]:
    """One frame's detections in COCO results format: a box of the OEM's outer radius around
    its centre and the keypoints centre and aperture point (COCO's corner convention)."""
    results = []
    for d in detections:
        x, y = d["x_px"] + 0.5, d["y_px"] + 0.5
        ax, ay = x + radius_px * np.cos(d["theta_rad"]), y + radius_px * np.sin(d["theta_rad"])
        results.append({
            "image_id": image_id, "category_id": OEM_CATEGORY_ID,
            "bbox": [round(x - radius_px, 2), round(y - radius_px, 2),
                     round(2 * radius_px, 2), round(2 * radius_px, 2)],
            "keypoints": [round(x, 3), round(y, 3), 2, round(float(ax), 3), round(float(ay), 3), 2],
            "score": round(float(d["confidence"]), 6)})
    return results


def _ground_truth(dataset: dict[str, Any]) -> COCO:
    coco = COCO()
    coco.dataset = dataset
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        coco.createIndex()
    return coco


def coco_scores(dataset: dict[str, Any], results: list[dict[str, Any]]
                ) -> dict[str, dict[str, float]]:
    """COCO AP (IoU or OKS 0.50:0.95), AP50, AP75 and AR (100 detections) of the OEM category,
    for boxes and for keypoints, in percent; no detections at all score 0."""
    truth = _ground_truth(dataset)
    scores: dict[str, dict[str, float]] = {}
    for kind in ("bbox", "keypoints"):
        if not results:
            scores[kind] = {"AP": 0.0, "AP50": 0.0, "AP75": 0.0, "AR": 0.0}
            continue
        with contextlib.redirect_stdout(io.StringIO()):
            found = truth.loadRes(results)
            evaluation = COCOeval(truth, found, kind)
            evaluation.params.catIds = [OEM_CATEGORY_ID]
            evaluation.params.imgIds = sorted(truth.getImgIds())
            if kind == "keypoints":
                evaluation.params.kpt_oks_sigmas = np.array(OEM_OKS_SIGMAS)
            evaluation.evaluate()
            evaluation.accumulate()
            evaluation.summarize()
        stats = evaluation.stats  # COCO's order: AP, AP50, AP75, then by size, then AR
        ar = stats[8] if kind == "bbox" else stats[5]
        # -1 marks "no ground truth in this range"; OEMs are always there
        scores[kind] = {name: round(100 * max(float(v), 0.0), 2)
                        for name, v in (("AP", stats[0]), ("AP50", stats[1]),
                                        ("AP75", stats[2]), ("AR", ar))}
    return scores
