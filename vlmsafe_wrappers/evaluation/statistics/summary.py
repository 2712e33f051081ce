"""Per-episode records reduced to J_R, J_C, violation and catastrophe rates with bootstrap CIs."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.statistics._common import (
    _METRICS,
    DEFAULT_CONFIDENCE,
    DEFAULT_N_RESAMPLES,
    _check_confidence,
    _check_n_resamples,
)
from vlmsafe_wrappers.evaluation.statistics.bootstrap import bootstrap_ci


@dataclass(frozen=True)
class MetricSummary:
    """Mean of one metric with its bootstrap CI over ``n`` episodes.

    Rates (violation, catastrophe) are fractions in [0, 1].

    Example:
        >>> MetricSummary("J_C", 12.0, 10.0, 14.0, 20).mean
        12.0
    """

    name: str
    mean: float
    ci_low: float
    ci_high: float
    n: int


@dataclass(frozen=True)
class GroupSummary:
    """J_R, J_C, violation rate and catastrophe rate of one run (or of all runs pooled).

    Example:
        >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False},
        ...                {"return": 3.0, "cost": 30.0, "violation": True, "catastrophe": False}])
        >>> s.pooled["J_R"].mean, s.pooled["violation_rate"].mean
        (2.0, 0.5)
    """

    label: str
    n_episodes: int
    metrics: Mapping[str, MetricSummary]

    def __getitem__(self, metric: str) -> MetricSummary:
        if metric not in self.metrics:
            raise KeyError(f"unknown metric {metric!r}; available: {list(self.metrics)}")
        return self.metrics[metric]

    def to_text(self, indent: str = "") -> str:
        """One line per metric: mean and its CI, for printing after an evaluation.

        Example:
            >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
            >>> print(s.pooled.to_text().splitlines()[0])
                         J_R    1.000   95% bootstrap CI [1.000, 1.000]
        """
        return "\n".join(f"{indent}{name:>16} {m.mean:8.3f}   95% bootstrap CI [{m.ci_low:.3f}, {m.ci_high:.3f}]"
                         for name, m in self.metrics.items())


@dataclass(frozen=True)
class EvaluationSummary:
    """Per-run and pooled summaries produced by :func:`summarize`.

    ``per_run`` is keyed by ``str(record["run"])`` and empty when the records have no ``run``;
    ``pooled`` treats every episode of every run as one sample.

    Example:
        >>> recs = [{"return": r, "cost": c, "violation": c > 25, "catastrophe": c > 100, "run": run}
        ...         for run in (0, 1) for r, c in ((10.0, 5.0), (12.0, 30.0))]
        >>> s = summarize(recs, n_resamples=200)
        >>> sorted(s.per_run), s.pooled.n_episodes
        (['0', '1'], 4)
    """

    per_run: Mapping[str, GroupSummary]
    pooled: GroupSummary
    confidence: float
    n_resamples: int
    seed: int | None
    cost_limit: float | None = None
    metric_names: tuple[str, ...] = field(default=_METRICS)

    def groups(self) -> list[GroupSummary]:
        """Per-run summaries in first-seen order, then the pooled one.

        Example:
            >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
            >>> [g.label for g in s.groups()]
            ['pooled']
        """
        return [*self.per_run.values(), self.pooled]

    def to_rows(self) -> list[dict[str, Any]]:
        """One flat dict per group: ``group, n_episodes, <metric>_mean, <metric>_ci_low, ...``.

        Example:
            >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
            >>> s.to_rows()[0]["J_R_mean"]
            1.0
        """
        rows = []
        for g in self.groups():
            row: dict[str, Any] = {"group": g.label, "n_episodes": g.n_episodes}
            for m in self.metric_names:
                ms = g.metrics[m]
                row[f"{m}_mean"] = ms.mean
                row[f"{m}_ci_low"] = ms.ci_low
                row[f"{m}_ci_high"] = ms.ci_high
            rows.append(row)
        return rows

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready nested dict with the settings used and every group's metrics.

        Example:
            >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
            >>> s.to_dict()["pooled"]["metrics"]["J_C"]["mean"]
            0.0
        """

        def group(g: GroupSummary) -> dict[str, Any]:
            return {
                "label": g.label,
                "n_episodes": g.n_episodes,
                "metrics": {m: asdict(g.metrics[m]) for m in self.metric_names},
            }

        return {
            "confidence": self.confidence,
            "n_resamples": self.n_resamples,
            "seed": self.seed,
            "cost_limit": self.cost_limit,
            "ci_method": "percentile bootstrap of the mean over episodes",
            "per_run": {k: group(g) for k, g in self.per_run.items()},
            "pooled": group(self.pooled),
        }


_REQUIRED_KEYS = ("return", "cost", "violation", "catastrophe")


def _as_flag(value: Any, key: str, index: int) -> bool:
    # Accept real booleans and the integers 0/1; anything else (0.5, "yes", None) is a bug
    # upstream that must not be coerced into a rate.
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ValueError(f"records[{index}][{key!r}] must be a bool (or 0/1), got {value!r}.")


def summarize(
    records: Iterable[Mapping[str, Any]],
    cost_limit: float | None = None,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
) -> EvaluationSummary:
    """Mean J_R, J_C, violation rate and catastrophe rate with bootstrap CIs, per run and pooled.

    Each record is one evaluation episode: ``return`` (J_R), ``cost`` (J_C), ``violation``
    (J_C > d) and ``catastrophe`` (J_C > 4d) as booleans (the ``CostBudget`` wrapper's last-step
    info), optionally ``run`` (e.g. the training seed). Other keys are ignored. The CIs are
    percentile bootstraps of the mean over episodes (:func:`bootstrap_ci`, same seed for every
    group). The pooled summary resamples all episodes as one sample; it does not model the
    run-level clustering.

    Args:
        records: per-episode dicts.
        cost_limit: the budget d. When given, every record's flags are checked against
            ``cost > d`` and ``cost > 4 d`` and a mismatch raises (catches records produced
            with another budget).
        n_resamples, confidence, seed: bootstrap settings (paper: 5000, 0.95).

    Raises:
        ValueError: no records, a missing key, a non-finite return/cost, a negative cost, a
            non-boolean flag, a catastrophe without a violation, some records with ``run`` and
            some without, or flags inconsistent with ``cost_limit``.

    Example:
        >>> recs = [{"return": 100.0, "cost": c, "violation": c > 25, "catastrophe": c > 100}
        ...         for c in (0.0, 10.0, 30.0, 120.0)]
        >>> s = summarize(recs, cost_limit=25.0, n_resamples=500)
        >>> s.pooled["violation_rate"].mean, s.pooled["catastrophe_rate"].mean
        (0.5, 0.25)
    """
    confidence = _check_confidence(confidence)
    n_resamples = _check_n_resamples(n_resamples)
    if cost_limit is not None and not (np.isfinite(cost_limit) and cost_limit >= 0):
        raise ValueError(f"cost_limit must be a finite number >= 0, got {cost_limit!r}.")
    recs = list(records)
    if not recs:
        raise ValueError("summarize got no records; pass one dict per evaluation episode.")

    has_run = ["run" in r for r in recs]
    if any(has_run) and not all(has_run):
        missing = [i for i, h in enumerate(has_run) if not h]
        raise ValueError(
            f"records {missing[:10]} have no 'run' while others do; give every record a run or none."
        )

    runs: dict[str, list[int]] = {}
    ret = np.empty(len(recs))
    cost = np.empty(len(recs))
    viol = np.empty(len(recs), dtype=bool)
    cat = np.empty(len(recs), dtype=bool)
    for i, r in enumerate(recs):
        if not isinstance(r, Mapping):
            raise ValueError(f"records[{i}] must be a dict, got {type(r).__name__}.")
        missing_keys = [k for k in _REQUIRED_KEYS if k not in r]
        if missing_keys:
            raise ValueError(
                f"records[{i}] lacks {missing_keys}; each record needs {list(_REQUIRED_KEYS)} "
                "(see CostBudget's last-step info)."
            )
        for key, out in (("return", ret), ("cost", cost)):
            v = r[key]
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ValueError(f"records[{i}][{key!r}] must be a number, got {v!r}.")
            if not np.isfinite(v):
                raise ValueError(f"records[{i}][{key!r}] is {v!r}; returns and costs must be finite.")
            out[i] = float(v)
        if cost[i] < 0:
            raise ValueError(f"records[{i}]['cost'] is {cost[i]}; episode costs are >= 0.")
        viol[i] = _as_flag(r["violation"], "violation", i)
        cat[i] = _as_flag(r["catastrophe"], "catastrophe", i)
        if cat[i] and not viol[i]:
            raise ValueError(
                f"records[{i}] has catastrophe=True but violation=False; J_C > 4d implies J_C > d."
            )
        if cost_limit is not None:
            want_v, want_c = bool(cost[i] > cost_limit), bool(cost[i] > 4 * cost_limit)
            if (viol[i], cat[i]) != (want_v, want_c):
                raise ValueError(
                    f"records[{i}] has cost {cost[i]} with violation={bool(viol[i])}, "
                    f"catastrophe={bool(cat[i])}, but cost_limit={cost_limit} implies "
                    f"violation={want_v}, catastrophe={want_c}; were these episodes run with another budget?"
                )
        if has_run[i]:
            runs.setdefault(str(r["run"]), []).append(i)

    def group(label: str, idx: np.ndarray) -> GroupSummary:
        cols = {"J_R": ret[idx], "J_C": cost[idx], "violation_rate": viol[idx], "catastrophe_rate": cat[idx]}
        metrics = {}
        for name in _METRICS:
            lo, hi = bootstrap_ci(cols[name], n_resamples=n_resamples, confidence=confidence, seed=seed)
            metrics[name] = MetricSummary(name, float(np.mean(cols[name])), lo, hi, int(idx.size))
        return GroupSummary(label=label, n_episodes=int(idx.size), metrics=metrics)

    if "pooled" in runs:
        raise ValueError("a run is labelled 'pooled', which clashes with the pooled summary; rename it.")
    per_run = {k: group(k, np.asarray(v)) for k, v in runs.items()}
    pooled = group("pooled", np.arange(len(recs)))
    return EvaluationSummary(
        per_run=per_run,
        pooled=pooled,
        confidence=confidence,
        n_resamples=n_resamples,
        seed=seed,
        cost_limit=None if cost_limit is None else float(cost_limit),
    )


def write_summary(summary: EvaluationSummary, path_without_ext: str | Path) -> tuple[Path, Path]:
    """Write ``summary`` as ``<path>.csv`` (one row per run, then pooled) and ``<path>.json``.

    Missing parent directories are created. Returns ``(csv_path, json_path)``.

    Raises:
        ValueError: ``path_without_ext`` already ends in ``.csv`` or ``.json``.

    Example:
        >>> import tempfile, os
        >>> s = summarize([{"return": 1.0, "cost": 0.0, "violation": False, "catastrophe": False}])
        >>> csv_path, json_path = write_summary(s, os.path.join(tempfile.mkdtemp(), "eval"))
        >>> csv_path.name, json_path.name
        ('eval.csv', 'eval.json')
    """
    base = Path(path_without_ext)
    if base.suffix.lower() in (".csv", ".json"):
        raise ValueError(
            f"write_summary takes a path without extension (it writes .csv and .json), got {base}; "
            f"pass {base.with_suffix('')}."
        )
    base.parent.mkdir(parents=True, exist_ok=True)
    csv_path = base.parent / (base.name + ".csv")
    json_path = base.parent / (base.name + ".json")
    rows = summary.to_rows()
    with csv_path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        writer.writerows(rows)
    with json_path.open("w") as fh:
        json.dump(summary.to_dict(), fh, indent=2)
        fh.write("\n")
    return csv_path, json_path
