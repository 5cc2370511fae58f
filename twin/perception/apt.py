"""APT descriptors (III-E2): the mean of a binary image over concentric annuli of equal area.

An APT vector is rotation invariant: the template's comes from the OEM's body
drawn from its geometry, a candidate's from its blobs, and their mean-squared
difference scores a position as the OEM's centre. :func:`ring_kernels` gives
the annuli as normalised kernels (for convolution over a large area);
:class:`RingCounter` scores a small window of positions by counting the
image's pixels in each annulus, which is exact (integer counts) and, on a
window of a few hundred positions, several times faster than the kernels'
matrix product.
"""

from __future__ import annotations

import cv2
import numpy as np

from numerics.compiled import cached_njit


def ring_kernels(radius_px: float, rings: int) -> np.ndarray:
    """(rings, k, k) float32 kernels: each annulus of equal area, normalised to a mean."""
    half = int(np.ceil(radius_px))
    yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
    r = np.hypot(xx, yy)
    edges = radius_px * np.sqrt(np.arange(rings + 1) / rings)
    kernels = np.zeros((rings, 2 * half + 1, 2 * half + 1), np.float32)
    for k in range(rings):
        ring = (r >= edges[k]) & (r < edges[k + 1])
        kernels[k][ring] = 1.0 / max(int(ring.sum()), 1)
    return kernels


def apt_vector(mask: np.ndarray, kernels: np.ndarray) -> np.ndarray:
    """The APT vector of a square mask centred on its middle pixel (same size as the kernels)."""
    size = kernels.shape[1]
    pad = max(size - min(mask.shape), 0) // 2 + 1
    mask = cv2.copyMakeBorder(mask, pad, pad, pad, pad, cv2.BORDER_CONSTANT, 0)
    h, w = mask.shape
    y0, x0 = (h - size) // 2, (w - size) // 2
    window = mask[y0:y0 + size, x0:x0 + size].astype(np.float32)
    return (kernels * window[None]).sum(axis=(1, 2))


class RingCounter:
    """The annuli of :func:`ring_kernels` as a table: squared pixel distance -> annulus."""

    def __init__(self, kernels: np.ndarray, template_apt: np.ndarray) -> None:
        rings, size, _ = kernels.shape
        half = size // 2
        yy, xx = np.mgrid[-half:half + 1, -half:half + 1]
        squared = (xx**2 + yy**2).ravel()
        ring_of = np.full(int(squared.max()) + 1, -1, np.int64)
        for k in range(rings):
            ring_of[squared[kernels[k].ravel() > 0]] = k
        self.half_px = half
        self.ring_of_squared = ring_of
        self.ring_pixels = np.array([(kernels[k] > 0).sum() for k in range(rings)], np.float64)
        self.template_apt = np.asarray(template_apt, np.float64)

    def errors(self, mask: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
        """The APT MSE against the template at each position of ``window`` (x0, y0, x1, y1)
        of a binary ``mask`` (outside it: 0), float32 (y1 - y0, x1 - x0)."""
        x0, y0, x1, y1 = window
        return _window_errors(np.ascontiguousarray(mask != 0), x0, y0, x1, y1, self.half_px,
                              self.ring_of_squared, self.ring_pixels, self.template_apt)


@cached_njit(nogil=True)
def _window_errors(mask: np.ndarray, x0: int, y0: int, x1: int, y1: int, half: int,
                   ring_of: np.ndarray, ring_pixels: np.ndarray, template: np.ndarray
                   ) -> np.ndarray:
    h, w = mask.shape
    # the mask's pixels within reach of the window, once
    qx0, qy0 = max(x0 - half, 0), max(y0 - half, 0)
    qx1, qy1 = min(x1 + half, w), min(y1 + half, h)
    ones_x = np.empty((qy1 - qy0) * (qx1 - qx0), np.int64)
    ones_y = np.empty_like(ones_x)
    n = 0
    for qy in range(qy0, qy1):
        for qx in range(qx0, qx1):
            if mask[qy, qx]:
                ones_x[n], ones_y[n] = qx, qy
                n += 1
    rings = len(ring_pixels)
    counts = np.zeros(rings, np.int64)
    errors = np.empty((y1 - y0, x1 - x0), np.float32)
    for py in range(y0, y1):
        for px in range(x0, x1):
            counts[:] = 0
            for k in range(n):
                dx, dy = ones_x[k] - px, ones_y[k] - py
                if -half <= dx <= half and -half <= dy <= half:
                    ring = ring_of[dx * dx + dy * dy]
                    if ring >= 0:
                        counts[ring] += 1
            total = 0.0
            for ring in range(rings):
                d = counts[ring] / ring_pixels[ring] - template[ring]
                total += d * d
            errors[py - y0, px - x0] = total / rings
    return errors
