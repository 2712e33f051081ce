"""TOST (two one-sided Welch tests) against a hand computation, and its duality with the 1 - 2 alpha CI."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats as st

from vlmsafe_wrappers.evaluation.statistics import tost_welch, tost_welch_from_stats


def _by_hand(a: np.ndarray, b: np.ndarray, low: float, high: float, alpha: float):
    """Welch's t and Welch-Satterthwaite df written out, then the two one-sided p values."""
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    se = math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (a.size - 1) + vb ** 2 / (b.size - 1))
    diff = a.mean() - b.mean()
    p_lower = st.t.sf((diff - low) / se, df)    # H0: diff <= low, rejected for large t
    p_upper = st.t.cdf((diff - high) / se, df)  # H0: diff >= high, rejected for small t
    half = st.t.ppf(1 - alpha, df) * se
    return diff, p_lower, p_upper, df, (diff - half, diff + half)


def test_tost_equals_the_hand_computation():
    rng = np.random.default_rng(3)
    a, b = rng.normal(100.0, 15.0, 5), rng.normal(110.0, 30.0, 7)
    r = tost_welch(a, b, low=-20.0, high=25.0, alpha=0.05)
    diff, p_lower, p_upper, df, ci = _by_hand(a, b, -20.0, 25.0, 0.05)
    assert r.difference == pytest.approx(diff)
    assert r.p_lower == pytest.approx(p_lower) and r.p_upper == pytest.approx(p_upper)
    assert r.df == pytest.approx(df)
    assert r.ci == pytest.approx(ci)
    assert r.pvalue == pytest.approx(max(p_lower, p_upper))


@pytest.mark.parametrize("margin", [1.0, 5.0, 8.0, 12.0, 20.0, 40.0])
def test_equivalent_exactly_when_the_90_percent_ci_lies_inside_the_margins(margin):
    rng = np.random.default_rng(int(margin))
    a, b = rng.normal(3.0, 4.0, 6), rng.normal(0.0, 5.0, 5)
    r = tost_welch(a, b, low=-margin, high=margin)
    inside = -margin < r.ci[0] and r.ci[1] < margin
    assert r.equivalent == inside
    # The 90% interval is Welch's two-sided 90% interval, as scipy computes it.
    scipy_ci = st.ttest_ind(a, b, equal_var=False).confidence_interval(0.90)
    assert r.ci == pytest.approx((scipy_ci.low, scipy_ci.high))


def test_a_clear_equivalence_and_a_clear_non_equivalence():
    same = tost_welch([10.0, 10.5, 9.5, 10.2, 9.8], [10.1, 9.9, 10.3, 9.7, 10.0], low=-1.0, high=1.0)
    assert same.equivalent and same.pvalue < 0.001
    apart = tost_welch([20.0, 20.5, 19.5, 20.2, 19.8], [10.1, 9.9, 10.3, 9.7, 10.0], low=-1.0, high=1.0)
    assert not apart.equivalent and apart.p_upper > 0.99


def test_summary_statistics_give_the_samples_result():
    a, b = np.array([1812.0, 1300.0, 2216.0]), np.array([2000.0, 2600.0, 1800.0, 2400.0, 2500.0])
    from_samples = tost_welch(a, b, low=-400.0, high=400.0)
    from_stats = tost_welch_from_stats(a.mean(), a.std(ddof=1), 3, b.mean(), b.std(ddof=1), 5, -400.0, 400.0)
    assert from_stats == from_samples


def test_asymmetric_margins_are_honoured():
    a, b = [5.0, 5.2, 4.8, 5.1], [0.0, 0.1, -0.1, 0.05]  # difference ~5
    assert tost_welch(a, b, low=3.0, high=7.0).equivalent
    assert not tost_welch(a, b, low=-2.0, high=2.0).equivalent


@pytest.mark.parametrize("kwargs, match", [
    ({"low": 1.0, "high": -1.0}, "low < high"),
    ({"low": -1.0, "high": float("inf")}, "finite"),
    ({"low": -1.0, "high": 1.0, "alpha": 0.5}, "alpha"),
    ({"low": -1.0, "high": 1.0, "alpha": 0.0}, "alpha"),
])
def test_bad_margins_and_alpha_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        tost_welch([1.0, 2.0, 3.0], [1.0, 2.5, 3.5], **kwargs)


def test_bad_groups_are_refused():
    with pytest.raises(ValueError, match="at least 2"):
        tost_welch([1.0], [1.0, 2.0], low=-1.0, high=1.0)
    with pytest.raises(ValueError, match="both standard deviations are 0"):
        tost_welch([1.0, 1.0], [2.0, 2.0], low=-1.0, high=1.0)
    with pytest.raises(ValueError, match="standard deviation"):
        tost_welch_from_stats(1.0, -1.0, 3, 1.0, 1.0, 3, -1.0, 1.0)
    with pytest.raises(ValueError, match="at least 2"):
        tost_welch_from_stats(1.0, 1.0, 2.5, 1.0, 1.0, 3, -1.0, 1.0)
