"""Exact permutation tests over training seeds (floor 1 / C(n1 + n2, n1))."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.statistics._common import (
    Alternative,
    _as_sample,
    _check_alternative,
    _check_n_resamples,
)


@dataclass(frozen=True)
class PermutationResult:
    """Outcome of :func:`permutation_test`.

    Attributes:
        statistic: observed ``mean(a) - mean(b)``.
        pvalue: probability, under exchangeability, of a statistic at least as extreme in the
            direction of ``alternative``.
        n_partitions: partitions the p-value was computed over: all ``C(n1 + n2, n1)`` when
            ``exact``, otherwise the number of random permutations drawn.
        exact: True when every partition was enumerated.
        alternative: "less", "greater" or "two-sided".

    Example:
        >>> r = permutation_test([1, 2, 3, 4, 5], [6, 7, 8], alternative="less")
        >>> r.exact, r.n_partitions, r.pvalue == r.floor == 1 / 56
        (True, 56, True)
    """

    statistic: float
    pvalue: float
    n_partitions: int
    exact: bool
    alternative: str

    @property
    def floor(self) -> float:
        """Smallest p-value this test could have produced (one-sided): ``1 / C(n1 + n2, n1)``
        when exact, ``1 / (n_resamples + 1)`` for Monte Carlo."""
        return 1.0 / self.n_partitions if self.exact else 1.0 / (self.n_partitions + 1)


def _pvalues_from_counts(
    n_le: int, n_ge: int, n_total: int, alternative: str, exact: bool
) -> float:
    # Monte Carlo counts the observed partition once more (it is a valid draw under H0), which
    # keeps the estimate conservative and never 0; scipy.stats.permutation_test does the same.
    adj = 0 if exact else 1
    p_less = (n_le + adj) / (n_total + adj)
    p_greater = (n_ge + adj) / (n_total + adj)
    if alternative == "less":
        return float(p_less)
    if alternative == "greater":
        return float(p_greater)
    # Two-sided = twice the smaller one-sided p, capped at 1 by definition (as in scipy), so
    # the cap is part of the test, not a clamp of a bad value.
    return float(min(1.0, 2.0 * min(p_less, p_greater)))


def permutation_test(
    a: Any,
    b: Any,
    alternative: Alternative = "two-sided",
    max_exact: int = 200_000,
    n_resamples: int = 9_999,
    seed: int | None = 0,
) -> PermutationResult:
    """Permutation test of the difference of means ``mean(a) - mean(b)``.

    Under H0 the pooled values are exchangeable between the groups. When the number of ways to
    split them, ``C(n1 + n2, n1)``, is at most ``max_exact``, every split is enumerated
    (``itertools.combinations``) and the p-value is exact: the fraction of splits whose
    statistic is at least as extreme as the observed one, the observed split included, so the
    smallest possible one-sided p-value is ``1 / C(n1 + n2, n1)`` (0.05 for 3 vs 3, 1/56 for
    5 vs 3). Above ``max_exact``, ``n_resamples`` random splits are drawn with a seeded
    generator and ``p = (count + 1) / (n_resamples + 1)``; ``result.exact`` says which happened.

    ``alternative`` is H1 for ``mean(a) - mean(b)``: "less" (a is lower, e.g. a safer method on
    J_C), "greater", or "two-sided" (twice the smaller one-sided p, at most 1, the same
    convention as ``scipy.stats.permutation_test``). Statistics equal up to floating-point
    rounding of the group sums count as ties (as extreme as observed).

    Args:
        a, b: 1-D numbers or booleans (one value per training seed in the paper's tests).
        alternative: direction of H1.
        max_exact: largest number of partitions to enumerate.
        n_resamples: random permutations when not exact.
        seed: seed of the Monte Carlo generator (unused when exact).

    Raises:
        ValueError: empty group, NaN/inf, unknown alternative, max_exact < 1, n_resamples < 1.

    Example:
        >>> permutation_test([10.0, 12.0, 11.0], [20.0, 25.0, 22.0], alternative="less").pvalue
        0.05
    """
    xa = _as_sample(a, "a")
    xb = _as_sample(b, "b")
    alternative = _check_alternative(alternative)
    max_exact = _check_n_resamples(max_exact, "max_exact")
    n_resamples = _check_n_resamples(n_resamples)

    n1, n2 = xa.size, xb.size
    n = n1 + n2
    pooled = np.concatenate([xa, xb])
    observed = float(xa.mean() - xb.mean())
    # mean(a*) - mean(b*) = sum(a*) (1/n1 + 1/n2) - sum(pooled) / n2 is increasing in sum(a*),
    # so comparing group-a sums orders partitions exactly like the statistic, with one rounding
    # scale for all of them. Sums of n1 values that are equal in exact arithmetic differ by at
    # most ~n * eps * sum|x|; this tolerance makes them ties.
    obs_sum = float(xa.sum())
    tol = 4.0 * n * np.finfo(float).eps * float(np.abs(pooled).sum())

    n_comb = math.comb(n, n1)
    if n_comb <= max_exact:
        n_le = n_ge = 0
        combos = itertools.combinations(range(n), n1)
        chunk = max(1, 2_000_000 // max(n1, 1))  # bounds memory at ~16 MB of indices
        while True:
            flat = np.fromiter(
                itertools.chain.from_iterable(itertools.islice(combos, chunk)), dtype=np.intp
            )
            if flat.size == 0:
                break
            sums = pooled[flat.reshape(-1, n1)].sum(axis=1)
            n_le += int(np.count_nonzero(sums <= obs_sum + tol))
            n_ge += int(np.count_nonzero(sums >= obs_sum - tol))
        pvalue = _pvalues_from_counts(n_le, n_ge, n_comb, alternative, exact=True)
        return PermutationResult(observed, pvalue, n_comb, True, alternative)

    rng = np.random.default_rng(seed)
    n_le = n_ge = 0
    batch = max(1, min(n_resamples, 4_000_000 // n))
    done = 0
    while done < n_resamples:
        m = min(batch, n_resamples - done)
        perm = rng.permuted(np.broadcast_to(pooled, (m, n)), axis=1)
        sums = perm[:, :n1].sum(axis=1)
        n_le += int(np.count_nonzero(sums <= obs_sum + tol))
        n_ge += int(np.count_nonzero(sums >= obs_sum - tol))
        done += m
    pvalue = _pvalues_from_counts(n_le, n_ge, n_resamples, alternative, exact=False)
    return PermutationResult(observed, pvalue, n_resamples, False, alternative)
