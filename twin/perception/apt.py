"""APT descriptors (III-E2): the mean of a binary image over concentric annuli of equal area.

An APT vector is rotation invariant: the template's comes from the OEM's body
drawn from its geometry, a candidate's from its blobs, and their mean-squared
difference scores a position as the OEM's centre. :func:`ring_kernels` gives
the annuli as normalised kernels (for convolution over a large area);
:class:`RingCounter` scores a small window of positions by counting the
image's pixels in each annulus, which is exact (integer counts) and, on a
window of a few hundred positions, several times faster than the kernels'
matrix product. :class:`RingCorrelator` gives over a large crop what
``cv2.filter2D`` gives with each kernel, bit for bit, computing the crop's
spectrum once for all the kernels.
"""

from __future__ import annotations

import cv2
import numpy as np

from numerics.compiled import cached_njit

# OpenCV's crossCorr (imgproc/src/templmatch.cpp), which cv2.filter2D runs for a float32
# kernel of at least _DFT_MIN_AREA pixels (130 with SSE3, 50 without; below 130 filter2D
# itself is called, so both hold): tiles of at least _MIN_BLOCK_PX - k + 1 and about
# _BLOCK_SCALE kernel sizes, each correlated through double-precision DFTs of an optimal size.
_DFT_MIN_AREA = 130
_BLOCK_SCALE = 4.5
_MIN_BLOCK_PX = 256
_SPECTRA_KEPT = 12  # DFT sizes whose kernel spectra are kept (about 6 MB each at 300 x 300)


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


class RingCorrelator:
    """``cv2.filter2D(image, cv2.CV_32F, kernel, borderType=cv2.BORDER_CONSTANT)`` for each
    of the ring kernels at once, the same bits.

    filter2D correlates a large kernel by OpenCV's DFT path: it cuts the image into tiles,
    and for each tile takes the DFT of the kernel and of the tile, multiplies the spectra
    and transforms back. Done here with the same OpenCV calls on the same tiles, the
    tile's spectrum is computed once for all the kernels and each kernel's spectrum once
    for each DFT size: with eight kernels, 9 transforms a tile instead of 24. Rows past
    ``rows_needed`` are not transformed back (each output row's bits are the same either
    way). Kernels smaller than OpenCV's DFT threshold go to filter2D itself.
    """

    def __init__(self, kernels: np.ndarray) -> None:
        self.kernels = np.ascontiguousarray(kernels, np.float32)
        self._spectra: dict[tuple[int, int], list[np.ndarray]] = {}

    def means(self, image: np.ndarray, rows_needed: int | None = None) -> np.ndarray:
        """(rings, h, w) float32: each kernel's correlation with the float32 ``image``,
        zero outside it; rows from ``rows_needed`` on are left 0."""
        image = np.ascontiguousarray(image, np.float32)
        rows, cols = image.shape
        rows_needed = rows if rows_needed is None else min(max(rows_needed, 0), rows)
        rings, kh, kw = self.kernels.shape
        out = np.zeros((rings, rows, cols), np.float32)
        if kh * kw < _DFT_MIN_AREA:
            for k, kernel in enumerate(self.kernels):
                out[k] = cv2.filter2D(image, cv2.CV_32F, kernel, borderType=cv2.BORDER_CONSTANT)
            out[:, rows_needed:] = 0
            return out
        block_w = min(max(round(kw * _BLOCK_SCALE), _MIN_BLOCK_PX - kw + 1), cols)
        block_h = min(max(round(kh * _BLOCK_SCALE), _MIN_BLOCK_PX - kh + 1), rows)
        dft_w = max(cv2.getOptimalDFTSize(block_w + kw - 1), 2)
        dft_h = cv2.getOptimalDFTSize(block_h + kh - 1)
        block_w, block_h = min(dft_w - kw + 1, cols), min(dft_h - kh + 1, rows)
        spectra = self._kernel_spectra(dft_h, dft_w)
        anchor_y, anchor_x = kh // 2, kw // 2
        tile = np.zeros((dft_h, dft_w), np.float64)
        product = np.empty_like(tile)
        for top in range(0, rows_needed, block_h):
            for left in range(0, cols, block_w):
                out_h, out_w = min(block_h, rows - top), min(block_w, cols - left)
                y0, x0 = top - anchor_y, left - anchor_x  # the tile's input, kernel reach around
                y1, x1 = max(y0, 0), max(x0, 0)
                y2, x2 = min(y0 + out_h + kh - 1, rows), min(x0 + out_w + kw - 1, cols)
                tile[:] = 0
                tile[y1 - y0:y2 - y0, x1 - x0:x2 - x0] = image[y1:y2, x1:x2]
                spectrum = cv2.dft(tile, flags=0, nonzeroRows=out_h + kh - 1)
                back_rows = min(out_h, rows_needed - top)
                for k in range(rings):
                    cv2.mulSpectrums(spectrum, spectra[k], 0, product, conjB=True)
                    back = cv2.dft(product, flags=cv2.DFT_INVERSE | cv2.DFT_SCALE,
                                   nonzeroRows=back_rows)
                    out[k, top:top + back_rows, left:left + out_w] = back[:back_rows, :out_w]
        return out

    def _kernel_spectra(self, dft_h: int, dft_w: int) -> list[np.ndarray]:
        key = (dft_h, dft_w)
        spectra = self._spectra.pop(key, None)
        if spectra is None:
            _rings, kh, kw = self.kernels.shape
            spectra = []
            for kernel in self.kernels:
                padded = np.zeros((dft_h, dft_w), np.float64)
                padded[:kh, :kw] = kernel
                spectra.append(cv2.dft(padded, flags=0, nonzeroRows=kh))
            if len(self._spectra) >= _SPECTRA_KEPT:
                del self._spectra[next(iter(self._spectra))]  # the least recently used
        self._spectra[key] = spectra
        return spectra


class RingCounter:
    """The annuli of :func:`ring_kernels` as runs of pixels: in each row of the template's
    square an annulus covers one run of columns (it holds the centre's column) or two,
    so that its pixel count at a position is a few differences of the mask rows' running
    sums."""

    def __init__(self, kernels: np.ndarray, template_apt: np.ndarray) -> None:
        rings, size, _ = kernels.shape
        half = size // 2
        runs = []  # (row offset, first column offset, last column offset, annulus)
        for k in range(rings):
            for dy in range(-half, half + 1):
                columns = np.flatnonzero(kernels[k, dy + half] > 0) - half
                if not len(columns):
                    continue
                # the annulus's columns in a row: -b..-a and a..b (one run when a is 0)
                splits = np.flatnonzero(np.diff(columns) > 1)
                for run in np.split(columns, splits + 1):
                    runs.append((dy, int(run[0]), int(run[-1]), k))
        self.half_px = half
        self.runs = np.array(runs, np.int64).reshape(-1, 4)
        # an annulus without pixels (a small radius) has the kernels' mean: 0
        self.ring_pixels = np.array([max(int((kernels[k] > 0).sum()), 1) for k in range(rings)],
                                    np.float64)
        self.template_apt = np.asarray(template_apt, np.float64)

    def errors(self, mask: np.ndarray, window: tuple[int, int, int, int]) -> np.ndarray:
        """The APT MSE against the template at each position of ``window`` (x0, y0, x1, y1)
        of a binary ``mask`` (outside it: 0), float32 (y1 - y0, x1 - x0)."""
        x0, y0, x1, y1 = window
        if not (0 <= x0 <= x1 <= mask.shape[1] and 0 <= y0 <= y1 <= mask.shape[0]):
            raise ValueError(f"window {window} does not lie within the mask {mask.shape}")
        return _window_errors(np.ascontiguousarray(mask != 0), x0, y0, x1, y1, self.runs,
                              self.half_px, self.ring_pixels, self.template_apt)


@cached_njit(nogil=True)
def _window_errors(mask: np.ndarray, x0: int, y0: int, x1: int, y1: int, runs: np.ndarray,
                   half: int, ring_pixels: np.ndarray, template: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    # running[y, x]: the ones left of column x in row y of the mask padded by ``half`` zeros
    running = np.zeros((h + 2 * half, w + 2 * half + 1), np.int32)
    for y in range(h):
        for x in range(w):
            running[y + half, x + half + 1] = mask[y, x]
    for y in range(half, h + half):
        for x in range(1, w + 2 * half + 1):
            running[y, x] += running[y, x - 1]
    rings = len(ring_pixels)
    rows, cols = y1 - y0, x1 - x0
    counts = np.zeros((rings, rows, cols), np.int32)
    for r in range(len(runs)):
        dy, first, last, ring = runs[r, 0], runs[r, 1], runs[r, 2], runs[r, 3]
        for py in range(rows):
            row = running[y0 + py + dy + half]
            base_first, base_last = x0 + half + first, x0 + half + last + 1
            out = counts[ring, py]
            for px in range(cols):
                out[px] += row[base_last + px] - row[base_first + px]
    errors = np.empty((rows, cols), np.float32)
    for py in range(rows):
        for px in range(cols):
            total = 0.0
            for ring in range(rings):
                d = counts[ring, py, px] / ring_pixels[ring] - template[ring]
                total += d * d
            errors[py, px] = total / rings
    return errors
