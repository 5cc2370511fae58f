"""APT descriptors: counting each ring's pixels gives what the ring kernels give, and the
ring correlator gives cv2.filter2D's bits."""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components

from twin.perception import apt
from twin.perception.apt import RingCorrelator, RingCounter, apt_vector, ring_kernels
from twin.perception.detection import _clusters, _merge_boxes


@settings(max_examples=40, deadline=None)
@given(radius=st.floats(4.0, 14.0), rings=st.integers(2, 8), seed=st.integers(0, 2**31),
       density=st.floats(0.0, 1.0))
def test_ring_counts_give_the_kernels_apt_errors(radius, rings, seed, density):
    kernels = ring_kernels(radius, rings)
    half = kernels.shape[1] // 2
    rng = np.random.default_rng(seed)
    template = apt_vector((rng.random((2 * half + 1,) * 2) < 0.5).astype(np.float32), kernels)
    counter = RingCounter(kernels, template)
    mask = (rng.random((2 * half + 9, 2 * half + 7)) < density).astype(np.float32)
    window = (int(rng.integers(0, 4)), int(rng.integers(0, 4)), mask.shape[1] - int(rng.integers(0, 3)),
              mask.shape[0] - int(rng.integers(0, 3)))
    got = counter.errors(mask, window)
    padded = np.pad(mask, half)
    x0, y0, x1, y1 = window
    want = np.empty((y1 - y0, x1 - x0))
    for y in range(y0, y1):
        for x in range(x0, x1):
            patch = padded[y:y + 2 * half + 1, x:x + 2 * half + 1].astype(np.float64)
            means = (kernels.astype(np.float64) * patch).sum(axis=(1, 2))
            want[y - y0, x - x0] = np.mean((means - template) ** 2)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(radius=st.floats(3.0, 40.0), rings=st.integers(2, 8), rows=st.integers(1, 420),
       cols=st.integers(1, 420), density=st.floats(0.0, 1.0), seed=st.integers(0, 2**31),
       needed=st.floats(0.0, 1.2))
def test_the_ring_correlator_gives_filter2ds_bits(radius, rings, rows, cols, density, seed,
                                                 needed):
    # sizes past OpenCV's tile (more than one tile a side) and kernels below its DFT
    # threshold (filter2D's direct path) included
    kernels = ring_kernels(radius, rings)
    image = (np.random.default_rng(seed).random((rows, cols)) < density).astype(np.float32)
    rows_needed = int(needed * rows)
    got = RingCorrelator(kernels).means(image, rows_needed=rows_needed)
    want = np.stack([cv2.filter2D(image, cv2.CV_32F, kernel, borderType=cv2.BORDER_CONSTANT)
                     for kernel in kernels])
    assert got.dtype == np.float32 and got.shape == want.shape
    kept = min(rows_needed, rows)
    assert np.array_equal(got[:, :kept].view(np.uint32), want[:, :kept].view(np.uint32))
    assert not got[:, kept:].any()


def test_the_ring_correlator_keeps_its_kernel_spectra_for_a_few_sizes():
    correlator = RingCorrelator(ring_kernels(20.0, 8))
    rng = np.random.default_rng(3)
    for size in range(60, 400, 9):  # more DFT sizes than it keeps
        image = (rng.random((size, size + 5)) < 0.3).astype(np.float32)
        correlator.means(image)
        correlator.means(image[: size // 2])
    assert 0 < len(correlator._spectra) <= apt._SPECTRA_KEPT
    image = (rng.random((300, 200)) < 0.3).astype(np.float32)
    want = cv2.filter2D(image, cv2.CV_32F, correlator.kernels[3], borderType=cv2.BORDER_CONSTANT)
    assert np.array_equal(correlator.means(image)[3], want)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 30), reach=st.floats(0.1, 5.0), seed=st.integers(0, 2**31))
def test_blob_clusters_are_scipys_connected_components_in_its_order(n, reach, seed):
    xy = np.random.default_rng(seed).uniform(0, 10, (n, 2))
    near = np.linalg.norm(xy[:, None] - xy[None], axis=2) < reach
    count, label = connected_components(near, directed=False)
    assert _clusters(near) == [list(np.flatnonzero(label == c)) for c in range(count)]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 50), st.integers(0, 50), st.integers(1, 20), st.integers(1, 20)),
                max_size=8))
def test_merged_windows_cover_every_window_and_do_not_overlap(raw):
    boxes = [(x, y, x + w, y + h) for x, y, w, h in raw]
    merged = _merge_boxes(boxes)
    for x0, y0, x1, y1 in boxes:
        assert any(a <= x0 and b <= y0 and x1 <= c and y1 <= d for a, b, c, d in merged)
    for i, p in enumerate(merged):
        for q in merged[i + 1:]:
            assert not (p[0] < q[2] and q[0] < p[2] and p[1] < q[3] and q[1] < p[3])
