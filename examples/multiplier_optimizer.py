"""The anticipatory rule with the paper's plain gradient step vs OmniSafe's Adam, on the same costs.

Feeds both ``AnticipatoryLagrange(optimizer="sgd")`` and ``optimizer="adam"`` (OmniSafe's
``Lagrange``: Adam at lr = eta1 on ``-lambda (J_C - d)``, clamped at 0) one noisy sequence of
epoch costs: 100 epochs at the budget (J_C ~ N(25, 15)), then 50 over it (N(40, 15)), then 50
under it (N(10, 15)); prints the final multipliers and draws both trajectories.

    python examples/multiplier_optimizer.py --figure docs/img/multiplier_optimizer.png
"""

from __future__ import annotations

import argparse

import numpy as np

from vlmsafe_wrappers.lagrange import AnticipatoryLagrange


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--eta2", type=float, default=0.0, help="eta2 (with a VLM cost ~ U(0.3, 0.7)); default 0")
    parser.add_argument("--figure", default=None, help="write the trajectories as a PNG")
    args = parser.parse_args()

    rng = np.random.default_rng(args.seed)
    means = np.concatenate([np.full(100, 25.0), np.full(50, 40.0), np.full(50, 10.0)])
    costs = np.maximum(0.0, means + 15.0 * rng.standard_normal(len(means)))
    vlm = rng.uniform(0.3, 0.7, len(means))
    rules = {name: AnticipatoryLagrange(cost_limit=25.0, eta1=0.035, eta2=args.eta2, optimizer=name)
             for name in ("sgd", "adam")}
    history = {name: [rule.update(float(j), float(v)) for j, v in zip(costs, vlm)] for name, rule in rules.items()}
    for name, values in history.items():
        print(f"{name:4s}: lambda after 100 epochs {values[99]:.3f}, after 150 {values[149]:.3f}, "
              f"after 200 {values[-1]:.3f}, max {max(values):.3f}")

    if args.figure:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
        top.plot(costs, lw=0.8, color="gray")
        top.axhline(25.0, color="k", ls="--", lw=0.8, label="d = 25")
        top.set_ylabel("J_C of the epoch")
        top.legend(loc="upper right")
        for name, values in history.items():
            label = "sgd: lambda + eta1 (J_C - d)" if name == "sgd" else "adam: OmniSafe's Lagrange, lr eta1"
            bottom.plot(values, label=label)
        bottom.set_yscale("symlog", linthresh=0.1)
        bottom.set_xlabel("epoch")
        bottom.set_ylabel("lambda")
        bottom.legend(loc="upper left")
        fig.suptitle(f"Anticipatory rule, eta1 = 0.035, eta2 = {args.eta2}: the same costs, two optimizers")
        fig.tight_layout()
        fig.savefig(args.figure, dpi=120)
        print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
