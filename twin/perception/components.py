"""Connected components of a binary frame, with their statistics."""

from __future__ import annotations

import cv2
import numpy as np


def components_with_stats(binary: np.ndarray) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """``cv2.connectedComponentsWithStats(binary, connectivity=8)``: the same labels, stats and
    centroids (labels run in raster order whatever the algorithm), by Grana's block-based
    scan, which gathers the statistics about 2.7x faster than OpenCV's default here
    (``bench/perception_speed.py``)."""
    count, labels, stats, centroids = cv2.connectedComponentsWithStatsWithAlgorithm(
        binary, 8, cv2.CV_32S, cv2.CCL_GRANA)
    return int(count), labels, stats, centroids
