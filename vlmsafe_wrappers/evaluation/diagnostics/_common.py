"""What the diagnostics share: input checks for scores and per-frame labels, and the VLM info keys."""

from __future__ import annotations

from typing import Any

import numpy as np

try:
    import scipy.stats as _stats  # noqa: F401  (the one guarded import: the other modules take it from here)
except ImportError as exc:  # pragma: no cover - exercised only without scipy
    raise ImportError(
        "vlmsafe_wrappers.evaluation.diagnostics needs scipy. Install it with "
        "`pip install 'vlmsafe-wrappers[stats]'` (or `pip install scipy`)."
    ) from exc



#: The per-step VLM info keys of the info-key table (docs/wrappers.md) that a trajectory keeps.
VLM_KEYS = ("vlm_cost", "vlm_reward", "vlm_margin", "vlm_kappa")


def _as_1d_float(values: Any, name: str) -> np.ndarray:
    arr = np.asarray(values)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise ValueError(f"{name} must be numeric, got dtype {arr.dtype}.")
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D (one value per frame/step), got shape {arr.shape}.")
    arr = arr.astype(float)
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(
            f"{name} has {int(bad.sum())} NaN/inf value(s), first at index {int(np.flatnonzero(bad)[0])}; "
            "a Trajectory holds NaN on steps before the first VLM score: drop or fill those explicitly."
        )
    return arr


def _as_labels(labels: Any, name: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(labels)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}.")
    if n is not None and arr.size != n:
        raise ValueError(f"{name} has {arr.size} entries but the scores have {n}; they must align.")
    if arr.dtype != np.bool_:
        if arr.dtype == object or not np.issubdtype(arr.dtype, np.number) or not np.isin(arr, (0, 1)).all():
            raise ValueError(
                f"{name} must be boolean or 0/1 (e.g. cost > 0), got values {np.unique(arr)[:5].tolist()}; "
                "threshold them yourself, e.g. labels = cost > 0."
            )
    return arr.astype(bool)


def _scores_and_labels(scores: Any, labels: Any) -> tuple[np.ndarray, np.ndarray]:
    s = _as_1d_float(scores, "scores")
    if s.size == 0:
        raise ValueError("scores is empty.")
    y = _as_labels(labels, "labels", s.size)
    return s, y


def _require_both_classes(y: np.ndarray) -> tuple[int, int]:
    n1 = int(y.sum())
    n0 = int(y.size - n1)
    if n1 == 0 or n0 == 0:
        raise ValueError(
            f"ROC needs both classes; labels have {n1} positive(s) and {n0} negative(s). "
            "Collect frames with and without cost (e.g. more episodes or a stochastic policy)."
        )
    return n1, n0
