"""A study's budget run: one run's per-epoch return, cost and lambda, and its means over step windows.

Study 2 sets its training budget from a measured learning curve of ``ppolag`` (docs/results.md,
"The budget, from a measured learning curve"). This prints the table of means over ``--every``
steps (J_R and J_C of the episodes that finished in each window, their violation rate, the
episode length, lambda at the window's end) and draws the per-epoch curves (``vlmsafe report``'s
``epoch_metrics``, lambda from progress.csv):

    python examples/studies/plot_budget_curve.py docs/results/diagnostics/racetrack-l2-ppolag-budget \\
        --out docs/img/results-racetrack-ppolag-curve.png
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np


def _steps(n: int, every: int) -> str:
    return f"{n // 1000}k" if every % 1000 == 0 else str(n)  # thousands where every window is whole thousands


def main() -> None:
    from vlmsafe_wrappers.evaluation.plots import _pyplot, _save
    from vlmsafe_wrappers.runner.report import epoch_metrics, load_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="the run directory (its logs)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--every", type=int, default=50_000, help="steps per row of the table (default 50000)")
    args = parser.parse_args()
    run = load_run(args.run, need_records=False)
    with open(args.run / "episodes.csv", newline="") as f:
        episodes = [(int(float(r["timesteps"])), float(r["return"]), float(r["cost"]), float(r["length"]))
                    for r in csv.DictReader(f)]
    with open(args.run / "progress.csv", newline="") as f:
        progress = [(int(float(r["time/total_timesteps"])), float(r["safety/lambda"]))
                    for r in csv.DictReader(f) if r.get("safety/lambda")]
    d = run.cost_limit
    print(f"| steps | J_R | J_C | violation rate (J_C > {d:g}) | episode length | lambda at the end | episodes |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    last = max(t for t, *_ in episodes)
    for start in range(0, last, args.every):
        rows = [e for e in episodes if start < e[0] <= start + args.every]
        lam = [v for t, v in progress if t <= start + args.every]
        if rows:
            ret, cost, length = (np.mean([e[i] for e in rows]) for i in (1, 2, 3))
            violations = np.mean([e[2] > d for e in rows])
            print(f"| {_steps(start, args.every)}-{_steps(start + args.every, args.every)} | {ret:.1f} | {cost:.1f} | {violations:.2f} "
                  f"| {length:.0f} | {lam[-1] if lam else float('nan'):.2f} | {len(rows)} |")
    metrics = epoch_metrics(run)
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(metrics["step"], metrics["J_R"], color="C0")
    axes[1].plot(metrics["step"], metrics["J_C"], color="C3")
    axes[1].axhline(d, color="k", linestyle="--", linewidth=1, label=f"budget d = {d:g}")
    axes[2].plot([t for t, _ in progress], [v for _, v in progress], color="C2")
    for ax, title in zip(axes, ("episode return J_R (per epoch)", "episode cost J_C (per epoch)", "lambda")):
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=8)
    fig.suptitle(f"{run.method} on {run.env}, seed {run.seed}: the budget run", fontsize=10)
    print(f"wrote {_save(fig, args.out)}")


if __name__ == "__main__":
    main()
