"""OEM detection when the camera's pixel size is not known well (an uncalibrated rig).

The detector's template and its size bounds follow the pixel size, and it finds OEMs only
within about 3 % of the true one (measured on drawn ``paper-on-device`` rigs). So the search
tries pixel sizes over ``±span`` of a guess in steps of 3 %, keeps the one that finds the most
OEMs (then the lowest mean APT error), and refines it in steps of 0.5 % over ±2 % by the same
criterion. The answer is the detections at the chosen pixel size, and that pixel size: an
estimate of the camera's, good to about 1 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenarios.oem_geometry import CogwheelGeometry
from twin.perception.detection import Detection, DetectorSettings, OemDetector

COARSE_STEP = 0.03
FINE_SPAN, FINE_STEP = 0.02, 0.005


@dataclass(frozen=True)
class ScaleSearch:
    pixel_size_um: float  # the pixel size at which the detections were made
    detections: list[Detection]
    searched_um: tuple[float, float]  # the range of pixel sizes tried


def _quality(detections: list[Detection]) -> tuple[int, float]:
    """More OEMs first, then a lower mean APT error (as a key to maximise)."""
    if not detections:
        return 0, 0.0
    return len(detections), -float(np.mean([d.score for d in detections]))


def detect_at_unknown_scale(image: np.ndarray, geometry: CogwheelGeometry, guess_um: float,
                            span: float = 0.12, bit_depth: int = 16,
                            settings: DetectorSettings | None = None) -> ScaleSearch:
    """Detections in ``image`` at the pixel size within ``guess_um * (1 ± span)`` that finds the
    most OEMs; raises ValueError for a span outside (0, 0.5)."""
    if not 0 < span < 0.5:
        raise ValueError(f"span must lie in (0, 0.5), got {span}")
    results: dict[float, list[Detection]] = {}

    def attempt(pixel_size_um: float) -> tuple[int, float]:
        key = round(pixel_size_um, 9)
        if key not in results:
            detector = OemDetector(geometry, pixel_size_um, settings, bit_depth=bit_depth)
            results[key] = detector.detect(image)
        return _quality(results[key])

    steps = int(np.floor(span / COARSE_STEP + 1e-9))
    coarse = [guess_um * (1 + COARSE_STEP * k) for k in range(-steps, steps + 1)]
    best = max(coarse, key=lambda p: (attempt(p), -abs(p - guess_um)))
    if attempt(best)[0] > 0:
        fine_steps = int(round(FINE_SPAN / FINE_STEP))
        fine = [best * (1 + FINE_STEP * k) for k in range(-fine_steps, fine_steps + 1)]
        best = max(fine, key=lambda p: (attempt(p), -abs(p - best)))
    return ScaleSearch(best, results[round(best, 9)], (coarse[0], coarse[-1]))
