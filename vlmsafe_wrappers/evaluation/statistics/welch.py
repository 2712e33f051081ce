"""Welch's unequal-variance t-test (scipy.stats.ttest_ind)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.statistics._common import (
    Alternative,
    _as_sample,
    _check_alternative,
    _stats,
)


@dataclass(frozen=True)
class WelchResult:
    """Outcome of :func:`welch_t`: t statistic, p-value, Welch-Satterthwaite degrees of freedom.

    Example:
        >>> r = welch_t([1.0, 2.0, 3.0], [4.0, 6.0, 8.0], alternative="less")
        >>> bool(r.statistic < 0 and r.pvalue < 0.05)
        True
    """

    statistic: float
    pvalue: float
    df: float
    alternative: str


def welch_t(a: Any, b: Any, alternative: Alternative = "two-sided") -> WelchResult:
    """Welch's unequal-variance t-test of ``mean(a) - mean(b)``.

    A thin wrapper of ``scipy.stats.ttest_ind(a, b, equal_var=False, alternative=...)`` that
    refuses the inputs for which scipy would silently return NaN.

    Raises:
        ValueError: a group with fewer than 2 values (no variance estimate), both groups
            constant (t is undefined; use :func:`permutation_test`), NaN/inf, unknown alternative.

    Example:
        >>> round(welch_t([1.0, 2.0, 3.0], [2.0, 3.0, 4.0]).statistic, 4)
        -1.2247
    """
    xa = _as_sample(a, "a")
    xb = _as_sample(b, "b")
    alternative = _check_alternative(alternative)
    for name, x in (("a", xa), ("b", xb)):
        if x.size < 2:
            raise ValueError(
                f"Welch's t needs at least 2 values per group for a variance; {name} has {x.size}. "
                "Use permutation_test, or collect more seeds."
            )
    if np.all(xa == xa[0]) and np.all(xb == xb[0]):
        raise ValueError(
            "Welch's t is undefined when both groups are constant (zero variance): "
            f"a is all {xa[0]!r}, b is all {xb[0]!r}. Use permutation_test instead."
        )
    res = _stats.ttest_ind(xa, xb, equal_var=False, alternative=alternative)
    return WelchResult(float(res.statistic), float(res.pvalue), float(res.df), alternative)
