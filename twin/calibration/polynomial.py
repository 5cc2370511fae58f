"""Bivariate polynomials in graded order (1, x, y, x^2, xy, y^2, x^3, ...), for fits in calibration."""

from __future__ import annotations

import numpy as np


def terms(x: np.ndarray, y: np.ndarray, degree: int) -> np.ndarray:
    """The monomials x^(d-j) y^j for d = 0..degree, j = 0..d, stacked on a last axis."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    return np.stack([x ** (d - j) * y**j for d in range(degree + 1) for j in range(d + 1)], axis=-1)


def count(degree: int) -> int:
    return (degree + 1) * (degree + 2) // 2


def fit(x: np.ndarray, y: np.ndarray, values: np.ndarray, degree: int) -> np.ndarray:
    """Least-squares coefficients (terms, ...) of ``values`` (n, ...) over points (x, y)."""
    if len(np.asarray(x)) < count(degree):
        raise ValueError(f"a degree-{degree} fit needs at least {count(degree)} points, got {len(x)}")
    coefficients, *_ = np.linalg.lstsq(terms(x, y, degree), np.asarray(values, float), rcond=None)
    return coefficients
