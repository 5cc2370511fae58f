"""A drawn device (``[map] image``): the image file read as an obstacle raster."""

from __future__ import annotations

import cv2
import numpy as np

from scenarios.loader import ScenarioError
from scenarios.schema import Scenario


def map_image_obstacles(scenario: Scenario) -> np.ndarray | None:
    """The drawn device as a bool raster (True = obstacle) at the map's resolution, row 0 at
    y = 0 (the image's bottom row); None when the scenario generates its device. Raises
    ScenarioError (one line) for a file that is missing or not an image."""
    path = scenario.map_image_path()
    if path is None:
        return None
    if not path.is_file():
        raise ScenarioError(f"map.image: {path}: no such image file")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ScenarioError(f"map.image: {path}: not an image that OpenCV can read")
    m = scenario.map
    cols = round(m.width_mm * 1000 / m.resolution_um)
    rows = round(m.height_mm * 1000 / m.resolution_um)
    # nearest neighbour: a drawn wall stays a wall, however the image is scaled
    scaled = cv2.resize(image, (cols, rows), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray((scaled < 128)[::-1])
