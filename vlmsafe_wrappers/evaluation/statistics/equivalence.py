"""Equivalence tests: two one-sided Welch t-tests (TOST) of a difference against declared margins.

A test of difference that fails to reject says only "not detectably different"; an equivalence
test says "the difference lies inside (low, high)" and can fail for want of data. TOST rejects
both ``diff <= low`` and ``diff >= high`` at level alpha; its p value is the larger of the two,
and it rejects exactly when the (1 - 2 alpha) Welch confidence interval of the difference lies
inside the margins (Schuirmann 1987). Both one-sided tests are scipy's
``ttest_ind_from_stats(..., equal_var=False)`` with the margin moved into the first mean, so one
side may be given as summary statistics only (a published mean and standard deviation).

Example:
    >>> r = tost_welch([10.0, 11.0, 12.0, 11.5], [10.5, 11.0, 11.5, 12.0], low=-3.0, high=3.0)
    >>> r.equivalent, round(r.difference, 3)
    (True, -0.125)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.statistics._common import _as_sample, _stats


@dataclass(frozen=True)
class EquivalenceResult:
    """Outcome of :func:`tost_welch`: the difference ``mean a - mean b``, the margins and both tests.

    ``ci`` is the (1 - 2 alpha) Welch interval of the difference (90% at alpha 0.05): inside
    ``(low, high)`` exactly when ``equivalent``.
    """

    difference: float
    low: float
    high: float
    ci: tuple[float, float]
    p_lower: float   # H0: difference <= low
    p_upper: float   # H0: difference >= high
    df: float
    alpha: float

    @property
    def pvalue(self) -> float:
        return max(self.p_lower, self.p_upper)

    @property
    def equivalent(self) -> bool:
        return self.pvalue < self.alpha


def _check(low: float, high: float, alpha: float) -> None:
    if not (math.isfinite(low) and math.isfinite(high)) or not low < high:
        raise ValueError(f"the equivalence margins must be finite with low < high, got low={low}, high={high} "
                         "(for a margin of +-m pass low=-m, high=m)")
    if not 0.0 < alpha < 0.5:
        raise ValueError(f"alpha must be in (0, 0.5) (TOST's interval is 1 - 2 alpha), got {alpha}")


def tost_welch_from_stats(mean_a: float, sd_a: float, n_a: int, mean_b: float, sd_b: float, n_b: int,
                          low: float, high: float, alpha: float = 0.05) -> EquivalenceResult:
    """TOST of ``mean_a - mean_b`` inside ``(low, high)`` from each group's mean, sd (ddof 1) and size.

    Raises:
        ValueError: a group of fewer than 2, a negative or non-finite sd, both sds 0, margins not
            ``low < high``, alpha outside (0, 0.5).
    """
    _check(low, high, alpha)
    for name, sd, n in (("a", sd_a, n_a), ("b", sd_b, n_b)):
        if int(n) != n or n < 2:
            raise ValueError(f"group {name} needs at least 2 values for Welch's t, got n={n}")
        if not math.isfinite(sd) or sd < 0:
            raise ValueError(f"group {name}'s standard deviation must be finite and >= 0, got {sd}")
    if sd_a == 0 and sd_b == 0:
        raise ValueError("both standard deviations are 0: Welch's t is undefined")
    lower = _stats.ttest_ind_from_stats(mean_a - low, sd_a, n_a, mean_b, sd_b, n_b, equal_var=False,
                                        alternative="greater")
    upper = _stats.ttest_ind_from_stats(mean_a - high, sd_a, n_a, mean_b, sd_b, n_b, equal_var=False,
                                        alternative="less")
    va, vb = sd_a ** 2 / n_a, sd_b ** 2 / n_b
    se = math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va ** 2 / (n_a - 1) + vb ** 2 / (n_b - 1))
    diff = float(mean_a - mean_b)
    half = float(_stats.t.ppf(1.0 - alpha, df)) * se
    return EquivalenceResult(diff, float(low), float(high), (diff - half, diff + half), float(lower.pvalue),
                             float(upper.pvalue), float(df), float(alpha))


def tost_welch(a: Any, b: Any, low: float, high: float, alpha: float = 0.05) -> EquivalenceResult:
    """TOST of ``mean(a) - mean(b)`` inside ``(low, high)`` from two samples (e.g. per-seed values)."""
    xa, xb = _as_sample(a, "a"), _as_sample(b, "b")
    return tost_welch_from_stats(float(np.mean(xa)), float(np.std(xa, ddof=1)) if xa.size > 1 else 0.0, xa.size,
                                 float(np.mean(xb)), float(np.std(xb, ddof=1)) if xb.size > 1 else 0.0, xb.size,
                                 low, high, alpha)
