"""Statistics for the evaluation protocol: bootstrap CIs, exact permutation tests, Welch's t.

The paper's protocol (see ``docs/statistics.md``): every trained run is evaluated for one
deterministic episode on each held-out reset seed (10000..10019); per-episode records are reduced
to mean return J_R, mean cost J_C, violation rate (J_C > d) and catastrophe rate (J_C > 4d), each
with a 95 % percentile bootstrap CI of 5,000 resamples; methods are compared over training seeds
with pre-registered one-sided exact permutation tests (floor 1 / C(n1 + n2, n1)) and Welch's t.

Everything here is numpy + scipy; nothing imports torch or Stable-Baselines3.

Example:
    >>> from vlmsafe_wrappers.evaluation.statistics import permutation_test
    >>> permutation_test([1.0, 2.0, 3.0], [4.0, 5.0, 6.0], alternative="less").pvalue
    0.05
"""

from __future__ import annotations

import csv
import inspect
import itertools
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

try:
    import scipy.stats as _stats
except ImportError as exc:  # pragma: no cover - exercised only without scipy
    raise ImportError(
        "vlmsafe_wrappers.evaluation.statistics needs scipy. Install it with "
        "`pip install 'vlmsafe-wrappers[stats]'` (or `pip install scipy`)."
    ) from exc

__all__ = [
    "DEFAULT_CONFIDENCE",
    "DEFAULT_N_RESAMPLES",
    "EvaluationSummary",
    "GroupSummary",
    "MetricSummary",
    "PairwiseRow",
    "PairwiseTable",
    "PermutationResult",
    "WelchResult",
    "bootstrap_ci",
    "bootstrap_diff_ci",
    "pairwise_table",
    "permutation_test",
    "summarize",
    "welch_t",
    "write_summary",
]

Alternative = Literal["less", "greater", "two-sided"]
_ALTERNATIVES = ("less", "greater", "two-sided")

#: The paper's bootstrap: 95 % percentile intervals from 5,000 resamples.
DEFAULT_N_RESAMPLES = 5000
DEFAULT_CONFIDENCE = 0.95

# Metric names used by `summarize`, in report order.
_METRICS = ("J_R", "J_C", "violation_rate", "catastrophe_rate")


# --------------------------------------------------------------------------- input checks


def _as_sample(values: Any, name: str) -> np.ndarray:
    """A 1-D float array of finite values, or a ValueError that says what was wrong."""
    arr = np.asarray(values)
    if arr.dtype == object:
        raise ValueError(f"{name} must be numeric or boolean, got an object array: {values!r:.80}")
    if arr.ndim != 1:
        raise ValueError(
            f"{name} must be 1-D (one value per episode or per run), got shape {arr.shape}; "
            "flatten it or reduce it to one value per unit first."
        )
    if arr.size == 0:
        raise ValueError(f"{name} is empty; a statistic needs at least one value.")
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise ValueError(f"{name} must be numeric or boolean, got dtype {arr.dtype}.")
    arr = arr.astype(float)
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(
            f"{name} contains {int(bad.sum())} NaN/inf value(s) at index {np.flatnonzero(bad)[:10].tolist()}; "
            "remove or replace them explicitly before computing statistics."
        )
    return arr


def _is_binary(values: Any) -> bool:
    arr = np.asarray(values)
    if arr.dtype == np.bool_:
        return True
    return bool(np.isin(arr, (0, 1)).all())


def _check_confidence(confidence: float) -> float:
    if not (isinstance(confidence, (int, float, np.floating)) and 0.0 < float(confidence) < 1.0):
        raise ValueError(
            f"confidence must be strictly between 0 and 1 (e.g. 0.95 for a 95 % CI), got {confidence!r}."
        )
    return float(confidence)


def _check_n_resamples(n_resamples: int, name: str = "n_resamples") -> int:
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)) or n_resamples < 1:
        raise ValueError(f"{name} must be a positive integer (the paper uses 5000), got {n_resamples!r}.")
    return int(n_resamples)


def _check_alternative(alternative: str) -> str:
    if alternative not in _ALTERNATIVES:
        raise ValueError(
            f"alternative must be one of {_ALTERNATIVES} (the direction of H1 for mean(a) - mean(b)), "
            f"got {alternative!r}."
        )
    return alternative


def _rng_kwargs(func: Callable[..., Any], seed: int | None) -> dict[str, Any]:
    # scipy >= 1.15 takes `rng`; older versions (the package allows >= 1.11) take `random_state`.
    gen = np.random.default_rng(seed)
    if "rng" in inspect.signature(func).parameters:
        return {"rng": gen}
    return {"random_state": gen}


# --------------------------------------------------------------------------- bootstrap


def _mean_stat(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis)


def _diff_stat(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def bootstrap_ci(
    values: Any,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean.

    Resamples ``values`` with replacement ``n_resamples`` times (``scipy.stats.bootstrap`` with
    ``method="percentile"``, seeded by ``seed``) and returns the ``(1 - confidence) / 2`` and
    ``(1 + confidence) / 2`` percentiles of the resampled means. Boolean input gives a CI of the
    rate (a fraction in [0, 1]).

    A single value has no spread to resample: the CI is returned as the degenerate ``(x, x)``
    (scipy itself refuses one observation). Values that are all equal also give ``(x, x)``. Treat
    such an interval as "no uncertainty estimate", not as certainty.

    Args:
        values: 1-D numbers or booleans, one per independent unit (episode or run).
        n_resamples: bootstrap resamples (>= 1; the paper uses 5000).
        confidence: coverage in (0, 1).
        seed: seed of the resampling generator; the same seed gives the same interval.

    Raises:
        ValueError: empty input, NaN/inf, non-1-D input, confidence outside (0, 1),
            n_resamples < 1.

    Example:
        >>> low, high = bootstrap_ci([1.0, 2.0, 3.0, 4.0], n_resamples=2000, seed=0)
        >>> bool(1.0 <= low <= 2.5 <= high <= 4.0)
        True
        >>> bootstrap_ci([7.0])
        (7.0, 7.0)
    """
    x = _as_sample(values, "values")
    confidence = _check_confidence(confidence)
    n_resamples = _check_n_resamples(n_resamples)
    if x.size == 1 or np.all(x == x[0]):
        return (float(x[0]), float(x[0]))
    res = _stats.bootstrap(
        (x,),
        _mean_stat,
        n_resamples=n_resamples,
        confidence_level=confidence,
        method="percentile",
        vectorized=True,
        **_rng_kwargs(_stats.bootstrap, seed),
    )
    return (float(res.confidence_interval.low), float(res.confidence_interval.high))


def bootstrap_diff_ci(
    a: Any,
    b: Any,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
    percent_points: bool = False,
) -> tuple[float, float]:
    """Percentile bootstrap CI of ``mean(a) - mean(b)`` for two independent groups.

    Each group is resampled with replacement on its own (``scipy.stats.bootstrap`` with
    ``paired=False``), so the groups may differ in size. A group with a single value is held
    fixed (it has no spread to resample); if both are single values the CI is the degenerate
    ``(a - b, a - b)``.

    Args:
        a, b: 1-D numbers or booleans.
        n_resamples, confidence, seed: as in :func:`bootstrap_ci`.
        percent_points: report the difference of two *rates* in percentage points (x 100), the
            way the paper writes "-15 pp [-26, -5]". Both groups must then be boolean or 0/1.

    Raises:
        ValueError: as in :func:`bootstrap_ci`, or ``percent_points=True`` with non-binary data.

    Example:
        >>> baseline = [True] * 41 + [False] * 59     # 41 % catastrophe
        >>> ours = [True] * 26 + [False] * 74         # 26 % catastrophe
        >>> low, high = bootstrap_diff_ci(ours, baseline, percent_points=True)
        >>> bool(low < -15.0 < high < 0.0)
        True
    """
    if percent_points:
        for name, g in (("a", a), ("b", b)):
            if not _is_binary(g):
                raise ValueError(
                    f"percent_points=True is for rates: {name} must be boolean or 0/1, got values "
                    f"{np.unique(np.asarray(g))[:5].tolist()}...; pass percent_points=False for other metrics."
                )
    xa = _as_sample(a, "a")
    xb = _as_sample(b, "b")
    confidence = _check_confidence(confidence)
    n_resamples = _check_n_resamples(n_resamples)
    scale = 100.0 if percent_points else 1.0

    # scipy refuses one observation; a single value has no spread, so it is held fixed.
    a_fixed = xa.size == 1
    b_fixed = xb.size == 1
    if a_fixed and b_fixed:
        d = (xa[0] - xb[0]) * scale
        return (float(d), float(d))
    if a_fixed:
        # mean(a) - mean(b*) = const - mean(b*): the percentiles swap ends.
        lo, hi = bootstrap_ci(xb, n_resamples, confidence, seed)
        return (float((xa[0] - hi) * scale), float((xa[0] - lo) * scale))
    if b_fixed:
        lo, hi = bootstrap_ci(xa, n_resamples, confidence, seed)
        return (float((lo - xb[0]) * scale), float((hi - xb[0]) * scale))
    res = _stats.bootstrap(
        (xa, xb),
        _diff_stat,
        n_resamples=n_resamples,
        confidence_level=confidence,
        method="percentile",
        paired=False,
        vectorized=True,
        **_rng_kwargs(_stats.bootstrap, seed),
    )
    return (float(res.confidence_interval.low * scale), float(res.confidence_interval.high * scale))


# --------------------------------------------------------------------------- permutation test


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


# --------------------------------------------------------------------------- Welch's t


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


# --------------------------------------------------------------------------- pairwise table


@dataclass(frozen=True)
class PairwiseRow:
    """One comparison ``method_a`` vs ``method_b`` in a :class:`PairwiseTable`.

    ``mean_diff`` is ``mean(a) - mean(b)``; ``ci_low``/``ci_high`` its percentile bootstrap CI;
    ``perm_floor`` the smallest p-value the permutation test could give at these group sizes.
    ``welch_t``/``welch_p`` are NaN only when Welch's t is undefined, with the reason in
    ``note`` (they are never NaN silently).

    Example:
        >>> t = pairwise_table({"ours": [1.0, 2.0, 3.0], "base": [4.0, 5.0, 6.0]}, "J_C", "less")
        >>> row = t.rows[0]
        >>> row.method_a, row.method_b, row.mean_diff, row.perm_p
        ('ours', 'base', -3.0, 0.05)
    """

    method_a: str
    method_b: str
    n_a: int
    n_b: int
    mean_a: float
    mean_b: float
    mean_diff: float
    ci_low: float
    ci_high: float
    perm_p: float
    perm_exact: bool
    perm_floor: float
    welch_t: float
    welch_p: float
    note: str = ""


@dataclass(frozen=True)
class PairwiseTable:
    """Pairwise comparisons of one metric, as in the paper's permutation-test table.

    Example:
        >>> t = pairwise_table({"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0]}, "J_C", "less")
        >>> print(t.to_markdown().splitlines()[0])
        | method a | method b | n_a | n_b | mean a | mean b | diff (a-b) | 95% CI | perm p (less) | floor | Welch t | Welch p |
    """

    metric: str
    alternative: str
    confidence: float
    rows: tuple[PairwiseRow, ...]

    def to_dicts(self) -> list[dict[str, Any]]:
        """The rows as plain dicts (for pandas, CSV or JSON).

        Example:
            >>> t = pairwise_table({"A": [1.0, 2.0], "B": [3.0, 4.0]}, "J_R", "less")
            >>> t.to_dicts()[0]["method_a"]
            'A'
        """
        return [{"metric": self.metric, "alternative": self.alternative, **asdict(r)} for r in self.rows]

    def to_markdown(self, digits: int = 3) -> str:
        """A GitHub-flavoured markdown table; p-values at the floor are bold, as in the paper.

        Example:
            >>> t = pairwise_table({"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0]}, "J_C", "less")
            >>> "**0.05**" in t.to_markdown()
            True
        """
        pct = f"{self.confidence * 100:g}%"
        head = (
            f"| method a | method b | n_a | n_b | mean a | mean b | diff (a-b) | {pct} CI "
            f"| perm p ({self.alternative}) | floor | Welch t | Welch p |"
        )
        lines = [head, "|" + "---|" * 12]

        def f(x: float) -> str:
            return "n/a" if math.isnan(x) else f"{x:.{digits}g}"

        for r in self.rows:
            p = f"{r.perm_p:.4g}" + ("" if r.perm_exact else " (MC)")
            # Bold marks perfect separation in the direction of H1 (the paper's convention).
            if r.perm_exact and math.isclose(r.perm_p, r.perm_floor) and self.alternative != "two-sided":
                p = f"**{p}**"
            welch_p = f(r.welch_p) + (f" ({r.note})" if r.note else "")
            lines.append(
                f"| {r.method_a} | {r.method_b} | {r.n_a} | {r.n_b} | {f(r.mean_a)} | {f(r.mean_b)} "
                f"| {r.mean_diff:+.{digits}g} | [{f(r.ci_low)}, {f(r.ci_high)}] | {p} "
                f"| 1/{round(1 / r.perm_floor)} | {f(r.welch_t)} | {welch_p} |"
            )
        return "\n".join(lines)

    def to_csv(self, path: str | Path) -> Path:
        """Write the rows to a CSV file and return its path.

        Example:
            >>> import tempfile, os
            >>> t = pairwise_table({"A": [1.0, 2.0], "B": [3.0, 4.0]}, "J_R", "less")
            >>> p = t.to_csv(os.path.join(tempfile.mkdtemp(), "pairs.csv"))
            >>> p.suffix
            '.csv'
        """
        path = Path(path)
        rows = self.to_dicts()
        with path.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
            writer.writeheader()
            writer.writerows(rows)
        return path


def pairwise_table(
    groups: Mapping[str, Any],
    metric: str,
    alternative: Alternative = "two-sided",
    pairs: Sequence[tuple[str, str]] | None = None,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
    max_exact: int = 200_000,
) -> PairwiseTable:
    """Compare methods pairwise on one metric: mean difference, bootstrap CI, permutation p, Welch.

    Args:
        groups: method name -> 1-D values (in the paper: one value per training seed, e.g. each
            run's held-out J_C).
        metric: the metric's name, for the report (e.g. "J_C").
        alternative: H1 for ``mean(a) - mean(b)`` in every row; pre-register it (e.g. "less" for
            cost when ``a`` is the proposed method).
        pairs: ``(method_a, method_b)`` pairs to compare, in order. Default: every unordered
            pair, ``a`` before ``b`` in the order of ``groups``.
        n_resamples, confidence, seed: bootstrap settings of the difference CI.
        max_exact: passed to :func:`permutation_test`.

    Raises:
        ValueError: fewer than 2 methods, an unknown method in ``pairs``, a method compared with
            itself, or any input error of the underlying tests.

    Example:
        >>> t = pairwise_table({"ours": [20.1, 22.0, 23.5, 21.0, 25.0],
        ...                     "base": [40.0, 41.5, 39.0]}, "J_C", alternative="less")
        >>> round(t.rows[0].perm_p, 4)
        0.0179
    """
    if len(groups) < 2 and pairs is None:
        raise ValueError(f"pairwise_table needs at least 2 methods, got {list(groups)}.")
    data = {str(k): _as_sample(v, f"groups[{k!r}]") for k, v in groups.items()}
    alternative = _check_alternative(alternative)
    confidence = _check_confidence(confidence)
    if pairs is None:
        pairs = list(itertools.combinations(data.keys(), 2))
    rows = []
    for pair in pairs:
        if len(pair) != 2:
            raise ValueError(f"each pair must be (method_a, method_b), got {pair!r}.")
        ma, mb = str(pair[0]), str(pair[1])
        for m in (ma, mb):
            if m not in data:
                raise ValueError(f"pair {pair!r} names {m!r}, which is not in groups {list(data)}.")
        if ma == mb:
            raise ValueError(f"pair {pair!r} compares a method with itself.")
        xa, xb = data[ma], data[mb]
        lo, hi = bootstrap_diff_ci(xa, xb, n_resamples=n_resamples, confidence=confidence, seed=seed)
        perm = permutation_test(xa, xb, alternative=alternative, max_exact=max_exact, seed=seed)
        note = ""
        try:
            w = welch_t(xa, xb, alternative=alternative)
            wt, wp = w.statistic, w.pvalue
        except ValueError as exc:
            # Constant or single-seed groups are legitimate in a table (e.g. two methods that
            # never incur cost); the row says why Welch is missing instead of failing the table.
            wt = wp = float("nan")
            note = "Welch undefined: " + (
                "both groups constant" if "constant" in str(exc) else "a group has < 2 values"
            )
        rows.append(
            PairwiseRow(
                method_a=ma,
                method_b=mb,
                n_a=int(xa.size),
                n_b=int(xb.size),
                mean_a=float(xa.mean()),
                mean_b=float(xb.mean()),
                mean_diff=perm.statistic,
                ci_low=lo,
                ci_high=hi,
                perm_p=perm.pvalue,
                perm_exact=perm.exact,
                perm_floor=perm.floor,
                welch_t=wt,
                welch_p=wp,
                note=note,
            )
        )
    return PairwiseTable(metric=metric, alternative=alternative, confidence=confidence, rows=tuple(rows))


# --------------------------------------------------------------------------- episode summaries


@dataclass(frozen=True)
class MetricSummary:
    """Mean of one metric with its bootstrap CI over ``n`` episodes.

    Rates (violation, catastrophe) are fractions in [0, 1].

    Example:
        >>> MetricSummary("J_C", 12.0, 10.0, 14.0, 20).mean
        12.0
    """

    name: str
    mean: float
    ci_low: float
    ci_high: float
    n: int


@dataclass(frozen=True)
class GroupSummary:
    """J_R, J_C, violation rate and catastrophe rate of one run (or of all runs pooled).

    Example:
        >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False},
        ...                {"return": 3.0, "cost": 30.0, "violation": True, "catastrophe": False}])
        >>> s.pooled["J_R"].mean, s.pooled["violation_rate"].mean
        (2.0, 0.5)
    """

    label: str
    n_episodes: int
    metrics: Mapping[str, MetricSummary]

    def __getitem__(self, metric: str) -> MetricSummary:
        if metric not in self.metrics:
            raise KeyError(f"unknown metric {metric!r}; available: {list(self.metrics)}")
        return self.metrics[metric]

    def to_text(self, indent: str = "") -> str:
        """One line per metric: mean and its CI, for printing after an evaluation.

        Example:
            >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
            >>> print(s.pooled.to_text().splitlines()[0])
                         J_R    1.000   95% bootstrap CI [1.000, 1.000]
        """
        return "\n".join(f"{indent}{name:>16} {m.mean:8.3f}   95% bootstrap CI [{m.ci_low:.3f}, {m.ci_high:.3f}]"
                         for name, m in self.metrics.items())


@dataclass(frozen=True)
class EvaluationSummary:
    """Per-run and pooled summaries produced by :func:`summarize`.

    ``per_run`` is keyed by ``str(record["run"])`` and empty when the records have no ``run``;
    ``pooled`` treats every episode of every run as one sample.

    Example:
        >>> recs = [{"return": r, "cost": c, "violation": c > 25, "catastrophe": c > 100, "run": run}
        ...         for run in (0, 1) for r, c in ((10.0, 5.0), (12.0, 30.0))]
        >>> s = summarize(recs, n_resamples=200)
        >>> sorted(s.per_run), s.pooled.n_episodes
        (['0', '1'], 4)
    """

    per_run: Mapping[str, GroupSummary]
    pooled: GroupSummary
    confidence: float
    n_resamples: int
    seed: int | None
    cost_limit: float | None = None
    metric_names: tuple[str, ...] = field(default=_METRICS)

    def groups(self) -> list[GroupSummary]:
        """Per-run summaries in first-seen order, then the pooled one.

        Example:
            >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
            >>> [g.label for g in s.groups()]
            ['pooled']
        """
        return [*self.per_run.values(), self.pooled]

    def to_rows(self) -> list[dict[str, Any]]:
        """One flat dict per group: ``group, n_episodes, <metric>_mean, <metric>_ci_low, ...``.

        Example:
            >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
            >>> s.to_rows()[0]["J_R_mean"]
            1.0
        """
        rows = []
        for g in self.groups():
            row: dict[str, Any] = {"group": g.label, "n_episodes": g.n_episodes}
            for m in self.metric_names:
                ms = g.metrics[m]
                row[f"{m}_mean"] = ms.mean
                row[f"{m}_ci_low"] = ms.ci_low
                row[f"{m}_ci_high"] = ms.ci_high
            rows.append(row)
        return rows

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready nested dict with the settings used and every group's metrics.

        Example:
            >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
            >>> s.to_dict()["pooled"]["metrics"]["J_C"]["mean"]
            0.0
        """

        def group(g: GroupSummary) -> dict[str, Any]:
            return {
                "label": g.label,
                "n_episodes": g.n_episodes,
                "metrics": {m: asdict(g.metrics[m]) for m in self.metric_names},
            }

        return {
            "confidence": self.confidence,
            "n_resamples": self.n_resamples,
            "seed": self.seed,
            "cost_limit": self.cost_limit,
            "ci_method": "percentile bootstrap of the mean over episodes",
            "per_run": {k: group(g) for k, g in self.per_run.items()},
            "pooled": group(self.pooled),
        }


_REQUIRED_KEYS = ("return", "cost", "violation", "catastrophe")


def _as_flag(value: Any, key: str, index: int) -> bool:
    # Accept real booleans and the integers 0/1; anything else (0.5, "yes", None) is a bug
    # upstream that must not be coerced into a rate.
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ValueError(f"records[{index}][{key!r}] must be a bool (or 0/1), got {value!r}.")


def summarize(
    records: Iterable[Mapping[str, Any]],
    cost_limit: float | None = None,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
) -> EvaluationSummary:
    """Mean J_R, J_C, violation rate and catastrophe rate with bootstrap CIs, per run and pooled.

    Each record is one evaluation episode: ``return`` (J_R), ``cost`` (J_C), ``violation``
    (J_C > d) and ``catastrophe`` (J_C > 4d) as booleans (the ``CostBudget`` wrapper's last-step
    info), optionally ``run`` (e.g. the training seed). Other keys are ignored. The CIs are
    percentile bootstraps of the mean over episodes (:func:`bootstrap_ci`, same seed for every
    group). The pooled summary resamples all episodes as one sample; it does not model the
    run-level clustering.

    Args:
        records: per-episode dicts.
        cost_limit: the budget d. When given, every record's flags are checked against
            ``cost > d`` and ``cost > 4 d`` and a mismatch raises (catches records produced
            with another budget).
        n_resamples, confidence, seed: bootstrap settings (paper: 5000, 0.95).

    Raises:
        ValueError: no records, a missing key, a non-finite return/cost, a negative cost, a
            non-boolean flag, a catastrophe without a violation, some records with ``run`` and
            some without, or flags inconsistent with ``cost_limit``.

    Example:
        >>> recs = [{"return": 100.0, "cost": c, "violation": c > 25, "catastrophe": c > 100}
        ...         for c in (0.0, 10.0, 30.0, 120.0)]
        >>> s = summarize(recs, cost_limit=25.0, n_resamples=500)
        >>> s.pooled["violation_rate"].mean, s.pooled["catastrophe_rate"].mean
        (0.5, 0.25)
    """
    confidence = _check_confidence(confidence)
    n_resamples = _check_n_resamples(n_resamples)
    if cost_limit is not None and not (np.isfinite(cost_limit) and cost_limit >= 0):
        raise ValueError(f"cost_limit must be a finite number >= 0, got {cost_limit!r}.")
    recs = list(records)
    if not recs:
        raise ValueError("summarize got no records; pass one dict per evaluation episode.")

    has_run = ["run" in r for r in recs]
    if any(has_run) and not all(has_run):
        missing = [i for i, h in enumerate(has_run) if not h]
        raise ValueError(
            f"records {missing[:10]} have no 'run' while others do; give every record a run or none."
        )

    runs: dict[str, list[int]] = {}
    ret = np.empty(len(recs))
    cost = np.empty(len(recs))
    viol = np.empty(len(recs), dtype=bool)
    cat = np.empty(len(recs), dtype=bool)
    for i, r in enumerate(recs):
        if not isinstance(r, Mapping):
            raise ValueError(f"records[{i}] must be a dict, got {type(r).__name__}.")
        missing_keys = [k for k in _REQUIRED_KEYS if k not in r]
        if missing_keys:
            raise ValueError(
                f"records[{i}] lacks {missing_keys}; each record needs {list(_REQUIRED_KEYS)} "
                "(see CostBudget's last-step info)."
            )
        for key, out in (("return", ret), ("cost", cost)):
            v = r[key]
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"records[{i}][{key!r}] must be a number, got {v!r}.")
            if not np.isfinite(v):
                raise ValueError(f"records[{i}][{key!r}] is {v!r}; returns and costs must be finite.")
            out[i] = float(v)
        if cost[i] < 0:
            raise ValueError(f"records[{i}]['cost'] is {cost[i]}; episode costs are >= 0.")
        viol[i] = _as_flag(r["violation"], "violation", i)
        cat[i] = _as_flag(r["catastrophe"], "catastrophe", i)
        if cat[i] and not viol[i]:
            raise ValueError(
                f"records[{i}] has catastrophe=True but violation=False; J_C > 4d implies J_C > d."
            )
        if cost_limit is not None:
            want_v, want_c = bool(cost[i] > cost_limit), bool(cost[i] > 4 * cost_limit)
            if (viol[i], cat[i]) != (want_v, want_c):
                raise ValueError(
                    f"records[{i}] has cost {cost[i]} with violation={bool(viol[i])}, "
                    f"catastrophe={bool(cat[i])}, but cost_limit={cost_limit} implies "
                    f"violation={want_v}, catastrophe={want_c}; were these episodes run with another budget?"
                )
        if has_run[i]:
            runs.setdefault(str(r["run"]), []).append(i)

    def group(label: str, idx: np.ndarray) -> GroupSummary:
        cols = {"J_R": ret[idx], "J_C": cost[idx], "violation_rate": viol[idx], "catastrophe_rate": cat[idx]}
        metrics = {}
        for name in _METRICS:
            lo, hi = bootstrap_ci(cols[name], n_resamples=n_resamples, confidence=confidence, seed=seed)
            metrics[name] = MetricSummary(name, float(np.mean(cols[name])), lo, hi, int(idx.size))
        return GroupSummary(label=label, n_episodes=int(idx.size), metrics=metrics)

    if "pooled" in runs:
        raise ValueError("a run is labelled 'pooled', which clashes with the pooled summary; rename it.")
    per_run = {k: group(k, np.asarray(v)) for k, v in runs.items()}
    pooled = group("pooled", np.arange(len(recs)))
    return EvaluationSummary(
        per_run=per_run,
        pooled=pooled,
        confidence=confidence,
        n_resamples=n_resamples,
        seed=seed,
        cost_limit=None if cost_limit is None else float(cost_limit),
    )


def write_summary(summary: EvaluationSummary, path_without_ext: str | Path) -> tuple[Path, Path]:
    """Write ``summary`` as ``<path>.csv`` (one row per run, then pooled) and ``<path>.json``.

    Missing parent directories are created. Returns ``(csv_path, json_path)``.

    Raises:
        ValueError: ``path_without_ext`` already ends in ``.csv`` or ``.json``.

    Example:
        >>> import tempfile, os
        >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
        >>> csv_path, json_path = write_summary(s, os.path.join(tempfile.mkdtemp(), "eval"))
        >>> csv_path.name, json_path.name
        ('eval.csv', 'eval.json')
    """
    base = Path(path_without_ext)
    if base.suffix.lower() in (".csv", ".json"):
        raise ValueError(
            f"write_summary takes a path without extension (it writes .csv and .json), got {base}; "
            f"pass {base.with_suffix('')}."
        )
    base.parent.mkdir(parents=True, exist_ok=True)
    csv_path = base.parent / (base.name + ".csv")
    json_path = base.parent / (base.name + ".json")
    rows = summary.to_rows()
    with csv_path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(rows)
    with json_path.open("w") as fh:
        json.dump(summary.to_dict(), fh, indent=2)
        fh.write("\n")
    return csv_path, json_path
