"""Image labeling (III-E1): a binary obstacle image of a brightfield frame, at the map's scale.

Bilateral filter, Laplacian, threshold of the gradient magnitude, morphological
opening, and components smaller than ``min_component_um`` dropped. Saturated glare and its rim are left free:
a scratch on the substrate is flat, only its light is bright. Works at ``scale`` of the camera resolution
(1/4: the labeled map's resolution, III-E).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from twin.perception.components import components_with_stats


@dataclass(frozen=True)
class LabelingSettings:
    scale: float = 0.25
    bilateral_diameter_px: int = 5
    bilateral_sigma_level: float = 25.0
    gradient_threshold_level: float = 10.0
    opening_px: int = 2
    # Components whose bounding box is smaller than this are dropped: cells and small
    # debris that an OEM pushes aside (the paper's "discard small connected components").
    min_component_um: float = 45.0


def label_obstacles(image: np.ndarray, bit_depth: int, pixel_size_um: float,
                    settings: LabelingSettings | None = None) -> np.ndarray:
    """uint8 0/1 obstacle image at ``settings.scale`` of ``image`` (distorted, as observed)."""
    s = settings or LabelingSettings()
    small = cv2.resize(image, None, fx=s.scale, fy=s.scale, interpolation=cv2.INTER_AREA)
    if small.dtype != np.uint8:
        small = cv2.convertScaleAbs(small, alpha=255.0 / (2**bit_depth - 1))
    smooth = cv2.bilateralFilter(small, s.bilateral_diameter_px, s.bilateral_sigma_level,
                                 s.bilateral_diameter_px)
    gradient = cv2.convertScaleAbs(cv2.Laplacian(smooth, cv2.CV_16S, ksize=3))
    binary = (gradient >= s.gradient_threshold_level).astype(np.uint8)
    # Glare carries no information about the device: its saturated core and the edge
    # around it are not obstacles (a scratch is flat).
    glare = cv2.compare(small, 250, cv2.CMP_GE)
    if glare.any():
        binary[cv2.dilate(glare, np.ones((5, 5), np.uint8)) > 0] = 0
    kernel = np.ones((s.opening_px, s.opening_px), np.uint8)
    opened = cv2.morphologyEx(binary, cv2.MORPH_OPEN, kernel)
    _count, labels, stats, _ = components_with_stats(opened)
    extent_px = np.maximum(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    pixel_um = pixel_size_um / s.scale
    keep = extent_px * pixel_um >= s.min_component_um
    keep[0] = False  # the background
    return keep[labels].astype(np.uint8)
