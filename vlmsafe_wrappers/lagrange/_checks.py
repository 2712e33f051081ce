"""Argument checks shared by the multiplier rules and their optimizer."""

from __future__ import annotations

from typing import Any

import numpy as np

from vlmsafe_wrappers.validation import check_finite, check_positive_finite

#: The multiplier optimizers of the anticipatory, VLG and two-multiplier rules.
OPTIMIZERS = ("sgd", "adam")


def _check_nonnegative(value: Any, name: str) -> float:
    value = check_finite(value, name)
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value


def _check_unit_interval(value: Any, name: str, *, closed_right: bool = True) -> float:
    value = check_finite(value, name)
    if value < 0.0 or (value > 1.0 if closed_right else value >= 1.0):
        interval = "[0, 1]" if closed_right else "[0, 1)"
        raise ValueError(f"{name} must lie in {interval}, got {value!r}")
    return value


def _check_bool(value: Any, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def _check_upper(upper: Any, init: float, init_name: str = "init") -> float | None:
    if upper is None:
        return None
    upper = check_positive_finite(upper, "upper")
    if upper < init:
        raise ValueError(
            f"upper={upper!r} is below {init_name}={init!r}; the multiplier would start above its own cap. "
            f"Pass upper >= {init_name}, or upper=None for no cap."
        )
    return upper


def _check_ep_cost_mean(value: Any) -> float | None:
    if value is None:
        return None
    value = check_finite(value, "ep_cost_mean")
    if value < 0.0:
        raise ValueError(f"ep_cost_mean must be >= 0 (costs are >= 0), got {value!r}")
    return value


def _check_vlm_cost_mean(value: Any) -> float | None:
    if value is None:
        return None
    return check_finite(value, "vlm_cost_mean")


def _as_finite_array(value: Any, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number or an array of numbers, got {value!r}") from None
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return array


def _check_optimizer(optimizer: Any) -> str:
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS} ('sgd': the plain gradient step of the paper's "
                         f"formula; 'adam': OmniSafe's Adam on -lambda * g), got {optimizer!r}")
    return optimizer


def _clamp(value: float, upper: float | None) -> float:
    # OmniSafe: lagrangian_multiplier.data.clamp_(0.0, lagrangian_upper_bound)
    value = max(0.0, value)
    return value if upper is None else min(value, upper)
