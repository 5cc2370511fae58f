"""Statistics of repeated runs: mean +- sample standard deviation (Table I), 95 % confidence
intervals of a mean, and two sweeps compared (difference, its interval, a two-sample test)."""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

CONFIDENCE = 0.95


def mean_std(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (n - 1); the deviation of one value is 0."""
    mean = sum(values) / len(values)
    if len(values) < 2:
        return mean, 0.0
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))


def mean_ci(values: list[float]) -> tuple[float, float] | None:
    """Student-t 95 % confidence interval of the mean; None for fewer than two values."""
    if len(values) < 2:
        return None
    from scipy import stats  # here, not at import: scipy.stats takes half a second to load,
    # and every run imports this module (its metrics) while only tables need intervals

    mean, std = mean_std(values)
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2, len(values) - 1)) * std / math.sqrt(len(values))
    return mean - half, mean + half


@dataclass(frozen=True)
class Comparison:
    """B against A for one metric."""

    n_a: int
    n_b: int
    mean_a: float
    mean_b: float
    difference: float  # mean B - mean A
    ci: tuple[float, float] | None  # Welch 95 % interval of the difference
    p_value: float | None  # two-sided Mann-Whitney U
    u_statistic: float | None


def compare_samples(a: list[float], b: list[float]) -> Comparison:
    """Difference of means (B - A) with Welch's 95 % interval, and a two-sided Mann-Whitney U
    test (no assumption of normality: Table-I rates are bounded and often tied)."""
    from scipy import stats  # see mean_ci

    mean_a, std_a = mean_std(a)
    mean_b, std_b = mean_std(b)
    difference = mean_b - mean_a
    ci: tuple[float, float] | None = None
    if len(a) >= 2 and len(b) >= 2:
        if std_a == 0 and std_b == 0:
            ci = (difference, difference)
        else:
            with warnings.catch_warnings():  # nearly equal samples: scipy warns, the answer holds
                warnings.simplefilter("ignore", RuntimeWarning)
                result = stats.ttest_ind(b, a, equal_var=False)
                interval = result.confidence_interval(CONFIDENCE)
            ci = (float(interval.low), float(interval.high))
    p_value = u = None
    if a and b:
        if len(set(a) | set(b)) == 1:  # every value the same: no evidence of a difference
            p_value, u = 1.0, len(a) * len(b) / 2
        else:
            test = stats.mannwhitneyu(b, a, alternative="two-sided")
            p_value, u = float(test.pvalue), float(test.statistic)
    return Comparison(len(a), len(b), mean_a, mean_b, difference, ci, p_value, u)
