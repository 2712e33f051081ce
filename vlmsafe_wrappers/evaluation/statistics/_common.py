"""What the statistics share: input checks, defaults (95 % CIs of 5,000 resamples), the metric names."""

from __future__ import annotations

import inspect
from collections.abc import Callable
from typing import Any, Literal

import numpy as np

try:
    import scipy.stats as _stats  # noqa: F401  (the one guarded import: the other modules take it from here)
except ImportError as exc:  # pragma: no cover - exercised only without scipy
    raise ImportError(
        "vlmsafe_wrappers.evaluation.statistics needs scipy. Install it with "
        "`pip install 'vlmsafe-wrappers[stats]'` (or `pip install scipy`)."
    ) from exc



Alternative = Literal["less", "greater", "two-sided"]


_ALTERNATIVES = ("less", "greater", "two-sided")


#: The paper's bootstrap: 95 % percentile intervals from 5,000 resamples.
DEFAULT_N_RESAMPLES = 5000


DEFAULT_CONFIDENCE = 0.95


# Metric names used by `summarize`, in report order.
_METRICS = ("J_R", "J_C", "violation_rate", "catastrophe_rate")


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


def _percentile_ci(distribution: np.ndarray, confidence: float) -> tuple[float, float]:
    """The central ``confidence`` interval of a bootstrap distribution (numpy's linear percentiles, as scipy's)."""
    alpha = (1.0 - confidence) / 2.0
    low, high = np.percentile(distribution, [100 * alpha, 100 * (1 - alpha)])
    return float(low), float(high)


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
