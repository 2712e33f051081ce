"""Multiple comparisons: Holm's step-down adjustment of a family of p-values."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm's (1979) step-down adjusted p-values of one family of tests, in the input order.

    With the m p-values sorted, ``p_(1) <= ... <= p_(m)``, the adjusted value of the i-th smallest is
    ``max_{j <= i} min(1, (m - j + 1) p_(j))``: the smallest is multiplied by m, the next by m - 1,
    and so on, each kept at least as large as the one before. Rejecting where the adjusted p is
    <= alpha controls the family-wise error rate at alpha under any dependence between the tests
    (unlike Benjamini-Hochberg's ``scipy.stats.false_discovery_control``, which controls the false
    discovery rate). NaN p-values (a test that could not be run) stay NaN and are not counted in m.

    Args:
        pvalues: the family's raw p-values, each in [0, 1] or NaN.

    Raises:
        ValueError: a p-value outside [0, 1], or input that is not 1-D.

    Example:
        >>> holm([0.01, 0.04, 0.03]).round(4).tolist()
        [0.03, 0.06, 0.06]
        >>> holm([0.5, float("nan")]).tolist()
        [0.5, nan]
    """
    p = np.asarray(pvalues, dtype=float)
    if p.ndim != 1:
        raise ValueError(f"pvalues must be 1-D (one p-value per test of the family), got shape {p.shape}")
    finite = ~np.isnan(p)
    if np.any((p[finite] < 0) | (p[finite] > 1)):
        raise ValueError(f"p-values must lie in [0, 1], got {p[finite][(p[finite] < 0) | (p[finite] > 1)][:5].tolist()}")
    out = np.full(p.shape, np.nan)
    idx = np.flatnonzero(finite)
    m = idx.size
    if m == 0:
        return out
    order = idx[np.argsort(p[idx], kind="stable")]
    # The running maximum keeps the adjusted values in the order of the raw ones (step-down).
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(scaled)
    return out


def format_holm(p: float) -> str:
    """A Holm-adjusted p-value for a table: 4 significant digits, ``n/a`` for NaN.

    Example:
        >>> format_holm(0.123456), format_holm(float("nan"))
        ('0.1235', 'n/a')
    """
    return "n/a" if math.isnan(p) else f"{p:.4g}"
