"""Bivariate polynomials in graded order (1, x, y, x^2, xy, y^2, x^3, ...), for fits in calibration."""

from __future__ import annotations

import numpy as np


def terms(x: np.ndarray, y: np.ndarray, degree: int) -> np.ndarray:
    """The monomials x^(d-j) y^j for d = 0..degree, j = 0..d, stacked on a last axis."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    # Each power once (the same operations as x ** (d - j) * y ** j term by term, fewer calls).
    xs = np.stack([x**k for k in range(degree + 1)], axis=-1)
    ys = np.stack([y**k for k in range(degree + 1)], axis=-1)
    x_power, y_power = _exponents(degree)
    # C order: a product with it must round as the term-by-term stack's did.
    return np.ascontiguousarray(xs[..., x_power] * ys[..., y_power])


def _exponents(degree: int) -> tuple[list[int], list[int]]:
    pairs = [(d - j, j) for d in range(degree + 1) for j in range(d + 1)]
    return [a for a, _ in pairs], [b for _, b in pairs]


def evaluate(coefficients: np.ndarray, x: np.ndarray, y: np.ndarray, degree: int,
             groups: np.ndarray | None = None) -> np.ndarray:
    """The polynomials (terms, k) at the points (n,) -> (n, k). ``groups``: row counts of
    consecutive sets of points, each multiplied on its own. BLAS rounds a product's rows
    differently with how many rows it multiplies at once, and a run's results must not depend
    on how many of its ticks were computed together. (A stack of equal sets multiplies as one
    call: numpy multiplies a stack matrix by matrix, with the same rounding.)"""
    monomials = terms(x, y, degree)
    if groups is None:
        return monomials @ coefficients
    out = np.empty((len(monomials), coefficients.shape[1]))
    groups = np.asarray(groups, np.int64)
    if len(groups) == 0:
        return out
    # runs of consecutive sets of one size
    edges = np.flatnonzero(np.diff(groups)) + 1
    start = 0
    for run in np.split(groups, edges):
        count, sets = int(run[0]), len(run)
        rows = count * sets
        if rows:
            stacked = monomials[start:start + rows].reshape(sets, count, -1) @ coefficients
            out[start:start + rows] = stacked.reshape(rows, -1)
            start += rows
    return out


def count(degree: int) -> int:
    return (degree + 1) * (degree + 2) // 2


def fit(x: np.ndarray, y: np.ndarray, values: np.ndarray, degree: int) -> np.ndarray:
    """Least-squares coefficients (terms, ...) of ``values`` (n, ...) over points (x, y)."""
    if len(np.asarray(x)) < count(degree):
        raise ValueError(f"a degree-{degree} fit needs at least {count(degree)} points, got {len(x)}")
    coefficients, *_ = np.linalg.lstsq(terms(x, y, degree), np.asarray(values, float), rcond=None)
    return coefficients
