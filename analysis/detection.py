"""Detections scored against the truth: matching, precision, recall, pose errors (pure functions)."""

from __future__ import annotations

from typing import Any

import numpy as np


def match_detections(found_xy: np.ndarray, truth_xy: np.ndarray, gate_px: float
                     ) -> list[tuple[int, int]]:
    """One-to-one (found, truth) pairs of least total distance, each within ``gate_px``."""
    # here, not at import: scipy.optimize takes a third of a second to load, and every run
    # imports this module while only vision runs score detections
    from scipy.optimize import linear_sum_assignment

    found_xy = np.asarray(found_xy, float).reshape(-1, 2)
    truth_xy = np.asarray(truth_xy, float).reshape(-1, 2)
    if len(found_xy) == 0 or len(truth_xy) == 0:
        return []
    distance = np.linalg.norm(found_xy[:, None, :] - truth_xy[None, :, :], axis=2)
    cost = np.where(distance <= gate_px, distance, 1e9)
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if distance[r, c] <= gate_px]


def angle_error_rad(a: float, b: float) -> float:
    return float(abs(np.angle(np.exp(1j * (a - b)))))


def detection_scores(found: list[dict[str, float]], truth: list[dict[str, Any]], gate_px: float
                     ) -> dict[str, Any]:
    """Counts and errors of one frame: ``found`` and ``truth`` hold x_px, y_px, theta_rad."""
    pairs = match_detections(np.array([[f["x_px"], f["y_px"]] for f in found]),
                             np.array([[t["x_px"], t["y_px"]] for t in truth]), gate_px)
    position = [float(np.hypot(found[i]["x_px"] - truth[j]["x_px"], found[i]["y_px"] - truth[j]["y_px"]))
                for i, j in pairs]
    orientation = [angle_error_rad(found[i]["theta_rad"], truth[j]["theta_rad"]) for i, j in pairs]
    return {"true_positives": len(pairs), "false_positives": len(found) - len(pairs),
            "false_negatives": len(truth) - len(pairs), "position_errors_px": position,
            "orientation_errors_rad": orientation}


def summarise(frames: list[dict[str, Any]]) -> dict[str, float]:
    """Precision and recall (%) and median / max errors over frames of :func:`detection_scores`."""
    tp = sum(f["true_positives"] for f in frames)
    fp = sum(f["false_positives"] for f in frames)
    fn = sum(f["false_negatives"] for f in frames)
    position = [e for f in frames for e in f["position_errors_px"]]
    orientation = [e for f in frames for e in f["orientation_errors_rad"]]
    return {
        "precision": 100.0 * tp / (tp + fp) if tp + fp else 0.0,
        "recall": 100.0 * tp / (tp + fn) if tp + fn else 0.0,
        "median_position_error_px": float(np.median(position)) if position else float("nan"),
        "max_position_error_px": float(np.max(position)) if position else float("nan"),
        "median_orientation_error_deg": float(np.degrees(np.median(orientation))) if orientation else float("nan"),
        "max_orientation_error_deg": float(np.degrees(np.max(orientation))) if orientation else float("nan"),
        "oems": tp + fn,
    }
