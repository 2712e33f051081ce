"""Does the signal warn before the cost: lead time per cost onset."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vlmsafe_wrappers.evaluation.diagnostics._common import _as_1d_float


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
