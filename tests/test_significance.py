"""Welch's t-test (the report's stars) against SciPy's, and its degenerate cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchrl_gofar.reports.significance import student_t_sf, welch_t_test

stats = pytest.importorskip("scipy.stats")


@pytest.mark.parametrize("df", [0.7, 1.0, 2.5, 4.0, 17.3, 250.0, 1e5])
@pytest.mark.parametrize("t", [-3.0, -0.2, 0.0, 0.5, 2.0, 8.0, 60.0])
def test_student_t_survival_matches_scipy(t, df):
    expected = stats.t.sf(t, df)
    assert student_t_sf(t, df) == pytest.approx(expected, rel=1e-9, abs=1e-300)


def test_welch_matches_scipy_on_random_summaries():
    rng = np.random.default_rng(0)
    for _ in range(300):
        m1, m2 = rng.uniform(-1, 1, 2)
        s1, s2 = rng.uniform(1e-3, 1, 2)
        n1, n2 = rng.integers(2, 12, 2)
        ours = welch_t_test(m1, s1, int(n1), m2, s2, int(n2))
        ref = stats.ttest_ind_from_stats(m1, s1, n1, m2, s2, n2, equal_var=False)
        assert ours.t == pytest.approx(ref.statistic, rel=1e-10)
        assert ours.p == pytest.approx(ref.pvalue, rel=1e-8, abs=1e-14)


def test_welch_on_raw_seed_values_equals_scipy_on_the_samples():
    a = np.array([0.89, 0.88, 0.90])
    b = np.array([0.38, 0.52, 0.25])
    ours = welch_t_test(a.mean(), a.std(ddof=1), 3, b.mean(), b.std(ddof=1), 3)
    ref = stats.ttest_ind(a, b, equal_var=False)
    assert ours.p == pytest.approx(ref.pvalue, rel=1e-9)
    assert ours.p < 0.05


def test_degenerate_cases():
    assert math.isnan(welch_t_test(0.5, 0.1, 1, 0.4, 0.1, 3).p)  # one seed: no variance
    assert welch_t_test(1.0, 0.0, 3, 0.9, 0.0, 3).p == 0.0  # constant, different
    assert welch_t_test(1.0, 0.0, 3, 1.0, 0.0, 3).p == 1.0  # constant, equal
    with pytest.raises(ValueError, match="non-negative"):
        welch_t_test(1.0, -0.1, 3, 1.0, 0.1, 3)
    with pytest.raises(ValueError, match="df must be positive"):
        student_t_sf(1.0, 0.0)
