"""Welch's two-sample t-test from summary statistics (the report's stars).

The paper's tables 4-6 star a method that is "a statistically significant
improvement over the second best-performing method under a 2-sample t-test".
The report does the same from each cell's mean, sample std and seed count,
with Welch's test (unequal variances: the methods' seed spreads differ a lot,
e.g. a collapsed method's 0.00 ± 0.00 next to 0.6 ± 0.2):

    t = (m1 - m2) / sqrt(s1^2/n1 + s2^2/n2)
    df = (s1^2/n1 + s2^2/n2)^2 / ((s1^2/n1)^2/(n1-1) + (s2^2/n2)^2/(n2-1))   (Welch-Satterthwaite)

and the two-sided p-value ``2 * P(T_df > |t|)`` with Student's t survival
function written through the regularised incomplete beta function,
``P(T_df > t) = I_{df/(df+t^2)}(df/2, 1/2) / 2`` for ``t >= 0``, evaluated by
its continued fraction. Pure Python (no SciPy at run time); ``tests/test_significance.py``
checks it against SciPy's ``ttest_ind_from_stats(equal_var=False)``.

>>> r = welch_t_test(0.9, 0.05, 3, 0.6, 0.1, 3)
>>> round(r.t, 3), round(r.df, 2), round(r.p, 4)
(4.648, 2.94, 0.0196)
>>> welch_t_test(0.5, 0.0, 1, 0.4, 0.1, 3).p  # one seed: no test
nan
"""

from __future__ import annotations

import math
from typing import NamedTuple

__all__ = ["SIGNIFICANCE_LEVEL", "WelchResult", "student_t_sf", "welch_t_test"]

#: two-sided level at which the report stars a cell
SIGNIFICANCE_LEVEL = 0.05

_EPS = 1e-15
_TINY = 1e-300


class WelchResult(NamedTuple):
    """Welch's statistic ``t``, its degrees of freedom ``df`` and two-sided p-value ``p``."""

    t: float
    df: float
    p: float


def _beta_continued_fraction(a: float, b: float, x: float) -> float:
    # the continued fraction of I_x(a, b) (modified Lentz); converges fast for x < (a+1)/(a+b+2)
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > _TINY else _TINY)
    h = d
    for m in range(1, 500):
        for numerator in (
            m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1)),
        ):
            d = 1.0 + numerator * d
            d = 1.0 / (d if abs(d) > _TINY else _TINY)
            c = 1.0 + numerator / c
            c = c if abs(c) > _TINY else _TINY
            h *= d * c
        if abs(d * c - 1.0) < _EPS:
            break
    return h


def _regularized_incomplete_beta(a: float, b: float, x: float) -> float:
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    )
    front = math.exp(log_front)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _beta_continued_fraction(a, b, x) / a
    # symmetry I_x(a, b) = 1 - I_{1-x}(b, a), where the fraction converges
    return 1.0 - front * _beta_continued_fraction(b, a, 1.0 - x) / b


def student_t_sf(t: float, df: float) -> float:
    """``P(T > t)`` for Student's t with ``df > 0`` degrees of freedom (real ``df`` allowed).

    >>> student_t_sf(0.0, 5.0)
    0.5
    >>> round(student_t_sf(2.015, 5.0), 4)  # the 95% one-sided quantile of t_5
    0.05
    """
    if not df > 0:
        raise ValueError(f"df must be positive, got {df}.")
    if math.isinf(t):
        return 0.0 if t > 0 else 1.0
    tail = 0.5 * _regularized_incomplete_beta(df / 2.0, 0.5, df / (df + t * t))
    return tail if t >= 0 else 1.0 - tail


def welch_t_test(
    mean1: float, std1: float, n1: int, mean2: float, std2: float, n2: int
) -> WelchResult:
    """Welch's t-test of two samples given as mean, sample std (ddof=1) and size.

    Returns NaNs when either sample has fewer than two values (no variance
    estimate). When both samples have zero variance the test is degenerate:
    ``p = 0`` if the means differ (every seed of one beats every seed of the
    other by the same margin), ``p = 1`` if they are equal.
    """
    if n1 < 2 or n2 < 2:
        return WelchResult(math.nan, math.nan, math.nan)
    if std1 < 0 or std2 < 0:
        raise ValueError(f"standard deviations must be non-negative, got {std1}, {std2}.")
    v1, v2 = std1 * std1 / n1, std2 * std2 / n2
    diff = mean1 - mean2
    if v1 + v2 == 0.0:
        if diff == 0.0:
            return WelchResult(0.0, math.nan, 1.0)
        return WelchResult(math.copysign(math.inf, diff), math.nan, 0.0)
    t = diff / math.sqrt(v1 + v2)
    df = (v1 + v2) ** 2 / (v1 * v1 / (n1 - 1) + v2 * v2 / (n2 - 1))
    return WelchResult(t, df, min(1.0, 2.0 * student_t_sf(abs(t), df)))
