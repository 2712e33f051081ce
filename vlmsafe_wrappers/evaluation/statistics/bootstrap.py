"""Percentile bootstrap confidence intervals of a mean and of a difference of means (scipy.stats.bootstrap)."""

from __future__ import annotations

from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.statistics._common import (
    DEFAULT_CONFIDENCE,
    DEFAULT_N_RESAMPLES,
    _as_sample,
    _check_confidence,
    _check_n_resamples,
    _is_binary,
    _rng_kwargs,
    _stats,
)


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
