"""Ring patterns into DMD images and back: what the twin served as an SLM relies on."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from hardware.dmd_raster import find_rings, rasterise_rings, ring_radius_px

SHAPE = (1080, 1920)


@st.composite
def pattern_sets(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, float]:
    """Up to 7 whole rings inside the DMD, centres at least 1.5 radii apart (two OEMs are
    at least their diameter apart, 1.6 pattern radii), so that rings overlap but never nest."""
    radius = draw(st.floats(40.0, 90.0))
    seed = draw(st.integers(0, 2**32 - 1))
    count = draw(st.integers(0, 7))
    rng = np.random.default_rng(seed)
    centres: list[np.ndarray] = []
    for _ in range(200):
        if len(centres) == count:
            break
        p = rng.uniform([radius + 3, radius + 3], [SHAPE[1] - radius - 3, SHAPE[0] - radius - 3])
        if all(np.hypot(*(p - q)) >= 1.5 * radius for q in centres):
            centres.append(p)
    uv = np.array(centres).reshape(-1, 2)
    return uv, rng.uniform(-np.pi, np.pi, len(uv)), radius


@settings(max_examples=150, deadline=None)
@given(pattern_sets())
def test_every_whole_ring_is_found_with_its_centre_and_orientation(patterns) -> None:
    uv, theta, radius = patterns
    image = rasterise_rings(SHAPE, uv, theta, radius)
    assert image.dtype == np.uint8 and image.shape == SHAPE
    found_uv, found_theta = find_rings(image, radius)
    assert len(found_uv) == len(uv)
    for p, t in zip(uv, theta):
        k = int(np.argmin(np.hypot(*(found_uv - p).T)))
        assert np.hypot(*(found_uv[k] - p)) <= 1.0
        assert abs(np.angle(np.exp(1j * (found_theta[k] - t)))) <= 0.15


def test_the_radius_is_measured_from_the_image() -> None:
    image = rasterise_rings(SHAPE, np.array([[400.0, 300.0], [1200.0, 700.0]]), np.zeros(2), 77.0)
    assert abs(ring_radius_px((image > 0).astype(np.uint8), 80.0) - 77.0) <= 0.6


def test_a_blank_image_and_a_spot_grid_hold_no_ring() -> None:
    assert len(find_rings(np.zeros(SHAPE, np.uint8), 80.0)[0]) == 0
    spots = np.zeros(SHAPE, np.uint8)
    spots[100::120, 100::120] = 255
    assert len(find_rings(spots, 80.0)[0]) == 0
