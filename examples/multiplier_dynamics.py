"""Multiplier dynamics: does lambda rise earlier with the anticipatory term (eta2 > 0)?

The paper's multiplier-dynamics figure, reproduced offline on a vlmsafe/* env with the
PRIVILEGED ORACLE scorer (simulator state, not a VLM: no CLIP weights can be had here). Each
setting trains PPO with the decoupled VLM reward on the same seeds; only the multiplier rule
differs. The oracle's danger lives on another scale than CLIP's cost (mostly 0, rarely above
0.3), so tau is set to that scale for the anticipatory runs: with tau = 0.5 the term would
only ever push lambda down.

    python examples/multiplier_dynamics.py --timesteps 20000 --seeds 0 1 --out runs/dynamics

writes runs/dynamics/lambda.png and docs/img/multiplier_dynamics.png.
"""

import argparse
import shutil
from pathlib import Path

from vlmsafe_wrappers.evaluation.plots import plot_lambda, read_progress
from vlmsafe_wrappers.runner.config import TrainConfig
from vlmsafe_wrappers.runner.training import train

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--env", default="vlmsafe/CarReach-v0", help="a vlmsafe/* env (the oracle needs its state)")
parser.add_argument("--timesteps", type=int, default=20_000)
parser.add_argument("--n-steps", type=int, default=1000, help="steps per rollout, one multiplier update each")
parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
parser.add_argument("--cost-limit", type=float, default=25.0)
parser.add_argument("--eta2", type=float, default=0.5, help="anticipatory step size for the eta2 > 0 runs")
parser.add_argument("--tau", type=float, default=0.05, help="danger level of the oracle counted as danger")
parser.add_argument("--out", default="runs/dynamics")
parser.add_argument("--figure", default="docs/img/multiplier_dynamics.png")
args = parser.parse_args()

settings = {
    "eta2=0 (PPOLag-Decoupled)": ("ppolag-decoupled", {}),
    f"eta2={args.eta2:g}, tau={args.tau:g} (VLMPPOLag)": ("vlmppolag", {"eta2": args.eta2, "tau": args.tau}),
}
out = Path(args.out)
runs = {}
for label, (method, hyper) in settings.items():
    for seed in args.seeds:
        run_dir = out / f"{method}-seed{seed}"
        if run_dir.exists():
            shutil.rmtree(run_dir)
        cfg = TrainConfig(env=args.env, method=method, hyper=hyper, scorer="oracle", seed=seed,
                          timesteps=args.timesteps, n_steps=args.n_steps, cost_limit=args.cost_limit,
                          # The oracle ignores pixels: render tiny frames so the run is not render-bound.
                          frame_size=32, env_kwargs={"width": 32, "height": 32},
                          train_seeds=list(range(1000 * seed, 1000 * seed + 1000)))
        print(f"--- {label}, seed {seed}")
        train(cfg, run_dir)
        runs[f"{label}, seed {seed}"] = run_dir

print("\nsteps at which lambda first exceeds 0.05, and its final value:")
for label, run_dir in runs.items():
    cols = read_progress(run_dir)
    above = [int(t) for t, lam in zip(cols["time/total_timesteps"], cols["safety/lambda"]) if lam > 0.05]
    print(f"  {label:<48} first {above[0] if above else 'never':>6}   final {cols['safety/lambda'][-1]:.3f}")
plot_lambda(runs, out / "lambda.png")
Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
shutil.copy(out / "lambda.png", args.figure)
print(f"wrote {out / 'lambda.png'} and {args.figure}")
