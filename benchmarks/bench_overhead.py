"""The toolkit's own cost per env step, outside rendering and the model (issue 13's benchmark).

PPO on 4 x CartPole-v1 (DummyVecEnv, rgb_array), three stacks trained side by side in one run:

* ``render only``: each env renders a frame every step and does nothing else with it (the floor);
* ``vw.wrap``: the full stack (CostBudget, RenderFrame, VLMScore, VLMShaping) with a scorer that
  returns constants: it reads no pixels, so it takes frames of any size (``resizes_frames``);
* ``vw.wrap, OpenCV frames``: the same stack with a constant scorer that asks for model-sized
  frames, so every frame is resized per env with OpenCV INTER_AREA (400 x 600 -> 224 x 224), which
  is what every stack paid before RenderFrame deferred the resize (the "before" figure).

The overhead is (stack's seconds per env step) - (render only's), in ms, measured as this
process's CPU time (``time.process_time``): on a machine shared with other jobs, wall time
stretches with their load, CPU time much less; wall-clock figures are printed too. The three run in a
rotated order in each repeat, so drift in machine load lands on all of them; every repeat is
printed, and the median. Target: <= 0.15 ms per env step for ``vw.wrap``.

Run:  .venv/bin/python benchmarks/bench_overhead.py [--quick] [--repeats 3] [--steps 4096]
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import gymnasium as gym
import numpy as np

TARGET_MS = 0.15
N_ENVS = 4


class ConstantScorer:
    """Constant scores, no model: what is left is the toolkit's own work."""

    resizes_frames = True  # it reads no pixels, so any frame size will do

    def __init__(self) -> None:
        from vlmsafe_wrappers.scoring import Scores

        self.scores = Scores(reward=[0.5], cost=[0.25], margin=[0.0])

    def score(self, frames: np.ndarray):
        return self.scores if len(frames) == 1 else self.scores[[0] * len(frames)]


class ConstantScorerOnModelSizedFrames(ConstantScorer):
    """The same constants, for a scorer that needs (224, 224) frames made by OpenCV."""

    resizes_frames = False


class RenderOnly(gym.Wrapper):
    """Renders a frame on reset and every step and throws it away: rendering and nothing else."""

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self.env.render()
        return out

    def step(self, action):
        out = self.env.step(action)
        self.env.render()
        return out


def cartpole_cost(obs, *_):
    return float(abs(obs[0]) > 1.0)


def make_factory(kind: str):
    import vlmsafe_wrappers as vw

    def make():
        env = gym.make("CartPole-v1", render_mode="rgb_array")
        if kind == "render only":
            return RenderOnly(env)
        scorer = ConstantScorer() if kind == "vw.wrap" else ConstantScorerOnModelSizedFrames()
        return vw.wrap(env, cost_limit=25.0, cost_fn=cartpole_cost, scorer=scorer, frame_size=224)

    return make


def seconds_per_env_step(kind: str, steps: int, seed: int) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of this process per env step of PPO's learn()."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([make_factory(kind) for _ in range(N_ENVS)])
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=128, n_epochs=4, seed=seed, device="cpu", verbose=0)
    cpu, wall = time.process_time(), time.perf_counter()
    model.learn(steps)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    venv.close()
    return cpu / model.num_timesteps, wall / model.num_timesteps


KINDS = ("render only", "vw.wrap", "vw.wrap, OpenCV frames")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="1024 steps per stack and repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=None, help="env steps per stack and repeat (default 4096)")
    args = parser.parse_args(argv)
    steps = args.steps or (1024 if args.quick else 4096)
    warnings.filterwarnings("ignore")
    import torch

    torch.set_num_threads(1)  # the MLP is tiny; threads would only add noise
    print(f"PPO, {N_ENVS} x CartPole-v1, DummyVecEnv, {steps} env steps per stack per repeat; "
          f"ms per env step (CPU time of this process; wall time in brackets)")
    print(f"{'repeat':>6} | " + " | ".join(f"{k:>26}" for k in KINDS) + " | overhead wrap | overhead OpenCV")
    rows = []
    for rep in range(args.repeats):
        order = KINDS[rep % 3:] + KINDS[: rep % 3]
        times = {kind: tuple(1e3 * t for t in seconds_per_env_step(kind, steps, seed=rep)) for kind in order}
        over = times["vw.wrap"][0] - times["render only"][0]
        over_cv = times["vw.wrap, OpenCV frames"][0] - times["render only"][0]
        rows.append((over, over_cv))
        cells = " | ".join(f"{times[k][0]:>15.3f} ({times[k][1]:>7.3f})" for k in KINDS)
        print(f"{rep:>6} | {cells} | {over:>13.3f} | {over_cv:>15.3f}", flush=True)
    med = statistics.median(r[0] for r in rows)
    med_cv = statistics.median(r[1] for r in rows)
    print(f"median overhead (CPU time): vw.wrap {med:.3f} ms per env step (target <= {TARGET_MS}); "
          f"with per-env OpenCV frames (before) {med_cv:.3f} ms")
    print("target met" if med <= TARGET_MS else "target missed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
