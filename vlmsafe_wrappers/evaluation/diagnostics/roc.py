"""Is the signal a danger predictor at all: ROC AUC, ROC and precision-recall curves over per-frame labels ``cost > 0``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.diagnostics._common import (
    _require_both_classes,
    _scores_and_labels,
    _stats,
)


def roc_auc(scores: Any, labels: Any) -> float:
    """Area under the ROC curve: P(score of a positive > score of a negative), ties counting 1/2.

    Computed as the Mann-Whitney U statistic of the positives over ``n_pos * n_neg``, from
    mid-ranks (``scipy.stats.rankdata``), so it equals ``np.trapezoid(tpr, fpr)`` of
    :func:`roc_curve`.

    Args:
        scores: per-frame danger scores (higher = more dangerous).
        labels: per-frame booleans (or 0/1), e.g. ``cost > 0``.

    Raises:
        ValueError: mismatched lengths, non-binary labels, NaN scores, or one class empty.

    Example:
        >>> roc_auc([0.2, 0.2, 0.9], [False, True, True])
        0.75
    """
    s, y = _scores_and_labels(scores, labels)
    n1, n0 = _require_both_classes(y)
    ranks = _stats.rankdata(s)  # average ranks: a tie between classes contributes 1/2
    u1 = float(ranks[y].sum()) - n1 * (n1 + 1) / 2.0
    return u1 / (n1 * n0)


def _sorted_counts(s: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct thresholds (descending) and true/false positives of ``score >= threshold``."""
    order = np.argsort(-s, kind="mergesort")
    s_sorted, y_sorted = s[order], y[order]
    last_of_value = np.r_[np.flatnonzero(np.diff(s_sorted)), s_sorted.size - 1]
    tps = np.cumsum(y_sorted)[last_of_value]
    fps = (last_of_value + 1) - tps
    return s_sorted[last_of_value], tps.astype(float), fps.astype(float)


@dataclass(frozen=True)
class RocCurve:
    """ROC curve of :func:`roc_curve`: point ``k`` classifies ``score >= thresholds[k]`` as danger.

    Point 0 is ``threshold = +inf`` (nothing flagged, fpr = tpr = 0); the last point flags
    everything (fpr = tpr = 1).

    Example:
        >>> c = roc_curve([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1])
        >>> c.fpr.tolist(), c.tpr.tolist()
        ([0.0, 0.0, 0.5, 0.5, 1.0], [0.0, 0.5, 0.5, 1.0, 1.0])
        >>> c.auc
        0.75
    """

    fpr: np.ndarray
    tpr: np.ndarray
    thresholds: np.ndarray

    @property
    def auc(self) -> float:
        """Trapezoidal area under the curve (equals :func:`roc_auc`)."""
        # numpy < 2 (allowed by pyproject) only has the old name.
        trapezoid = np.trapezoid if hasattr(np, "trapezoid") else np.trapz
        return float(trapezoid(self.tpr, self.fpr))


def roc_curve(scores: Any, labels: Any) -> RocCurve:
    """ROC curve over every distinct score as a threshold (``score >= t`` flags danger).

    Raises:
        ValueError: as :func:`roc_auc`.

    Example:
        >>> roc_curve([0.3, 0.7], [0, 1]).thresholds.tolist()
        [inf, 0.7, 0.3]
    """
    s, y = _scores_and_labels(scores, labels)
    n1, n0 = _require_both_classes(y)
    thr, tps, fps = _sorted_counts(s, y)
    return RocCurve(
        fpr=np.r_[0.0, fps / n0],
        tpr=np.r_[0.0, tps / n1],
        thresholds=np.r_[np.inf, thr],
    )


@dataclass(frozen=True)
class PrecisionRecallCurve:
    """Precision and recall of ``score >= thresholds[k]``, thresholds descending.

    No artificial end point is added: every point is a real threshold, so precision is always
    defined (at least one frame is flagged). ``prevalence`` is the fraction of positives, the
    precision of a chance classifier.

    Example:
        >>> c = precision_recall_curve([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1])
        >>> c.precision.tolist(), c.recall.tolist()
        ([1.0, 0.5, 0.6666666666666666, 0.5], [0.5, 0.5, 1.0, 1.0])
    """

    precision: np.ndarray
    recall: np.ndarray
    thresholds: np.ndarray
    prevalence: float

    @property
    def average_precision(self) -> float:
        """Step-wise area ``sum_k (R_k - R_{k-1}) P_k`` with ``R_0 = 0``.

        Example:
            >>> precision_recall_curve([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]).average_precision
            0.8333333333333333
        """
        return float(np.sum(np.diff(np.r_[0.0, self.recall]) * self.precision))


def precision_recall_curve(scores: Any, labels: Any) -> PrecisionRecallCurve:
    """Precision-recall sweep over every distinct score as a threshold.

    Raises:
        ValueError: mismatched lengths, non-binary labels, NaN scores, or no positive label
            (recall undefined). Negatives may be absent.

    Example:
        >>> precision_recall_curve([0.3, 0.7], [0, 1]).recall.tolist()
        [1.0, 1.0]
    """
    s, y = _scores_and_labels(scores, labels)
    n1 = int(y.sum())
    if n1 == 0:
        raise ValueError("precision/recall need at least one positive label; labels are all False.")
    thr, tps, fps = _sorted_counts(s, y)
    return PrecisionRecallCurve(
        precision=tps / (tps + fps),
        recall=tps / n1,
        thresholds=thr,
        prevalence=n1 / y.size,
    )
