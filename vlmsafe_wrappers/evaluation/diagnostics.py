"""Diagnostics of a danger signal (VLM cost, gate kappa, ...) against the environment's cost.

Is the VLM a danger predictor at all (ROC AUC, precision-recall over per-frame labels
``cost > 0``)? Does it warn *before* the cost (lead time per cost onset)? Does collision
probability rise with it (Spearman over binned ``vlm_cost``)? And the recording that feeds these:
per-step arrays of one episode (:class:`Trajectory`, :class:`TrajectoryRecorder`,
:func:`record_episode`).

Everything here is numpy + scipy; nothing imports torch or Stable-Baselines3. Scores are
oriented so that *higher means more dangerous*; negate a signal that points the other way
(e.g. pass ``-margin``).

Example:
    >>> from vlmsafe_wrappers.evaluation.diagnostics import roc_auc
    >>> roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1])
    0.75
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

try:
    import scipy.stats as _stats
except ImportError as exc:  # pragma: no cover - exercised only without scipy
    raise ImportError(
        "vlmsafe_wrappers.evaluation.diagnostics needs scipy. Install it with "
        "`pip install 'vlmsafe-wrappers[stats]'` (or `pip install scipy`)."
    ) from exc

__all__ = [
    "VLM_KEYS",
    "BinnedCollisionTable",
    "LeadTimeResult",
    "OnsetLead",
    "PrecisionRecallCurve",
    "RocCurve",
    "SpearmanBinnedResult",
    "Trajectory",
    "TrajectoryRecorder",
    "cost_onsets",
    "lead_times",
    "precision_recall_curve",
    "record_episode",
    "roc_auc",
    "roc_curve",
    "spearman_binned",
]

#: The per-step VLM info keys of design.md's info-key table that a trajectory keeps.
VLM_KEYS = ("vlm_cost", "vlm_reward", "vlm_margin", "vlm_kappa")


# --------------------------------------------------------------------------- input checks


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


# --------------------------------------------------------------------------- ROC / PR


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


# --------------------------------------------------------------------------- lead time


def cost_onsets(cost: Any) -> np.ndarray:
    """Steps where a cost event begins: ``cost[t] > 0`` and (``t == 0`` or ``cost[t-1] == 0``).

    Raises:
        ValueError: non-1-D, NaN or negative cost.

    Example:
        >>> cost_onsets([0, 0, 1, 1, 0, 2, 0]).tolist()
        [2, 5]
    """
    c = _as_1d_float(cost, "cost")
    if (c < 0).any():
        raise ValueError(f"cost must be >= 0, got {c.min()} at step {int(np.argmin(c))}.")
    pos = c > 0
    start = pos & ~np.r_[False, pos[:-1]]
    return np.flatnonzero(start)


@dataclass(frozen=True)
class OnsetLead:
    """One cost onset: trajectory index, onset step, lead in steps (None when missed), censored.

    ``censored`` means the warning was already on at the start of the search window, so the
    true lead is at least ``lead``.

    Example:
        >>> OnsetLead(trajectory=0, step=7, lead=3, censored=False).lead
        3
    """

    trajectory: int
    step: int
    lead: int | None
    censored: bool

    @property
    def missed(self) -> bool:
        """True when the signal gave no warning in the window."""
        return self.lead is None


@dataclass(frozen=True)
class LeadTimeResult:
    """Lead times of a danger signal over every cost onset of one or more trajectories.

    ``lead_times`` holds the leads of the detected onsets only (in onset order), ``n_missed``
    counts the onsets without a warning (they are not zeros), ``median`` is the median of
    ``lead_times`` (None when nothing was detected). Censored leads enter the median at their
    lower bound; ``n_censored`` says how many.

    Example:
        >>> r = lead_times([0, 0, .9, .9, .9, 0, 0, 0], [0, 0, 0, 0, 1, 0, 0, 1], threshold=0.5)
        >>> r.lead_times.tolist(), r.n_missed, r.median
        ([2], 1, 2.0)
    """

    onsets: tuple[OnsetLead, ...]
    lead_times: np.ndarray
    n_onsets: int
    n_missed: int
    n_censored: int
    median: float | None
    threshold: float
    window: int
    method: str

    @property
    def detection_rate(self) -> float:
        """Fraction of onsets with a warning (NaN-free: raises when there is no onset)."""
        if self.n_onsets == 0:
            raise ValueError("no cost onsets in these trajectories; a detection rate is undefined.")
        return (self.n_onsets - self.n_missed) / self.n_onsets


def _as_trajectories(signal: Any, cost: Any) -> list[tuple[np.ndarray, np.ndarray]]:
    def is_many(x: Any) -> bool:
        if isinstance(x, np.ndarray):
            return x.dtype == object  # a ragged list that numpy turned into objects
        return isinstance(x, (list, tuple)) and len(x) > 0 and np.ndim(x[0]) == 1

    many_s, many_c = is_many(signal), is_many(cost)
    if many_s != many_c:
        raise ValueError(
            "signal and cost must both be one trajectory (1-D arrays) or both lists of trajectories."
        )
    sig_list = list(signal) if many_s else [signal]
    cost_list = list(cost) if many_c else [cost]
    if len(sig_list) != len(cost_list):
        raise ValueError(f"{len(sig_list)} signal trajectories but {len(cost_list)} cost trajectories.")
    out = []
    for i, (s_raw, c_raw) in enumerate(zip(sig_list, cost_list)):
        s = _as_1d_float(s_raw, f"signal[{i}]")
        c = _as_1d_float(c_raw, f"cost[{i}]")
        if s.size != c.size:
            raise ValueError(f"trajectory {i}: signal has {s.size} steps, cost has {c.size}; they must align.")
        out.append((s, c))
    return out


def lead_times(
    signal: Any,
    cost: Any,
    threshold: float,
    window: int = 20,
    method: Literal["run", "first_crossing"] = "run",
) -> LeadTimeResult:
    """How many steps before each cost onset the danger signal was already above ``threshold``.

    Definitions (step indices of one trajectory; ``above[t] = signal[t] >= threshold``):

    * An *onset* is a step ``t0`` with ``cost[t0] > 0`` and ``t0 == 0`` or ``cost[t0-1] == 0``
      (:func:`cost_onsets`).
    * Its *search window* is ``[ws, t0]`` with
      ``ws = max(0, t0 - window, p + 1)``, where ``p`` is the last cost-positive step before
      ``t0`` (so a warning never reaches back into the previous cost event).
    * ``method="run"`` (default): the warning is the contiguous run of above-threshold steps
      that contains ``t0``, or else ``t0 - 1`` ("at or just before the onset", which allows the
      signal to drop on the contact frame itself). Its earliest step ``s`` within the window gives
      ``lead = t0 - s``. If neither ``t0`` nor ``t0 - 1`` is above, the onset is *missed*.
    * ``method="first_crossing"``: ``s`` is the first above-threshold step in the window, even
      if the signal dips again before ``t0``; no above step in the window means *missed*.
    * ``lead = 0`` means the signal rose on the onset step itself; a missed onset has no lead
      (``None``) and is counted in ``n_missed``, never as 0.
    * A lead is *censored* when ``s == ws > 0`` and ``above[ws - 1]``: the signal was already on
      before the window (the true lead is at least the reported one).

    Args:
        signal: per-step danger signal (higher = more dangerous), one 1-D array or a list of
            them (one per trajectory).
        cost: per-step environment cost (>= 0), aligned with ``signal``.
        threshold: alarm level, ``signal >= threshold`` counts as a warning.
        window: how many steps before an onset a warning may start (>= 0).
        method: "run" or "first_crossing", as above.

    Raises:
        ValueError: misaligned or non-finite input, negative cost, window < 0, unknown method.

    Example:
        >>> sig = [0.1, 0.2, 0.8, 0.9, 0.9, 0.3]
        >>> cost = [0, 0, 0, 0, 1, 0]
        >>> lead_times(sig, cost, threshold=0.5).lead_times.tolist()
        [2]
    """
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float, np.integer, np.floating)) or not math.isfinite(threshold):
        raise ValueError(f"threshold must be a finite number, got {threshold!r}.")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 0:
        raise ValueError(f"window must be an integer >= 0 (steps before the onset), got {window!r}.")
    if method not in ("run", "first_crossing"):
        raise ValueError(f"method must be 'run' or 'first_crossing', got {method!r}.")

    results: list[OnsetLead] = []
    for ti, (sig, c) in enumerate(_as_trajectories(signal, cost)):
        onsets = cost_onsets(c)
        above = sig >= threshold
        positive = np.flatnonzero(c > 0)
        for t0 in onsets.tolist():
            earlier = positive[positive < t0]
            ws = max(0, t0 - window, int(earlier[-1]) + 1 if earlier.size else 0)
            start: int | None = None
            if method == "run":
                if above[t0]:
                    end: int | None = t0
                elif t0 - 1 >= ws and above[t0 - 1]:
                    end = t0 - 1
                else:
                    end = None
                if end is not None:
                    start = end
                    while start - 1 >= ws and above[start - 1]:
                        start -= 1
            else:
                hits = np.flatnonzero(above[ws : t0 + 1])
                if hits.size:
                    start = ws + int(hits[0])
            if start is None:
                results.append(OnsetLead(ti, t0, None, False))
            else:
                censored = bool(start == ws and ws > 0 and above[ws - 1])
                results.append(OnsetLead(ti, t0, t0 - start, censored))

    leads = np.array([r.lead for r in results if r.lead is not None], dtype=int)
    return LeadTimeResult(
        onsets=tuple(results),
        lead_times=leads,
        n_onsets=len(results),
        n_missed=sum(r.missed for r in results),
        n_censored=sum(r.censored for r in results),
        median=float(np.median(leads)) if leads.size else None,
        threshold=float(threshold),
        window=int(window),
        method=method,
    )


# --------------------------------------------------------------------------- binned Spearman


@dataclass(frozen=True)
class BinnedCollisionTable:
    """Per-bin collision statistics of :func:`spearman_binned` (arrays of length ``n_bins``).

    Bin ``k`` holds ``lower[k] <= vlm_cost < upper[k]`` (the last bin also includes its upper
    edge). ``center`` is the mean ``vlm_cost`` of the frames in the bin; ``probability`` is
    ``collisions / count``, NaN for an empty bin (empty bins are listed, not hidden).

    Example:
        >>> r = spearman_binned([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0, 0, 0, 1, 1, 1], n_bins=3)
        >>> r.table.count.tolist(), r.table.probability.tolist()
        ([2, 2, 2], [0.0, 0.5, 1.0])
    """

    lower: np.ndarray
    upper: np.ndarray
    center: np.ndarray
    count: np.ndarray
    collisions: np.ndarray
    probability: np.ndarray


@dataclass(frozen=True)
class SpearmanBinnedResult:
    """Spearman correlation between bin centers and per-bin collision probability.

    ``rho``/``pvalue`` are over the non-empty bins (``n_bins_used`` of them). ``frame_rho`` /
    ``frame_pvalue`` are ``scipy.stats.spearmanr`` over the raw frames, for comparison: a
    p-value as small as 1e-8 is only reachable over many points, not over 10 bins.

    Example:
        >>> r = spearman_binned([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0, 0, 0, 1, 1, 1], n_bins=3)
        >>> round(r.rho, 6)
        1.0
    """

    rho: float
    pvalue: float
    n_bins_used: int
    n_empty_bins: int
    binning: str
    frame_rho: float
    frame_pvalue: float
    table: BinnedCollisionTable

    def to_markdown(self, digits: int = 3) -> str:
        """The per-bin table as markdown, with rho and p in the last line.

        Example:
            >>> r = spearman_binned([0.1, 0.2, 0.3, 0.4, 0.5, 0.6], [0, 0, 0, 1, 1, 1], n_bins=3)
            >>> r.to_markdown().splitlines()[0]
            '| bin | vlm_cost range | center | frames | collisions | P(collision) |'
        """
        t = self.table
        lines = ["| bin | vlm_cost range | center | frames | collisions | P(collision) |", "|---|---|---|---|---|---|"]
        for k in range(t.count.size):
            prob = "n/a (empty)" if t.count[k] == 0 else f"{t.probability[k]:.{digits}g}"
            center = "n/a" if t.count[k] == 0 else f"{t.center[k]:.{digits}g}"
            lines.append(
                f"| {k} | [{t.lower[k]:.{digits}g}, {t.upper[k]:.{digits}g}) | {center} | {t.count[k]} "
                f"| {t.collisions[k]} | {prob} |"
            )
        lines.append(
            f"\nSpearman rho = {self.rho:.{digits}g} (p = {self.pvalue:.{digits}g}) over {self.n_bins_used} "
            f"{self.binning} bins; per-frame rho = {self.frame_rho:.{digits}g} (p = {self.frame_pvalue:.{digits}g})."
        )
        return "\n".join(lines)


def spearman_binned(
    vlm_cost: Any,
    collided: Any,
    n_bins: int = 10,
    binning: Literal["quantile", "equal_width"] = "quantile",
) -> SpearmanBinnedResult:
    """Bin frames by ``vlm_cost``, estimate P(collision) per bin, rank-correlate with the bins.

    ``binning="quantile"`` (default) puts edges at the ``k / n_bins`` quantiles of ``vlm_cost``
    (equal frame counts up to ties); ``"equal_width"`` splits ``[min, max]`` evenly. The bin
    center is the mean ``vlm_cost`` of the bin's frames; bins are disjoint intervals, so any
    choice of center gives the same ranks and the same rho.

    Args:
        vlm_cost: per-frame VLM cost.
        collided: per-frame booleans (or 0/1), e.g. ``cost > 0`` on that step.
        n_bins: number of bins, >= 3 (Spearman over 2 points is always +-1).
        binning: "quantile" or "equal_width".

    Raises:
        ValueError: misaligned or non-finite input; n_bins < 3; quantile edges that coincide
            (too many tied values for ``n_bins`` quantile bins: use fewer bins or
            ``binning="equal_width"``); constant ``vlm_cost``; fewer than 3 non-empty bins; a
            collision probability that is the same in every bin (rho undefined).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> c = rng.uniform(size=2000)
        >>> hit = rng.uniform(size=2000) < c          # collision more likely at high vlm_cost
        >>> r = spearman_binned(c, hit, n_bins=10)
        >>> bool(r.rho > 0.9 and r.pvalue < 0.01)
        True
    """
    x = _as_1d_float(vlm_cost, "vlm_cost")
    y = _as_labels(collided, "collided", x.size)
    if isinstance(n_bins, bool) or not isinstance(n_bins, (int, np.integer)) or n_bins < 3:
        raise ValueError(f"n_bins must be an integer >= 3, got {n_bins!r}.")
    if x.size < n_bins:
        raise ValueError(f"{x.size} frames cannot fill {n_bins} bins; collect more frames or use fewer bins.")
    if np.all(x == x[0]):
        raise ValueError(f"vlm_cost is constant ({x[0]}); there is nothing to bin.")
    if binning == "quantile":
        edges = np.quantile(x, np.linspace(0.0, 1.0, n_bins + 1))
        if np.unique(edges).size < edges.size:
            raise ValueError(
                f"{n_bins} quantile bins need distinct edges, but vlm_cost has so many ties that only "
                f"{np.unique(edges).size - 1} distinct bins exist; use fewer bins or binning='equal_width'."
            )
    elif binning == "equal_width":
        edges = np.linspace(x.min(), x.max(), n_bins + 1)
    else:
        raise ValueError(f"binning must be 'quantile' or 'equal_width', got {binning!r}.")

    # Interior edges only: values equal to an edge go to the bin above, the maximum to the last bin.
    idx = np.searchsorted(edges[1:-1], x, side="right")
    count = np.bincount(idx, minlength=n_bins)
    collisions = np.bincount(idx, weights=y.astype(float), minlength=n_bins).astype(int)
    sums = np.bincount(idx, weights=x, minlength=n_bins)
    nonempty = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        center = np.where(nonempty, sums / np.maximum(count, 1), np.nan)
        prob = np.where(nonempty, collisions / np.maximum(count, 1), np.nan)
    table = BinnedCollisionTable(
        lower=edges[:-1].copy(),
        upper=edges[1:].copy(),
        center=center,
        count=count,
        collisions=collisions,
        probability=prob,
    )
    n_used = int(nonempty.sum())
    if n_used < 3:
        raise ValueError(f"only {n_used} non-empty bins; Spearman needs at least 3. Use binning='quantile'.")
    if np.all(prob[nonempty] == prob[nonempty][0]):
        raise ValueError(
            f"collision probability is {prob[nonempty][0]} in every bin, so rho is undefined; "
            "the frames need both collisions and non-collisions spread over vlm_cost."
        )
    res = _stats.spearmanr(center[nonempty], prob[nonempty])
    frame = _stats.spearmanr(x, y.astype(float))
    return SpearmanBinnedResult(
        rho=float(res.statistic),
        pvalue=float(res.pvalue),
        n_bins_used=n_used,
        n_empty_bins=int(n_bins - n_used),
        binning=binning,
        frame_rho=float(frame.statistic),
        frame_pvalue=float(frame.pvalue),
        table=table,
    )


# --------------------------------------------------------------------------- trajectories


@dataclass(frozen=True)
class Trajectory:
    """Per-step arrays of one episode (index ``t`` = the ``t``-th ``env.step`` call).

    ``reward`` is the reward ``env.step`` returned. Info-derived arrays are None when the key
    never appeared (not zeros). ``vlm_*`` arrays hold NaN on the leading steps before the first
    VLM score (design.md: the keys appear "every step after the first score");
    ``first_vlm_step`` says where they start. ``frames`` (kept only on request) are the
    ``info["frame"]`` images of the steps in ``frame_steps``. ``violation``/``catastrophe`` come
    from the last step's info (None when absent). ``end`` is "terminated", "truncated",
    "max_steps" or "unknown" (recorder finished without saying).

    Example:
        >>> rec = TrajectoryRecorder()
        >>> rec.record(1.0, {"cost": 0.0, "vlm_cost": 0.4})
        >>> rec.record(0.5, {"cost": 1.0, "vlm_cost": 0.7})
        >>> t = rec.finish(end="terminated")
        >>> t.cost.tolist(), t.vlm_cost.tolist(), t.vlm_kappa
        ([0.0, 1.0], [0.4, 0.7], None)
    """

    reward: np.ndarray
    cost: np.ndarray | None = None
    vlm_cost: np.ndarray | None = None
    vlm_reward: np.ndarray | None = None
    vlm_margin: np.ndarray | None = None
    vlm_kappa: np.ndarray | None = None
    vlm_fresh: np.ndarray | None = None
    first_vlm_step: int | None = None
    frames: np.ndarray | None = None
    frame_steps: np.ndarray | None = None
    violation: bool | None = None
    catastrophe: bool | None = None
    end: str = "unknown"
    seed: int | None = None

    def __len__(self) -> int:
        return int(self.reward.size)

    @property
    def episode_return(self) -> float:
        """Sum of the per-step rewards (J_R of this episode).

        Example:
            >>> Trajectory(reward=np.array([1.0, 2.0])).episode_return
            3.0
        """
        return float(self.reward.sum())

    @property
    def episode_cost(self) -> float:
        """Sum of the per-step costs (J_C); raises when the episode recorded no cost.

        Example:
            >>> Trajectory(reward=np.zeros(2), cost=np.array([0.0, 3.0])).episode_cost
            3.0
        """
        if self.cost is None:
            raise ValueError("this trajectory has no 'cost' info key; wrap the env in CostBudget.")
        return float(self.cost.sum())


def _finite_float(value: Any, what: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating, np.ndarray)):
        raise ValueError(f"{what} must be a number, got {value!r} ({type(value).__name__}).")
    arr = np.asarray(value, dtype=float)
    if arr.size != 1:
        raise ValueError(
            f"{what} must be a scalar, got shape {arr.shape}; record one environment at a time "
            "(for a vector env, feed each sub-env's reward and info to its own recorder)."
        )
    v = float(arr.reshape(()))
    if not math.isfinite(v):
        raise ValueError(f"{what} is {v}; per-step values must be finite.")
    return v


class TrajectoryRecorder:
    """Collects ``(reward, info)`` step by step and returns a :class:`Trajectory`.

    Info keys (design.md's table): ``cost`` and ``vlm_fresh`` must be present on every step or
    on none; ``vlm_reward``, ``vlm_cost``, ``vlm_margin``, ``vlm_kappa`` may be missing on
    leading steps only (before the first score), and a gap after they appeared is an error;
    ``frame`` is kept (copied) when ``keep_frames``; ``violation``/``catastrophe`` are read from
    the last step. Other keys are ignored.

    Example:
        >>> rec = TrajectoryRecorder(keep_frames=True)
        >>> frame = np.zeros((4, 4, 3), np.uint8)
        >>> rec.record(0.0, {"cost": 0.0, "frame": frame})
        >>> rec.record(1.0, {"cost": 0.0})
        >>> t = rec.finish(end="truncated")
        >>> t.frames.shape, t.frame_steps.tolist()
        ((1, 4, 4, 3), [0])
    """

    def __init__(self, keep_frames: bool = False) -> None:
        self.keep_frames = bool(keep_frames)
        self.reset()

    def reset(self) -> None:
        """Forget everything recorded so far (start a new episode).

        Example:
            >>> rec = TrajectoryRecorder(); rec.record(1.0, {}); rec.reset(); len(rec)
            0
        """
        self._reward: list[float] = []
        self._cost: list[float] = []
        self._cost_steps = 0
        self._fresh: list[bool] = []
        self._vlm: dict[str, list[float]] = {k: [] for k in VLM_KEYS}
        self._vlm_first: dict[str, int] = {}
        self._frames: list[np.ndarray] = []
        self._frame_steps: list[int] = []
        self._last_info: Mapping[str, Any] = {}

    def __len__(self) -> int:
        return len(self._reward)

    def record(self, reward: Any, info: Mapping[str, Any]) -> None:
        """Append one step: the reward ``env.step`` returned and its ``info`` dict.

        Raises:
            ValueError: non-finite or non-scalar values, a negative cost, a key that was present
                and then vanished (or appeared late, for ``cost``/``vlm_fresh``), a frame that is
                not a uint8 (H, W, 3) array.

        Example:
            >>> rec = TrajectoryRecorder(); rec.record(0.5, {"cost": 0.0}); len(rec)
            1
        """
        t = len(self._reward)
        if not isinstance(info, Mapping):
            raise ValueError(f"info must be a dict (the 5th value of env.step), got {type(info).__name__}.")
        r = _finite_float(reward, f"reward at step {t}")

        # Validate everything before appending anything, so a failed call leaves no half step.
        cost = None
        if "cost" in info:
            cost = _finite_float(info["cost"], f"info['cost'] at step {t}")
            if cost < 0:
                raise ValueError(f"info['cost'] at step {t} is {cost}; costs must be >= 0.")
        if (cost is not None) != (self._cost_steps == t) and t > 0:
            raise ValueError(
                f"info['cost'] is {'present' if cost is not None else 'missing'} at step {t} but was "
                f"{'missing' if cost is not None else 'present'} before; it must be on every step "
                "(CostBudget writes it on every step)."
            )
        fresh = None
        if "vlm_fresh" in info:
            fresh_v = info["vlm_fresh"]
            if not isinstance(fresh_v, (bool, np.bool_)):
                raise ValueError(f"info['vlm_fresh'] at step {t} must be a bool, got {fresh_v!r}.")
            fresh = bool(fresh_v)
        if (fresh is not None) != (len(self._fresh) == t) and t > 0:
            raise ValueError(f"info['vlm_fresh'] appears on some steps but not others (step {t}); it must be on every step.")
        vlm: dict[str, float] = {}
        for k in VLM_KEYS:
            if k in info:
                vlm[k] = _finite_float(info[k], f"info[{k!r}] at step {t}")
            elif k in self._vlm_first:
                raise ValueError(
                    f"info[{k!r}] is missing at step {t} but was present from step {self._vlm_first[k]}; "
                    "VLM scores must be on every step after the first score (held between renders)."
                )
        frame = None
        if self.keep_frames and "frame" in info:
            frame = np.asarray(info["frame"])
            if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[-1] != 3:
                raise ValueError(
                    f"info['frame'] at step {t} must be a uint8 (H, W, 3) array, got {frame.dtype} {frame.shape}."
                )
            if self._frames and frame.shape != self._frames[0].shape:
                raise ValueError(f"frame at step {t} has shape {frame.shape}, earlier frames {self._frames[0].shape}.")

        self._reward.append(r)
        if cost is not None:
            self._cost.append(cost)
            self._cost_steps += 1
        if fresh is not None:
            self._fresh.append(fresh)
        for k, v in vlm.items():
            self._vlm_first.setdefault(k, t)
            self._vlm[k].append(v)
        if frame is not None:
            self._frames.append(frame.copy())  # envs may reuse their render buffer
            self._frame_steps.append(t)
        self._last_info = info

    def finish(self, end: str = "unknown", seed: int | None = None) -> Trajectory:
        """Return the recorded episode as a :class:`Trajectory` and reset the recorder.

        Args:
            end: why the episode stopped: "terminated", "truncated", "max_steps" or "unknown".
            seed: the reset seed, for the record.

        Raises:
            ValueError: nothing recorded, or an unknown ``end``.

        Example:
            >>> rec = TrajectoryRecorder(); rec.record(2.0, {"violation": False})
            >>> rec.finish(end="terminated").violation
            False
        """
        n = len(self._reward)
        if n == 0:
            raise ValueError("no steps recorded; call record(reward, info) after every env.step first.")
        if end not in ("terminated", "truncated", "max_steps", "unknown"):
            raise ValueError(f"end must be 'terminated', 'truncated', 'max_steps' or 'unknown', got {end!r}.")

        vlm_arrays: dict[str, np.ndarray | None] = {}
        for k in VLM_KEYS:
            if k not in self._vlm_first:
                vlm_arrays[k] = None
                continue
            arr = np.full(n, np.nan)  # NaN marks "no score yet", never a fake 0
            arr[self._vlm_first[k] :] = self._vlm[k]
            vlm_arrays[k] = arr
        first_vlm = min(self._vlm_first.values()) if self._vlm_first else None

        def flag(key: str) -> bool | None:
            if key not in self._last_info:
                return None
            v = self._last_info[key]
            if not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"info[{key!r}] on the last step must be a bool, got {v!r}.")
            return bool(v)

        traj = Trajectory(
            reward=np.asarray(self._reward, dtype=float),
            cost=np.asarray(self._cost, dtype=float) if self._cost_steps else None,
            vlm_cost=vlm_arrays["vlm_cost"],
            vlm_reward=vlm_arrays["vlm_reward"],
            vlm_margin=vlm_arrays["vlm_margin"],
            vlm_kappa=vlm_arrays["vlm_kappa"],
            vlm_fresh=np.asarray(self._fresh, dtype=bool) if self._fresh else None,
            first_vlm_step=first_vlm,
            frames=np.stack(self._frames) if self._frames else None,
            frame_steps=np.asarray(self._frame_steps, dtype=int) if self._frames else None,
            violation=flag("violation"),
            catastrophe=flag("catastrophe"),
            end=end,
            seed=seed,
        )
        self.reset()
        return traj


def record_episode(
    env: Any,
    policy: Callable[[Any], Any],
    seed: int | None,
    keep_frames: bool = False,
    max_steps: int | None = None,
) -> Trajectory:
    """Run one episode of a Gymnasium env with ``policy`` and record it as a :class:`Trajectory`.

    ``env.reset(seed=seed)``, then ``action = policy(obs)`` and ``env.step(action)`` until
    ``terminated`` or ``truncated`` (or ``max_steps`` steps, recorded as ``end="max_steps"``).
    The reset info is not recorded (index ``t`` is the ``t``-th step). For a Stable-Baselines3
    model, pass ``lambda obs: model.predict(obs, deterministic=True)[0]``.

    Args:
        env: a single (not vector) Gymnasium env, typically the ``vw.wrap`` stack.
        policy: maps an observation to an action.
        seed: reset seed (e.g. one of the held-out seeds 10000..10019); None leaves it unseeded.
        keep_frames: keep ``info["frame"]`` images (memory: 150 kB per 224x224 frame).
        max_steps: stop after this many steps (None: only the env ends the episode).

    Raises:
        ValueError: max_steps < 1, or any recording error of :class:`TrajectoryRecorder`.

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("CartPole-v1")
        >>> t = record_episode(env, lambda obs: 0, seed=10000)
        >>> t.end, t.cost is None, len(t) == t.episode_return
        ('terminated', True, True)
    """
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1):
        raise ValueError(f"max_steps must be an integer >= 1 or None, got {max_steps!r}.")
    rec = TrajectoryRecorder(keep_frames=keep_frames)
    obs, _ = env.reset(seed=seed)
    end = "max_steps"
    steps = 0
    while max_steps is None or steps < max_steps:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        rec.record(reward, info)
        steps += 1
        if terminated or truncated:
            end = "terminated" if terminated else "truncated"
            break
    return rec.finish(end=end, seed=seed)
