"""The report over several runs: a markdown table like the paper's, with CIs, tests and figures."""

from __future__ import annotations

import json
import os
from collections import defaultdict
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from vlmsafe_wrappers.rundir import RunDir

RECORDS_FILE = "records.json"


def read_records(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The held-out episode records that ``vlmsafe eval`` wrote into ``RUN_DIR/eval/records.json``."""
    path = RunDir(run_dir).eval_dir / RECORDS_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: run `vlmsafe eval {run_dir}` first")
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def _fmt(metric, percent: bool = False) -> str:
    scale = 100.0 if percent else 1.0
    unit = "%" if percent else ""
    return f"{metric.mean * scale:.1f}{unit} [{metric.ci_low * scale:.1f}, {metric.ci_high * scale:.1f}]"


def make_report(
    run_dirs: Sequence[str | os.PathLike],
    out: str | os.PathLike,
    baseline: str | None = None,
    n_resamples: int = 5000,
    seed: int = 0,
) -> Path:
    """Write ``out/report.md`` (+ summary CSV/JSON, pairwise CSVs and PNGs) over ``run_dirs``.

    Runs are grouped by the method in their ``config.json``. The main table pools each method's
    held-out episodes (mean and 95% bootstrap CI of J_R, J_C, violation and catastrophe rate);
    the pairwise tables compare methods on per-run means (one value per training run, as the
    paper's permutation tests do): one-sided "less" against ``baseline`` when given (is the
    method's cost lower?), two-sided between all pairs otherwise.

    Example:
        >>> make_report(["runs/ppolag-42", "runs/vlmppolag+conf-42"], "report/", baseline="ppolag")  # doctest: +SKIP
    """
    from vlmsafe_wrappers.evaluation import plots
    from vlmsafe_wrappers.evaluation.statistics import pairwise_table, summarize, write_summary

    if not run_dirs:
        raise ValueError("make_report needs at least one run directory")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    by_method: dict[str, list[tuple[str, list[dict[str, Any]]]]] = defaultdict(list)
    cost_limits = set()
    for run_dir in run_dirs:
        config = RunDir(run_dir).read_config()
        cost_limits.add(float(config.get("cost_limit", np.nan)))
        label = Path(run_dir).name
        records = [{**r, "run": label} for r in read_records(run_dir)]
        by_method[config["method"]].append((label, records))
    if baseline is not None and baseline not in by_method:
        raise ValueError(f"baseline {baseline!r} is not among the runs' methods {sorted(by_method)}")

    lines = ["# Held-out evaluation report", ""]
    lines.append(f"Runs: {len(run_dirs)}; cost budget d = {', '.join(f'{d:g}' for d in sorted(cost_limits))}. "
                 f"Means over held-out episodes with 95% percentile bootstrap CIs ({n_resamples} resamples).")
    lines += ["", "| method | runs | episodes | J_R | J_C | violation rate | catastrophe rate |", "|---|---|---|---|---|---|---|"]
    per_run_means: dict[str, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for method, runs in by_method.items():
        records = [r for _, rs in runs for r in rs]
        summary = summarize(records, n_resamples=n_resamples, seed=seed)
        write_summary(summary, out / f"summary-{method}")
        p = summary.pooled
        lines.append(f"| {method} | {len(runs)} | {p.n_episodes} | {_fmt(p['J_R'])} | {_fmt(p['J_C'])} "
                     f"| {_fmt(p['violation_rate'], True)} | {_fmt(p['catastrophe_rate'], True)} |")
        for _, rs in runs:
            per_run_means["J_R"][method].append(float(np.mean([r["return"] for r in rs])))
            per_run_means["J_C"][method].append(float(np.mean([r["cost"] for r in rs])))
            per_run_means["catastrophe_rate"][method].append(float(np.mean([r["catastrophe"] for r in rs])))

    if len(by_method) >= 2:
        for metric, groups in per_run_means.items():
            if baseline is not None:
                pairs = [(m, baseline) for m in groups if m != baseline]
                alternative = "greater" if metric == "J_R" else "less"
            else:
                pairs, alternative = None, "two-sided"
            table = pairwise_table(dict(groups), metric, alternative=alternative, pairs=pairs,
                                   n_resamples=n_resamples, seed=seed)
            table.to_csv(out / f"pairwise-{metric}.csv")
            lines += ["", f"## {metric}: per-run means compared ({alternative})", "", table.to_markdown()]

    figures = []
    logged = {Path(d).name: (d, plots.read_progress(d)) for d in run_dirs if RunDir(d).progress.is_file()}
    with_lambda = {label: d for label, (d, cols) in logged.items() if "safety/lambda" in cols}
    if with_lambda:  # plain PPO runs have no multiplier to draw
        figures.append(plots.plot_lambda(with_lambda, out / "lambda.png"))
    with_costs = {label: d for label, (d, cols) in logged.items()
                  if {"rollout/ep_rew_mean", "safety/ep_cost_mean"} <= set(cols)}
    if with_costs:
        d = next(iter(cost_limits)) if len(cost_limits) == 1 else None
        figures.append(plots.plot_learning_curves(with_costs, out / "learning_curves.png", cost_limit=d))
    if figures:
        lines += ["", "## Figures", ""] + [f"![{f.stem}]({f.name})" for f in figures]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return report
