"""Properties of the stage calibration's estimators (III-C2): ZNCC sub-pixel shifts, s and theta."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.calibration.stage import fit_stage_transform, zncc_shift_px


def texture(seed: int, blur_px: float, size: int = 192) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), blur_px)


def shifted(image: np.ndarray, dx: float, dy: float) -> np.ndarray:
    h, w = image.shape
    return cv2.warpAffine(image, np.float32([[1, 0, dx], [0, 1, dy]]), (w, h),
                          flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**16), blur=st.floats(1.5, 3.0),
       dx=st.floats(-6.0, 6.0), dy=st.floats(-6.0, 6.0))
def test_zncc_recovers_known_subpixel_shifts_within_a_tenth_of_a_pixel(seed, blur, dx, dy):
    image = texture(seed, blur)
    ex, ey, peak = zncc_shift_px(image, shifted(image, dx, dy), max_shift_px=8)
    assert abs(ex - dx) <= 0.1 and abs(ey - dy) <= 0.1
    assert peak > 0.9


def test_zncc_refuses_mismatched_or_tiny_images():
    with pytest.raises(ValueError, match="same size"):
        zncc_shift_px(np.zeros((64, 64)), np.zeros((64, 65)), 4)
    with pytest.raises(ValueError, match="too small"):
        zncc_shift_px(np.zeros((20, 20)), np.zeros((20, 20)), 8)


@settings(max_examples=40, deadline=None)
@given(scale=st.floats(0.98, 1.02), theta_deg=st.floats(-5.0, 5.0), count=st.integers(3, 10),
       seed=st.integers(0, 2**16))
def test_least_squares_recovers_scale_and_rotation(scale, theta_deg, count, seed):
    rng = np.random.default_rng(seed)
    stage = rng.uniform(-800, 800, (count, 2))
    stage[0] = [600.0, 0.0]
    stage[1] = [0.0, 600.0]  # never degenerate
    theta = np.radians(theta_deg)
    c, s = np.cos(theta), np.sin(theta)
    image = scale * stage @ np.array([[c, s], [-s, c]]) + rng.normal(0, 0.05, (count, 2))
    fitted_scale, fitted_theta, rms = fit_stage_transform(stage, image)
    assert abs(fitted_scale / scale - 1) <= 1e-3
    assert abs(np.degrees(fitted_theta) - theta_deg) <= 0.05
    assert rms < 0.2


def test_degenerate_stage_moves_are_refused():
    along_x = np.array([[100.0, 0.0], [200.0, 0.0], [-50.0, 0.0]])
    with pytest.raises(ValueError, match="degenerate"):
        fit_stage_transform(along_x, along_x)
    with pytest.raises(ValueError, match="at least two"):
        fit_stage_transform(np.array([[1.0, 2.0]]), np.array([[1.0, 2.0]]))
