"""Study 1's figure: our learning curves on HalfCheetah-velocity beside OmniSafe's published 1e6-step values.

For each algorithm, the seed mean ± std (ddof 1) of the per-epoch J_R and J_C of the given
trials (``vlmsafe report``'s ``epoch_metrics``: the episodes that finished in each 2048-step
epoch), and at 1.024e6 steps OmniSafe's published value: the end of its mean curve, read by
``read_omnisafe_curves.py``, with the range its figure's band spans there, read by eye.

    python examples/studies/plot_omnisafe_comparison.py docs/results/omnisafe-halfcheetah/* \\
        --out docs/img/results-omnisafe-halfcheetah.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

#: OmniSafe's 1e6-step HalfCheetah-velocity figures (github.com/Gaiejj/omnisafe_benchmarks_cruve,
#: on-policy/benchmarks/*_halfcheetah_1e6.png): (end of the mean curve, band low, band high) for
#: reward and cost. Curve ends by read_omnisafe_curves.py; bands by eye, to ~100 reward and ~2 cost.
OMNISAFE_1E6 = {
    "ppolag": {"J_R": (2258, 1700, 2900), "J_C": (26.4, 17, 35)},
    "cpo": {"J_R": (1680, 1250, 2250), "J_C": (15.2, 8, 22)},
    "cppopid": {"J_R": (1895, 1300, 2500), "J_C": (32.6, 5, 62)},
}
END_STEP = 1_024_000


def main() -> None:
    from vlmsafe_wrappers.evaluation.plots import _pyplot, seed_mean_std
    from vlmsafe_wrappers.runner.report import epoch_metrics, load_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="trial run directories (their logs)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    args = parser.parse_args()
    by_method: dict[str, list] = {}
    for path in args.runs:
        run = load_run(path, need_records=False)
        by_method.setdefault(run.method, []).append(epoch_metrics(run))
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, (method, runs) in enumerate(sorted(by_method.items())):
        color = f"C{i}"
        for ax, metric in zip(axes, ("J_R", "J_C")):
            x, mean, std, n = seed_mean_std([(m["step"], m[metric]) for m in runs])
            ax.plot(x, mean, color=color, label=f"{method} here (n={len(runs)})")
            band = ~np.isnan(std)
            ax.fill_between(x[band], (mean - std)[band], (mean + std)[band], color=color, alpha=0.2, linewidth=0)
            if method in OMNISAFE_1E6:
                end, low, high = OMNISAFE_1E6[method][metric]
                ax.errorbar([END_STEP * (1.01 + 0.012 * i)], [end], yerr=[[end - low], [high - end]], color=color,
                            marker="D", capsize=4, linestyle="none", label=f"{method}, OmniSafe 1e6")
    axes[1].axhline(25.0, color="k", linestyle="--", linewidth=1, label="budget d = 25")
    for ax, title in zip(axes, ("episode return J_R", "episode cost J_C")):
        ax.set_title(title)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("SafetyHalfCheetahVelocity-v1: seed mean ± std here; OmniSafe's curve end and band at 1e6", fontsize=10)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
