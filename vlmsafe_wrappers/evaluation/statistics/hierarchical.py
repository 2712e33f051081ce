"""Two-level (hierarchical) bootstrap over runs, then episodes within them: run-level uncertainty.

The episodes of one training seed share a policy, so they are not independent draws of the
method: a bootstrap over pooled episodes treats 5 runs x 20 episodes as 100 independent values and
gives intervals that are too narrow whenever runs differ. Resampling the runs first (the unit of
replication), then the episodes of each drawn run, keeps both sources of variation (Davison &
Hinkley 1997, section 3.8; Saravanan et al. 2020, "Application of the hierarchical bootstrap to
multi-level data in neuroscience").
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.statistics._common import (
    DEFAULT_CONFIDENCE,
    DEFAULT_N_RESAMPLES,
    _as_sample,
    _check_confidence,
    _check_n_resamples,
    _is_binary,
    _percentile_ci,
)

#: resampled values held in memory at once (resamples x runs x the longest run): a few MB
_CHUNK_VALUES = 2_000_000


def _as_runs(runs: Any, name: str) -> list[np.ndarray]:
    if isinstance(runs, np.ndarray) and runs.ndim == 2:
        runs = list(runs)
    if not isinstance(runs, Sequence) or isinstance(runs, (str, bytes)):
        raise ValueError(f"{name} must be a sequence of runs, each a 1-D sequence of its episodes' values")
    if len(runs) == 0:
        raise ValueError(f"{name} holds no runs; a statistic needs at least one.")
    return [_as_sample(r, f"{name}[{i}]") for i, r in enumerate(runs)]


def hierarchical_means(runs: Any, n_resamples: int = DEFAULT_N_RESAMPLES, seed: int | None = 0,
                       rng: np.random.Generator | None = None) -> np.ndarray:
    """The bootstrap distribution of the mean under a two-level resample: runs, then episodes.

    Each of the ``n_resamples`` resamples draws as many runs as there are, with replacement, and
    then, for each drawn run, as many of its episodes as it has, with replacement; its value is the
    mean over every episode drawn (the pooled mean, as the point estimate is: with equally long
    runs, the mean of the runs' means). All run indices are drawn first (one ``(n_resamples, R)``
    array), then the episode indices, from one ``numpy.random.default_rng(seed)`` (or ``rng``).

    Example:
        >>> means = hierarchical_means([[1.0, 1.0], [3.0, 3.0]], n_resamples=1000, seed=0)
        >>> sorted(set(means.tolist()))
        [1.0, 2.0, 3.0]
    """
    data = _as_runs(runs, "runs")
    n_resamples = _check_n_resamples(n_resamples)
    gen = np.random.default_rng(seed) if rng is None else rng
    sizes = np.array([r.size for r in data])
    n_runs, longest = len(data), int(sizes.max())
    table = np.zeros((n_runs, longest))
    for i, r in enumerate(data):
        table[i, : r.size] = r
    which = gen.integers(0, n_runs, size=(n_resamples, n_runs))  # level 1: the runs
    drawn = sizes[which]
    out = np.empty(n_resamples)
    step = max(1, _CHUNK_VALUES // (n_runs * longest))
    slots = np.arange(longest)
    for start in range(0, n_resamples, step):
        w, n = which[start:start + step], drawn[start:start + step]
        shape = (len(w), n_runs, longest)
        # level 2: each drawn run's own episodes; a slot past a run's length is drawn but not counted
        episode = gen.integers(0, np.broadcast_to(n[..., None], shape))
        used = slots < n[..., None]
        values = table[w[..., None], episode]
        out[start:start + step] = np.where(used, values, 0.0).sum(axis=(1, 2)) / n.sum(axis=1)
    return out


def hierarchical_bootstrap_ci(
    runs: Any,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
) -> tuple[float, float]:
    """Percentile CI of the mean from a two-level bootstrap: runs, then episodes within each run.

    ``runs`` holds one 1-D sequence per run (training seed): its episodes' values (returns, costs,
    or booleans for a rate). The interval is the ``(1 - confidence) / 2`` and
    ``(1 + confidence) / 2`` percentiles (numpy's linear interpolation, as scipy's percentile
    bootstrap) of :func:`hierarchical_means`. It is seeded: the same ``seed`` gives the same interval.

    How it relates to the other intervals:

    - with one episode per run it is the bootstrap over runs (the level-2 draw has nothing to vary);
    - with one run it is a bootstrap over that run's episodes;
    - when the episodes of a run are identical it is again the bootstrap over runs, and wider than
      the pooled-episode :func:`bootstrap_ci`, which counts R x n values as independent.

    All values equal gives the degenerate ``(x, x)``, as :func:`bootstrap_ci` does.

    Raises:
        ValueError: no runs, an empty run, NaN/inf, confidence outside (0, 1), n_resamples < 1.

    Example:
        >>> runs = [[0.0] * 20, [10.0] * 20, [20.0] * 20, [30.0] * 20, [40.0] * 20]
        >>> low, high = hierarchical_bootstrap_ci(runs, n_resamples=2000)
        >>> bool(low < 12.0 and high > 28.0)   # spread of the 5 runs, not of 100 episodes
        True
    """
    data = _as_runs(runs, "runs")
    confidence = _check_confidence(confidence)
    n_resamples = _check_n_resamples(n_resamples)
    first = data[0][0]
    if all(np.all(r == first) for r in data):
        return (float(first), float(first))
    return _percentile_ci(hierarchical_means(data, n_resamples, seed), confidence)


def hierarchical_bootstrap_diff_ci(
    a: Any,
    b: Any,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
    percent_points: bool = False,
) -> tuple[float, float]:
    """Percentile CI of ``mean(a) - mean(b)``, each side resampled on two levels on its own.

    ``a`` and ``b`` are runs of episodes, as in :func:`hierarchical_bootstrap_ci`; the two methods'
    runs are independent, so each side gets its own :func:`hierarchical_means` (``a``'s draws first,
    then ``b``'s, from one generator seeded by ``seed``) and the interval is the percentiles of
    their differences. ``percent_points=True``: the difference of two rates x 100 (boolean / 0-1
    values only).

    Example:
        >>> ours = [[True] * 2 + [False] * 18, [False] * 20, [True] + [False] * 19]
        >>> base = [[True] * 8 + [False] * 12, [True] * 5 + [False] * 15, [True] * 9 + [False] * 11]
        >>> low, high = hierarchical_bootstrap_diff_ci(ours, base, percent_points=True)
        >>> bool(low < -30.0 < high < 0.0)
        True
    """
    ra, rb = _as_runs(a, "a"), _as_runs(b, "b")
    confidence = _check_confidence(confidence)
    n_resamples = _check_n_resamples(n_resamples)
    if percent_points:
        for name, runs in (("a", ra), ("b", rb)):
            if not all(_is_binary(r) for r in runs):
                raise ValueError(f"percent_points=True is for rates: every run of {name} must be boolean or 0/1")
    scale = 100.0 if percent_points else 1.0
    gen = np.random.default_rng(seed)
    diff = hierarchical_means(ra, n_resamples, rng=gen) - hierarchical_means(rb, n_resamples, rng=gen)
    low, high = _percentile_ci(diff, confidence)
    return (low * scale, high * scale)
