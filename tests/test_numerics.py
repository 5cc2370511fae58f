"""Compiled sums and lengths that must round as the numpy expressions that they replace."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from numerics.pairwise import pairwise_sum
from tests.conftest import oem_movers
from twin.planning.planner import path_length_um
from twin.registry import MAX_PATH_NODES


def test_pairwise_sum_rounds_as_numpy_does():
    rng = np.random.default_rng(5)
    for n in [*range(300), 1000, 1023, 4097]:
        a = rng.normal(size=n) * rng.uniform(0, 1e6, n)
        assert pairwise_sum(a) == np.add.reduce(a), n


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
