"""The True pixels of a 2-D mask, drawn by index as ``np.nonzero`` lists them.

``np.nonzero`` of a 2-D mask builds a row and a column array through a slow
multi-index loop (0.44 s for a 6000 x 6000 mask of 70 % free pixels); the flat
indices (``np.flatnonzero``, 0.03 s) hold the same pixels in the same order, and a
draw needs only its own pixel's row and column.
"""

from __future__ import annotations

import numpy as np


class MaskPixels:
    """Pixel k of ``mask`` is (rows[k], cols[k]) of ``np.nonzero(mask)``, without those arrays."""

    def __init__(self, mask: np.ndarray) -> None:
        if mask.ndim != 2:
            raise ValueError(f"a mask must be 2-D, got shape {mask.shape}")
        self._width = mask.shape[1]
        self._flat = np.flatnonzero(mask)

    def __len__(self) -> int:
        return len(self._flat)

    def row_col(self, k: int) -> tuple[int, int]:
        """(row, column) of the k-th True pixel in raster order."""
        row, col = divmod(int(self._flat[k]), self._width)
        return row, col
