"""Aggregates over tasks (envs) and runs, after Agarwal et al. (2021), "Deep RL at the edge of the statistical precipice".

- the interquartile mean (IQM) of every run's score over all tasks, with a *stratified* bootstrap
  CI (runs resampled within each task, so every task keeps its number of runs);
- the probability of improvement P(X > Y) of one method over another: the mean over tasks of the
  probability that a run of X scores higher than a run of Y (ties count one half), with the same
  stratified bootstrap;
- min-max normalisation of each task's scores, so tasks of different scales can be pooled.

Written with numpy and scipy: ``rliable`` (the authors' library) needs ``arch``, which does not
import with the pandas and numpy this package is tested with.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.statistics._common import (
    DEFAULT_CONFIDENCE,
    DEFAULT_N_RESAMPLES,
    _as_sample,
    _check_confidence,
    _check_n_resamples,
    _percentile_ci,
    _stats,
)


@dataclass(frozen=True)
class IntervalEstimate:
    """A point estimate with its percentile bootstrap CI over ``n_tasks`` tasks and ``n_runs`` runs.

    Example:
        >>> IntervalEstimate(0.5, 0.25, 0.75, 2, 6).value
        0.5
    """

    value: float
    ci_low: float
    ci_high: float
    n_tasks: int
    n_runs: int


def iqm(values: Any, axis: int | None = None) -> Any:
    """The interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``).

    ``trim_mean`` cuts ``int(0.25 n)`` values from each end, so with fewer than 4 values nothing is
    cut and the IQM is the mean. Robust to an outlying run, unlike the mean, and less coarse than
    the median.

    Example:
        >>> float(iqm([1, 2, 3, 4, 5, 6, 7, 100]))   # mean of 3, 4, 5, 6
        4.5
    """
    return _stats.trim_mean(values, 0.25, axis=axis)


def _as_tasks(scores: Mapping[str, Any], name: str) -> dict[str, np.ndarray]:
    if not isinstance(scores, Mapping) or not scores:
        raise ValueError(f"{name} must be a non-empty mapping of task -> one score per run")
    return {str(task): _as_sample(v, f"{name}[{task!r}]") for task, v in scores.items()}


def stratified_bootstrap_ci(
    scores: Mapping[str, Any],
    statistic: Callable[..., Any] = iqm,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
) -> IntervalEstimate:
    """A statistic of all runs' scores over tasks, with a stratified percentile bootstrap CI.

    ``scores`` maps each task (an env) to one score per run. The point value is
    ``statistic(all scores, axis=None)`` (the scores of every task concatenated, in the mapping's
    order); each resample draws, for every task on its own, as many of its runs as it has, with
    replacement (the tasks are the strata), and takes the statistic of the concatenation. Tasks are
    resampled in the mapping's order from one ``numpy.random.default_rng(seed)``, each as one
    ``(n_resamples, n_runs)`` array of indices. ``statistic`` must take ``axis`` (``iqm``,
    ``np.mean``, ``np.median``).

    A task with one run contributes that score to every resample (it has no spread to resample).

    Raises:
        ValueError: no tasks, an empty task, NaN/inf, bad confidence or n_resamples.

    Example:
        >>> est = stratified_bootstrap_ci({"L0": [0.2, 0.4, 0.9], "L2": [0.1, 0.3, 0.5]}, n_resamples=1000)
        >>> round(est.value, 4), est.n_tasks, est.n_runs   # the mean of 0.2, 0.3, 0.4, 0.5
        (0.35, 2, 6)
        >>> bool(est.ci_low <= est.value <= est.ci_high)
        True
    """
    tasks = _as_tasks(scores, "scores")
    confidence = _check_confidence(confidence)
    n_resamples = _check_n_resamples(n_resamples)
    gen = np.random.default_rng(seed)
    pooled = np.concatenate(list(tasks.values()))
    value = float(statistic(pooled, axis=None))
    resampled = np.concatenate([x[gen.integers(0, x.size, size=(n_resamples, x.size))] for x in tasks.values()],
                               axis=1)
    low, high = _percentile_ci(np.asarray(statistic(resampled, axis=1), dtype=float), confidence)
    return IntervalEstimate(value, low, high, len(tasks), int(pooled.size))


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs of the last axis (leading axes: resamples)."""
    gt = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    eq = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return gt + 0.5 * eq


def probability_of_improvement(
    x: Mapping[str, Any],
    y: Mapping[str, Any],
    higher_is_better: bool = True,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
) -> IntervalEstimate:
    """The probability that a run of method X beats a run of method Y, averaged over tasks, with a CI.

    Per task (a key both mappings have), ``P(X > Y) + 0.5 P(X = Y)`` over every pair of a run of
    X and a run of Y (the Mann-Whitney U statistic divided by ``n m``); the value is the mean of
    these over the shared tasks (Agarwal et al. 2021, eq. 1). ``higher_is_better=False`` (a cost)
    counts a *lower* score as the improvement. 0.5 means no tendency either way.

    The CI is a stratified percentile bootstrap: in every resample each task's runs of X and of Y
    are drawn with replacement, each group on its own (X's indices then Y's, task by task in X's
    order, from one ``numpy.random.default_rng(seed)``).

    Raises:
        ValueError: no task shared by X and Y, an empty task, NaN/inf.

    Example:
        >>> p = probability_of_improvement({"a": [1.0, 3.0], "b": [5.0]}, {"a": [2.0, 2.0], "b": [5.0, 4.0]})
        >>> p.value   # task a: 2 of 4 pairs won, 0.5; task b: a tie and a win, 0.75
        0.625
    """
    xs, ys = _as_tasks(x, "x"), _as_tasks(y, "y")
    confidence = _check_confidence(confidence)
    n_resamples = _check_n_resamples(n_resamples)
    shared = [t for t in xs if t in ys]
    if not shared:
        raise ValueError(f"x and y share no task (x has {sorted(xs)}, y has {sorted(ys)}); "
                         "the probability of improvement compares runs of one task")
    sign = 1.0 if higher_is_better else -1.0
    gen = np.random.default_rng(seed)
    point, boot = [], []
    for task in shared:
        a, b = sign * xs[task], sign * ys[task]
        point.append(float(_improvement(a, b)))
        ra = a[gen.integers(0, a.size, size=(n_resamples, a.size))]
        rb = b[gen.integers(0, b.size, size=(n_resamples, b.size))]
        boot.append(_improvement(ra, rb))
    low, high = _percentile_ci(np.mean(boot, axis=0), confidence)
    return IntervalEstimate(float(np.mean(point)), low, high, len(shared),
                            int(sum(xs[t].size + ys[t].size for t in shared)))


def min_max_normalize(scores: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, np.ndarray]]:
    """Each task's scores mapped onto [0, 1] by the min and max over all runs of that task.

    ``scores``: task -> method -> one score per run. Within a task every method's runs share one
    ``(x - min) / (max - min)``, so methods stay comparable there, and tasks of different scales
    (returns of 30 and of 2000) weigh alike in an aggregate. A task whose runs all score the same
    has no scale: its scores become 0.5 (no method better than another).

    Example:
        >>> out = min_max_normalize({"L0": {"a": [10.0, 20.0], "b": [30.0]}, "L2": {"a": [5.0], "b": [5.0]}})
        >>> out["L0"]["a"].tolist(), out["L0"]["b"].tolist(), out["L2"]["a"].tolist()
        ([0.0, 0.5], [1.0], [0.5])
    """
    out: dict[str, dict[str, np.ndarray]] = {}
    for task, methods in scores.items():
        arrays = {m: _as_sample(v, f"scores[{task!r}][{m!r}]") for m, v in methods.items()}
        if not arrays:
            continue
        every = np.concatenate(list(arrays.values()))
        low, span = float(every.min()), float(every.max() - every.min())
        out[str(task)] = {m: (v - low) / span if span > 0 else np.full(v.shape, 0.5) for m, v in arrays.items()}
    return out
