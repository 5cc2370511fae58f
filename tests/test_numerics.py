"""Compiled sums and lengths that must round as the numpy expressions that they replace."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from numerics.pairwise import pairwise_sum
from physics.world import stable_order
from tests.conftest import oem_movers
from twin.planning.planner import path_length_um
from twin.registry import MAX_PATH_NODES


def test_pairwise_sum_rounds_as_numpy_does():
    rng = np.random.default_rng(5)
    for n in [*range(300), 1000, 1023, 4097]:
        a = rng.normal(size=n) * rng.uniform(0, 1e6, n)
        assert pairwise_sum(a) == np.add.reduce(a), n


@settings(max_examples=300, deadline=None)
@given(st.lists(st.sampled_from([0.0, 1.5, 2.0, np.inf]) | st.floats(0.0, 1e4), max_size=60))
def test_the_captures_stable_order_is_numpys_stable_argsort(gaps):
    """Patterns that reach for one OEM are served in this order (ties: in their own order)."""
    values = np.array(gaps, float)
    assert np.array_equal(stable_order(values), np.argsort(values, kind="stable"))


@settings(max_examples=200, deadline=None)
@given(st.integers(1, MAX_PATH_NODES), st.data(), st.integers(0, 2**32 - 1))
def test_the_remaining_path_length_is_path_length_um_of_the_path_ahead(nodes, data, seed):
    """What the task module reads at 8 Hz, bit for bit what ``path_length_um`` gives."""
    rng = np.random.default_rng(seed)
    m = oem_movers([[0.0, 0.0]])
    m.pos[0] = rng.uniform(0.0, 3e4, 2)
    m.set_path(0, rng.uniform(0.0, 3e4, (nodes, 2)) * 10.0 ** rng.integers(-3, 2, (nodes, 1)))
    m.path_node[0] = data.draw(st.integers(0, nodes - 1))
    assert m.remaining_um(0) == path_length_um(m.path_of(0))


def test_no_path_has_no_remaining_length():
    m = oem_movers([[5.0, 5.0]])
    assert m.remaining_um(0) == path_length_um(m.path_of(0)) == np.inf


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 40), st.integers(1, 40), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1),
       st.booleans())
def test_mask_pixels_are_numpy_nonzero_s_in_its_order(rows, cols, share, seed, strided):
    """What the placements and the roadmap's sampler draw: pixel k is np.nonzero's k-th."""
    from numerics.pixels import MaskPixels

    mask = np.random.default_rng(seed).uniform(size=(rows, cols)) < share
    if strided:  # a view, as a slice of a larger map would be
        mask = np.repeat(mask, 2, axis=1)[:, ::2]
    pixels = MaskPixels(mask)
    expected_rows, expected_cols = np.nonzero(mask)
    assert len(pixels) == len(expected_rows)
    assert [pixels.row_col(k) for k in range(len(pixels))] == \
        list(zip(expected_rows.tolist(), expected_cols.tolist()))


def _blob_mask(shape, seed, free_share=0.6, empty_columns=False):
    """A mask of smooth blobs (1 = free), like a map's; optionally with columns of free only."""
    import cv2

    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.uniform(0, 1, shape).astype(np.float32), (0, 0), 4.0)
    mask = (noise < np.quantile(noise, free_share)).astype(np.uint8)
    if empty_columns:
        mask[:, : shape[1] // 3] = 1
    return mask


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 90), st.integers(1, 90), st.floats(0.0, 1.0), st.integers(0, 2**32 - 1),
       st.booleans())
def test_the_exact_distance_transform_is_scipy_s_rounded_to_float32(rows, cols, share, seed,
                                                                     empty_columns):
    """An independent exact transform (scipy's, in double): the same float32 values; a mask
    without a zero pixel is NO_ZERO_PIXEL_PX everywhere."""
    from scipy import ndimage

    from numerics.distance import NO_ZERO_PIXEL_PX, exact_distance_to_zero_px

    rng = np.random.default_rng(seed)
    mask = (rng.uniform(0, 1, (rows, cols)) < share).astype(np.uint8)
    if empty_columns:
        mask[:, : cols // 2] = 1
    got = exact_distance_to_zero_px(mask)
    assert got.dtype == np.float32 and got.shape == mask.shape
    if mask.all():
        assert np.all(got == NO_ZERO_PIXEL_PX)
    else:
        assert np.array_equal(got, ndimage.distance_transform_edt(mask).astype(np.float32))


@pytest.mark.parametrize("shape", [(60, 70), (127, 129), (128, 128), (300, 420), (4097, 40)])
@pytest.mark.parametrize("threads", [1, 2])
def test_the_distance_transform_gives_the_same_bits_on_any_thread_count_and_memory(shape,
                                                                                    threads):
    """OpenCV's precise transform is exact only on its own path (IPP's, taken below 2^14 pixels
    or on one thread, follows the memory's alignment): distance_to_zero_px must equal the
    exact transform on both sides of each bound, at any alignment of its input."""
    import cv2

    from numerics.distance import distance_to_zero_px, exact_distance_to_zero_px

    mask = _blob_mask(shape, seed=sum(shape), empty_columns=shape[0] % 2 == 1)
    exact = exact_distance_to_zero_px(mask)
    before = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        for offset in range(0, 64, 8):
            memory = np.zeros(mask.size + 128, np.uint8)
            start = (-memory.ctypes.data) % 64 + offset
            moved = memory[start:start + mask.size].reshape(shape)
            moved[:] = mask
            assert np.array_equal(distance_to_zero_px(moved), exact), offset
    finally:
        cv2.setNumThreads(before)
