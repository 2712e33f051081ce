"""Does collision probability rise with the signal: Spearman's rho over binned ``vlm_cost``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from vlmsafe_wrappers.evaluation.diagnostics._common import (
    _as_1d_float,
    _as_labels,
    _stats,
)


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
