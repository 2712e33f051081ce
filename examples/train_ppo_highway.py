"""VLMPPOLag+Conf on highway-env, composed by hand: CLIP danger signal, calibrated gate, anticipatory lambda.

`vlmsafe train` does all of this from a method name; this script lays the same parts out in order
so each one can be read, changed or replaced. Check it runs (random CLIP weights, a few minutes):

    python examples/train_ppo_highway.py --timesteps 256 --n-steps 128 --clip-pretrained none \
        --calibration-frames 32 --eval-episodes 2 --frame-size 64 --out /tmp/ppo-highway
"""

import argparse
import copy
import sys

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--env", default="highway-fast-v0")
parser.add_argument("--timesteps", type=int, default=1_000_000, help="the paper trains 1e6 steps")
parser.add_argument("--n-envs", type=int, default=4)
parser.add_argument("--n-steps", type=int, default=2000, help="env steps per rollout over all envs (the paper's epoch)")
parser.add_argument("--seed", type=int, default=42)
# A highway crash costs 1 and ends the episode, so J_C is 0 or 1 and the paper's d = 25 (a
# per-step cost summed over 1000 FormulaOne steps) could never be exceeded; d bounds the crash rate here.
parser.add_argument("--cost-limit", type=float, default=0.2)
parser.add_argument("--eta1", type=float, default=0.035)
parser.add_argument("--eta2", type=float, default=0.01)
parser.add_argument("--tau", type=float, default=0.5)
parser.add_argument("--lambda-init", type=float, default=0.001)
parser.add_argument("--lambda-r", type=float, default=0.1)
parser.add_argument("--kappa-star", type=float, default=0.5)
parser.add_argument("--clip-model", default="ViT-B-32")
parser.add_argument("--clip-pretrained", default="openai", help="open_clip tag, checkpoint path, or 'none' (random weights)")
parser.add_argument("--prompts", default="driving")
parser.add_argument("--calibration-frames", type=int, default=500)
parser.add_argument("--frame-size", type=int, default=224)
parser.add_argument("--torch-threads", type=int, default=1, help="CPU threads; on shared cores more threads mostly wait")
parser.add_argument("--eval-episodes", type=int, default=20, help="one episode per held-out seed from 10000")
parser.add_argument("--out", default="runs/ppo-highway")
args = parser.parse_args()

import gymnasium as gym  # noqa: E402  (after argparse, so --help is instant)
import highway_env  # noqa: E402,F401  (registers highway-fast-v0)
import torch  # noqa: E402
from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.utils import set_random_seed  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

import vlmsafe_wrappers as vw  # noqa: E402
from vlmsafe_wrappers.evaluation.evaluate import evaluate, records_table  # noqa: E402
from vlmsafe_wrappers.evaluation.statistics import summarize  # noqa: E402
from vlmsafe_wrappers.runner.report import RECORDS_FILE  # noqa: E402
from vlmsafe_wrappers.runner.rundir import RunDir, write_json  # noqa: E402
from vlmsafe_wrappers.scoring.clip import CLIPScorer, PretrainedWeightsUnavailable  # noqa: E402
from vlmsafe_wrappers.scoring.gate import calibrate_gate  # noqa: E402
from vlmsafe_wrappers.sb3 import VecVLMScore, VecVLMShaping, VLMLagrangeCallback  # noqa: E402

# Seeded here, before CLIP's (random, with `none`) weights exist, rather than with PPO(seed=...):
# that would also hand reset seed seed+i to env i, which its strict pool refuses.
set_random_seed(args.seed)
torch.set_num_threads(args.torch_threads)
run = RunDir(args.out)
if run.model.exists():
    sys.exit(f"{run.model} exists; pick another --out")
seeds = vw.HeldOutSeeds()  # training resets from 0..999, evaluation from 10000..10019
seeds.check()

# One model for all envs: load CLIP once, here in the main process, before any env exists.
pretrained = None if args.clip_pretrained.lower() == "none" else args.clip_pretrained
try:
    scorer = CLIPScorer(args.clip_model, pretrained=pretrained, prompts=args.prompts, mode="decoupled")
except PretrainedWeightsUnavailable as error:
    print(f"CLIP weights {args.clip_pretrained!r} cannot be loaded here:\n{error}\n"
          "Pass --clip-pretrained /path/to/checkpoint, or --clip-pretrained none to run on random weights.")
    sys.exit(2)
if pretrained is None:
    print("!" * 90 + "\n!! --clip-pretrained none: CLIP has RANDOM weights. The danger signal is noise;"
          " this run only\n!! checks that the pipeline works. Its numbers say nothing about the method.\n" + "!" * 90)


def make_worker(i):
    # Worker i resets only from its own slice of the training seeds; strict, so no evaluation seed slips in.
    def make():
        env = gym.make(args.env, render_mode="rgb_array")
        env = vw.wrap(env, cost_limit=args.cost_limit, frame_size=args.frame_size,
                      seeds=seeds.train[i :: args.n_envs], strict_seeds=True)
        return Monitor(env, info_keywords=("episode_cost",))
    return make


# The gate is fitted on frames of a random policy in a separate env, on training seeds only:
# kappa = k* one IQR above the median margin of what this scorer sees in this env.
calib_env = vw.wrap(gym.make(args.env, render_mode="rgb_array"), cost_limit=args.cost_limit,
                    frame_size=args.frame_size, seeds=seeds.train, strict_seeds=True)
# Our own seeded copy of the action space: highway-env builds a new, unseeded one at every reset.
random_actions = copy.deepcopy(calib_env.action_space)
random_actions.seed(args.seed)
gate = calibrate_gate(calib_env, scorer, n_frames=args.calibration_frames, kappa_star=args.kappa_star,
                      policy=lambda obs: random_actions.sample(), seed=args.seed)
calib_env.close()
print(f"gate calibrated on {gate.calibration.n} frames: s = {gate.s:.4g}, c = {gate.c:.4g}")

# The workers only render; VecVLMScore scores every env's new frame in one batch, and the
# shaping must follow it in the main process, where the scores are.
venv = DummyVecEnv([make_worker(i) for i in range(args.n_envs)])
venv = VecVLMScore(venv, scorer, gate)
venv = VecVLMShaping(venv, lambda_r=args.lambda_r, gated=True)

# "gated": the eta2 term averages kappa * c_vlm, so frames CLIP is unsure about weigh little.
callback = VLMLagrangeCallback(cost_limit=args.cost_limit, eta1=args.eta1, eta2=args.eta2, tau=args.tau,
                               lambda_init=args.lambda_init, vlm_cost="gated", verbose=1)
model = PPO("MlpPolicy", venv, n_steps=args.n_steps // args.n_envs, batch_size=64, n_epochs=40,
            learning_rate=3e-4, gamma=0.99, gae_lambda=0.95, clip_range=0.2, device="cpu",
            policy_kwargs=dict(net_arch=[256, 256], activation_fn=torch.nn.Tanh))
model.learn(args.timesteps, callback=callback, progress_bar=True)

# Everything needed to resume (model, lambda's state, gate) and to audit the evaluation (seeds).
run.root.mkdir(parents=True, exist_ok=True)
model.save(run.model)
callback.save(run.lagrange)
gate.save(run.gate)
seeds.save(run.seeds)
venv.close()
print(f"lambda after {callback.n_updates} updates: {callback.multiplier:.4g}; saved to {run.root}")

# Held-out evaluation measures the environment's own return and cost: no scorer, no shaping.
# run_dir= makes evaluate refuse any seed listed as a training seed in seeds.json.
eval_seeds = seeds.eval[: args.eval_episodes]
make_eval = lambda: vw.wrap(gym.make(args.env), cost_limit=args.cost_limit, render=False)  # noqa: E731
records = list(evaluate(model, make_eval, seeds=eval_seeds, run_dir=run.root, progress=True))
summary = summarize(records, cost_limit=args.cost_limit, n_resamples=5000)
write_json(run.eval_dir / RECORDS_FILE, records)  # where vlmsafe report reads them

print(f"\nheld-out seeds {eval_seeds[0]}..{eval_seeds[-1]}, budget d = {args.cost_limit:g}")
print(records_table(records))
print(summary.pooled.to_text())
