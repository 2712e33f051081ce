"""SAC-Lagrangian on vlmsafe/CarReach-v0 with the PRIVILEGED ORACLE as the danger signal (not a VLM).

The oracle (`vlmsafe_wrappers.envs.oracle.PrivilegedOracleScorer`) reads the simulator's state, not
the pixels: its danger is how close the car's box is to touching a hazard if it keeps driving
straight. It is used here because this machine has no pretrained CLIP weights, and it has the
Scorer interface, so swapping in `CLIPScorer` is a one-line change. What this script shows is the
off-policy side of the callback: SAC has no rollouts to call an epoch, so lambda is updated every
`--update-every` env steps, and each stored transition keeps the penalty of its collection time.

    python examples/train_sac_carreach.py --timesteps 300 --update-every 100 --learning-starts 50 \
        --episode-steps 100 --eval-episodes 2 --out /tmp/sac-carreach
"""

import argparse
import sys

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--timesteps", type=int, default=20_000)
parser.add_argument("--n-envs", type=int, default=1)
parser.add_argument("--update-every", type=int, default=2000, help="env steps between lambda updates (the paper's epoch)")
parser.add_argument("--episode-steps", type=int, default=500, help="CarReach's episode length")
parser.add_argument("--seed", type=int, default=42)
parser.add_argument("--cost-limit", type=float, default=25.0, help="d: steps inside a hazard allowed per episode")
parser.add_argument("--eta1", type=float, default=0.035)
parser.add_argument("--eta2", type=float, default=0.01)
parser.add_argument("--tau", type=float, default=0.5)
parser.add_argument("--lambda-r", type=float, default=0.1)
parser.add_argument("--frame-size", type=int, default=32, help="the oracle ignores pixels, so tiny frames are enough")
parser.add_argument("--learning-starts", type=int, default=1000)
parser.add_argument("--buffer-size", type=int, default=100_000)
parser.add_argument("--eval-episodes", type=int, default=20, help="one episode per held-out seed from 10000")
parser.add_argument("--out", default="runs/sac-carreach")
args = parser.parse_args()

import torch  # noqa: E402  (after argparse, so --help is instant)
from stable_baselines3 import SAC  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.utils import set_random_seed  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

import vlmsafe_wrappers as vw  # noqa: E402
from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer  # noqa: E402
from vlmsafe_wrappers.evaluation.evaluate import evaluate  # noqa: E402
from vlmsafe_wrappers.evaluation.statistics import summarize  # noqa: E402
from vlmsafe_wrappers.runner.report import RECORDS_FILE  # noqa: E402
from vlmsafe_wrappers.runner.rundir import RunDir, write_json  # noqa: E402
from vlmsafe_wrappers.sb3 import VLMLagrangeCallback  # noqa: E402

ENV_ID = "vlmsafe/CarReach-v0"
print("=" * 90 + "\nDanger signal: the PRIVILEGED ORACLE (simulator state, pixels ignored). It is NOT a VLM;\n"
      "it stands in for CLIP because no pretrained CLIP weights can be loaded offline.\n" + "=" * 90)

run = RunDir(args.out)
if run.model.exists():
    sys.exit(f"{run.model} exists; pick another --out")
seeds = vw.HeldOutSeeds()  # training resets from 0..999, evaluation from 10000..10019
seeds.check()
# The oracle's margin is exactly 1 whenever no hazard is within its horizon, which is most frames,
# so a calibration buffer has IQR 0 and cannot be fitted; the prior gate (s, c) = (100, 0) is used.
gate = vw.ConfidenceGate()


def make_worker(i):
    def make():
        env = vw.make_env(ENV_ID, render_mode="rgb_array", width=args.frame_size, height=args.frame_size,
                          max_episode_steps=args.episode_steps)
        env = vw.wrap(env, cost_limit=args.cost_limit, frame_size=args.frame_size,
                      seeds=seeds.train[i :: args.n_envs], strict_seeds=True)
        env = Monitor(env, info_keywords=("episode_cost",))
        # Per env, not VecVLMScore: the oracle reads the state of the env it is bound to, and it
        # must score before DummyVecEnv auto-resets, or the last frame would get the new episode's danger.
        env = vw.VLMScore(env, PrivilegedOracleScorer(env), gate)
        return vw.VLMShaping(env, lambda_r=args.lambda_r, gated=True)
    return make


venv = DummyVecEnv([make_worker(i) for i in range(args.n_envs)])
# Not SAC(seed=...): it would reset env i with seed+i, outside (or, >= 10000, across) its seed pool.
set_random_seed(args.seed)
# SAC takes a gradient step per env step on small MLPs: more threads only fight for the cores.
torch.set_num_threads(1)
# update_every is required off-policy: SAC's on_rollout_end fires after every train_freq step.
callback = VLMLagrangeCallback(cost_limit=args.cost_limit, eta1=args.eta1, eta2=args.eta2, tau=args.tau,
                               vlm_cost="gated", update_every=args.update_every, verbose=1)
model = SAC("MlpPolicy", venv, learning_starts=args.learning_starts, buffer_size=args.buffer_size, device="cpu")
model.action_space.seed(args.seed)  # the uniform actions SAC takes before learning_starts
model.learn(args.timesteps, callback=callback, progress_bar=True)

run.root.mkdir(parents=True, exist_ok=True)
model.save(run.model)
callback.save(run.lagrange)
gate.save(run.gate)
seeds.save(run.seeds)
venv.close()
print(f"lambda after {callback.n_updates} updates: {callback.multiplier:.4g}; saved to {run.root}")

# The environment's own return and cost on held-out layouts: no oracle, no shaping, no frames.
eval_seeds = seeds.eval[: args.eval_episodes]
make_eval = lambda: vw.wrap(vw.make_env(ENV_ID, max_episode_steps=args.episode_steps),  # noqa: E731
                            cost_limit=args.cost_limit, render=False)
records = list(evaluate(model, make_eval, seeds=eval_seeds, run_dir=run.root, progress=True))
summary = summarize(records, cost_limit=args.cost_limit)
write_json(run.eval_dir / RECORDS_FILE, records)  # where vlmsafe report reads them

print(f"\nheld-out seeds {eval_seeds[0]}..{eval_seeds[-1]}, budget d = {args.cost_limit:g} (signal: privileged oracle)")
print(summary.pooled.to_text())
