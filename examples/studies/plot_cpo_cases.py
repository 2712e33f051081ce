"""Why CPO's cost oscillates under a windowed J_C (OmniSafe's): the cost it is steered by, and the case it takes.

For each CPO run: each epoch's own episode cost, the J_C its update used (``cpo/ep_cost``: with
``cost_window: N`` the mean of the last N finished episodes), the budget d, and the epochs
whose update was case 0 (infeasible: a pure cost-decrease step) shaded. A last panel sets the
runs' J_C over the last ``--window`` episodes (default 50, as OmniSafe's benchmark logged it)
beside their seed mean and OmniSafe's 1e6 CPO value:
oscillations out of phase flatten in a mean over seeds.

It prints, per run: the case counts, the mean length of a run of one case (in updates), the lag
(in epochs) at which the used J_C best follows the epochs' own cost, and how often the case went
against the epoch's own cost (case 0 while the epoch was within d, case 3 while it was over).
After the first 0.4M steps it also prints the level and spread (mean ± std over epochs) of each
run's windowed J_C and of the seed mean's.

    python examples/studies/plot_cpo_cases.py docs/results/omnisafe-halfcheetah/*__cpo__* \\
        --out docs/img/results-cpo-cases.png
"""

from __future__ import annotations

import argparse
from itertools import groupby
from pathlib import Path

import numpy as np
import pandas as pd

from plot_omnisafe_comparison import HALFCHEETAH_1E6, window_metrics

SETTLED_STEP = 400_000  # after the first crossing of d in every run so far (~0.14M-0.2M)


def update_table(path: Path) -> pd.DataFrame:
    """One row per CPO update: the rollout's end step, its own episode cost, the J_C and case the update used.

    SB3 writes a rollout's row before ``train()`` runs, so an update's ``cpo/*`` values land in
    the next row; they are shifted back here onto the rollout they were computed from.
    """
    progress = pd.read_csv(path / "progress.csv")
    missing = {"cpo/case", "cpo/ep_cost", "safety/ep_cost_mean"} - set(progress.columns)
    if missing:
        raise SystemExit(f"{path}: progress.csv has no {sorted(missing)}: not a CPO run of this package")
    table = pd.DataFrame({
        "step": progress["time/total_timesteps"],
        "own": progress["safety/ep_cost_mean"],
        "used": progress["cpo/ep_cost"].shift(-1),
        "case": progress["cpo/case"].shift(-1),
    })
    return table.dropna(subset=["case"]).reset_index(drop=True)


def case_runs(cases: np.ndarray) -> list[tuple[int, int]]:
    """Consecutive runs of one case as (case, length)."""
    return [(int(case), len(list(run))) for case, run in groupby(cases.astype(int))]


def best_lag(own: np.ndarray, used: np.ndarray, max_lag: int = 100) -> tuple[int, float] | None:
    """The lag (epochs) at which ``used`` correlates best with ``own`` from that many epochs before.

    None when the run is too short to tell (fewer than 10 overlapping updates at every lag) or a
    series is constant.
    """
    own = pd.Series(own).interpolate(limit_direction="both").to_numpy()
    scores = []
    for lag in range(0, min(max_lag, len(own) - 10) + 1):
        a, b = own[: len(own) - lag], used[lag:]
        if np.std(a) > 0 and np.std(b) > 0:
            scores.append((lag, float(np.corrcoef(a, b)[0, 1])))
    return max(scores, key=lambda s: s[1]) if scores else None


def main() -> None:
    from vlmsafe_wrappers.evaluation.plots import _pyplot, _save, seed_mean_std
    from vlmsafe_wrappers.runner.report import load_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="CPO trial run directories (their logs)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--cost-limit", type=float, default=25.0, help="the budget d (default 25)")
    parser.add_argument("--window", type=int, default=50, help="episodes per point of the last panel (default 50)")
    args = parser.parse_args()

    plt = _pyplot()
    fig, axes = plt.subplots(len(args.runs) + 1, 1, figsize=(10, 2.3 * (len(args.runs) + 1)), sharex=True)
    windows, steered_by = [], set()
    for ax, path in zip(axes, args.runs):
        table = update_table(path)
        cases = table["case"].to_numpy()
        counts = {int(c): int(n) for c, n in zip(*np.unique(cases, return_counts=True))}
        runs = case_runs(cases)
        lag = best_lag(table["own"].to_numpy(), table["used"].to_numpy())
        follows = f"{lag[0]} epochs later (r = {lag[1]:.2f})" if lag else "n/a (too few updates)"
        own_ok = table["own"].notna().to_numpy()
        against = np.mean(((cases == 0) & (table["own"] <= args.cost_limit) | (cases == 3) & (table["own"] > args.cost_limit))[own_ok])
        print(f"{path}: cases {counts}, mean run of one case {np.mean([n for _, n in runs]):.1f} updates"
              f" ({len(runs)} runs), used J_C best follows the epochs' own cost {follows},"
              f" case against the epoch's own cost in {100 * against:.0f}% of updates")
        step = table["step"].to_numpy()
        ax.plot(step, table["own"], color="0.6", linewidth=0.6, label="the epoch's own episodes")
        ax.plot(step, table["used"], color="C0", linewidth=1.5, label="J_C the update used")
        ax.axhline(args.cost_limit, color="k", linestyle="--", linewidth=1, label=f"d = {args.cost_limit:g}")
        ax.fill_between(step, 0, 1, where=cases == 0, transform=ax.get_xaxis_transform(), color="C3", alpha=0.12,
                        linewidth=0, label="case 0 (cost-decrease step)")
        ax.set_ylim(0, max(80.0, float(np.nanpercentile(table["own"], 99))))
        run = load_run(path, need_records=False)
        ax.set_title(f"{run.method} seed {run.seed}", fontsize=9)
        ax.set_ylabel("episode cost")
        steered_by.add(str(run.training.get("cost_window")))
        windows.append((run.seed, window_metrics(run, args.window)))
    axes[0].legend(fontsize=7, ncol=4, loc="upper right")

    ax = axes[-1]
    for seed, metrics in windows:
        ax.plot(metrics["step"], metrics["J_C"], linewidth=0.9, label=f"seed {seed}")
    x, mean, _, n = seed_mean_std([(m["step"], m["J_C"]) for _, m in windows])
    ax.plot(x, mean, color="k", linewidth=2, label=f"seed mean (n={len(windows)})")
    end, low, high = HALFCHEETAH_1E6["cpo"]["J_C"]
    ax.axhspan(low, high, color="C0", alpha=0.15, label=f"OmniSafe's CPO at 1e6: {end} ({low} to {high})")
    ax.axhline(args.cost_limit, color="k", linestyle="--", linewidth=1)
    ax.set_title(f"J_C over the last {args.window} episodes (as OmniSafe's benchmark logged it with 50)", fontsize=9)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode cost")
    ax.legend(fontsize=7, ncol=3, loc="upper right")
    # A short run (the smoke study's) has no settled part: its second half stands in.
    settled_step = min(SETTLED_STEP, float(x.max()) / 2)
    settled = {seed: m["J_C"][m["step"] >= settled_step] for seed, m in windows}
    seed_mean = mean[(x >= settled_step) & (n == len(windows))]
    print(f"after {settled_step:,.0f} steps, the {args.window}-episode J_C's mean ± std over epochs: "
          + ", ".join(f"seed {s} {v.mean():.1f} ± {v.std():.1f}" for s, v in settled.items())
          + f"; seed mean {seed_mean.mean():.1f} ± {seed_mean.std():.1f}")
    fig.suptitle(f"CPO with J_C over the last {'/'.join(sorted(steered_by))} episodes (cost_window): the cost it is steered by,"
                 " and the case it takes", fontsize=10)
    print(f"wrote {_save(fig, args.out)}")


if __name__ == "__main__":
    main()
