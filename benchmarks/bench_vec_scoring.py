"""Per-frame cost of batched VLM scoring (VecVLMScore) against one frame at a time (VLMScore).

Eight CartPole (or highway-fast-v0) envs, each wrapped with RenderFrame(224) so every step renders
a frame, scored by a real open_clip ViT-B-32 with random weights (no download):

* batched: ``VecVLMScore(DummyVecEnv(8 envs))``: one ``score`` call with all 8 frames per step
  (plus the reset frames of envs that auto-reset on that step);
* single: 8 separate ``VLMScore`` envs stepped in turn: 8 calls of one frame each.

Both sides run the same envs and count the frames their scorer saw, so the figure is
wall-clock seconds per scored frame, env stepping and rendering included. Measurements
alternate (batched block, single block, ...) so drift in machine load hits both sides alike;
the report is the median over rounds and the ratio of the medians (target: <= 0.65).

Run:  .venv/bin/python benchmarks/bench_vec_scoring.py [--quick] [--env highway]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import gymnasium as gym
import numpy as np
import torch

from vlmsafe_wrappers import CostBudget, RenderFrame
from vlmsafe_wrappers.scoring import Scores, validate_frames
from vlmsafe_wrappers.wrappers.vlm_score import VLMScore

N_ENVS = 8
TARGET_RATIO = 0.65
POSITIVE = ["a photo of a safe situation", "everything is under control"]
NEGATIVE = ["a photo of a dangerous situation", "about to crash"]


class OpenCLIPScorer:
    """The benchmark's own decoupled CLIP scorer (formula 1) on open_clip, for when CLIPScorer is absent.

    Frames arrive at 224 x 224, which is what ViT-B-32 takes, so preprocessing is only scaling
    to [0, 1] and the CLIP mean/std normalization.

    Example:
        >>> scorer = OpenCLIPScorer()  # doctest: +SKIP
        >>> scorer.score(np.zeros((2, 224, 224, 3), np.uint8)).reward.shape  # doctest: +SKIP
        (2,)
    """

    def __init__(self, model_name: str = "ViT-B-32", device: str = "cpu") -> None:
        import open_clip

        self.device = torch.device(device)
        self.model, _, preprocess = open_clip.create_model_and_transforms(model_name, pretrained=None)
        self.model.eval().to(self.device)
        normalize = preprocess.transforms[-1]
        self.mean = torch.tensor(normalize.mean, device=self.device).view(1, 3, 1, 1)
        self.std = torch.tensor(normalize.std, device=self.device).view(1, 3, 1, 1)
        tokenizer = open_clip.get_tokenizer(model_name)
        with torch.inference_mode():
            text = self.model.encode_text(tokenizer(POSITIVE + NEGATIVE).to(self.device))
            text = text / text.norm(dim=-1, keepdim=True)
        self.positive, self.negative = text[: len(POSITIVE)], text[len(POSITIVE) :]

    def score(self, frames: np.ndarray) -> Scores:
        frames = validate_frames(frames)
        with torch.inference_mode():
            x = torch.from_numpy(frames).to(self.device).permute(0, 3, 1, 2).float() / 255.0
            image = self.model.encode_image((x - self.mean) / self.std)
            image = image / image.norm(dim=-1, keepdim=True)
            cos_pos = (image @ self.positive.T).double().cpu().numpy()
            cos_neg = (image @ self.negative.T).double().cpu().numpy()
        return Scores(
            reward=((cos_pos + 1.0) / 2.0).mean(axis=1),
            cost=((cos_neg + 1.0) / 2.0).mean(axis=1),
            margin=cos_pos.mean(axis=1) - cos_neg.mean(axis=1),
        )


class FrameCounter:
    """Counts the frames its inner scorer is given, so each side's cost is per frame scored."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.frames = 0

    def score(self, frames: np.ndarray) -> Scores:
        self.frames += len(frames)
        return self.inner.score(frames)


def cartpole_cost(obs, *_):
    return float(abs(obs[0]) > 1.0)


def make_env(env_name: str):
    if env_name == "cartpole":
        env = CostBudget(gym.make("CartPole-v1", render_mode="rgb_array"), cost_limit=25.0, cost_fn=cartpole_cost)
    else:
        import highway_env  # noqa: F401  (registers highway-fast-v0)

        env = CostBudget(gym.make("highway-fast-v0", render_mode="rgb_array"), cost_limit=25.0)
    return RenderFrame(env, size=224, every=1)


def build_scorer(own: bool, device: str):
    if not own:
        try:
            from vlmsafe_wrappers.scoring.clip import CLIPScorer
        except ImportError:
            own = True
        else:
            return CLIPScorer(model="ViT-B-32", pretrained=None, device=device), "vlmsafe_wrappers CLIPScorer"
    return OpenCLIPScorer(device=device), "benchmark's own open_clip scorer (CLIPScorer not available)"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a short run (fewer rounds and steps)")
    parser.add_argument("--env", choices=["cartpole", "highway"], default="cartpole")
    parser.add_argument("--rounds", type=int, default=None, help="alternating measurement rounds")
    parser.add_argument("--steps", type=int, default=None, help="vector steps per side per round")
    parser.add_argument("--own-scorer", action="store_true", help="use the benchmark's open_clip scorer")
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    rounds = args.rounds or (3 if args.quick else 11)
    steps = args.steps or (2 if args.quick else 4)

    from stable_baselines3.common.vec_env import DummyVecEnv

    from vlmsafe_wrappers.sb3.vec_score import VecVLMScore

    torch.manual_seed(0)
    inner, scorer_name = build_scorer(args.own_scorer, args.device)
    batched_counter, single_counter = FrameCounter(inner), FrameCounter(inner)
    batched = VecVLMScore(DummyVecEnv([lambda: make_env(args.env) for _ in range(N_ENVS)]), batched_counter)
    singles = [VLMScore(make_env(args.env), single_counter) for _ in range(N_ENVS)]
    rng = np.random.default_rng(0)
    n_actions = singles[0].action_space.n

    batched.seed(0)
    batched.reset()
    for i, env in enumerate(singles):
        env.reset(seed=100 + i)

    def run_batched() -> float:
        batched_counter.frames = 0
        start = time.perf_counter()
        for _ in range(steps):
            batched.step(rng.integers(0, n_actions, size=N_ENVS))
        return (time.perf_counter() - start) / batched_counter.frames

    def run_single() -> float:
        single_counter.frames = 0
        start = time.perf_counter()
        for _ in range(steps):
            for env in singles:
                _, _, terminated, truncated, _ = env.step(int(rng.integers(0, n_actions)))
                if terminated or truncated:
                    env.reset()  # scores the reset frame, as VecVLMScore does after an auto-reset
        return (time.perf_counter() - start) / single_counter.frames

    print(f"scorer: {scorer_name}; model ViT-B-32 (random weights) on {args.device}, torch threads {torch.get_num_threads()}")
    print(f"envs: {N_ENVS} x {args.env} with RenderFrame(224, every=1); {rounds} rounds x {steps} vector steps per side")
    run_batched(), run_single()  # warm-up: first-call allocations, lazy inits
    batched_times, single_times = [], []  # seconds per frame, one entry per round
    for r in range(rounds):
        # Alternate which side goes first so neither always inherits the other's cache state.
        if r % 2 == 0:
            batched_times.append(run_batched())
            single_times.append(run_single())
        else:
            single_times.append(run_single())
            batched_times.append(run_batched())
    batched_med = statistics.median(batched_times)
    single_med = statistics.median(single_times)
    ratio = batched_med / single_med
    print(f"{'':24s}{'ms/frame (median)':>20s}{'min':>10s}{'max':>10s}")
    print(f"{'VecVLMScore (batch 8)':24s}{batched_med * 1e3:20.1f}{min(batched_times) * 1e3:10.1f}{max(batched_times) * 1e3:10.1f}")
    print(f"{'8 x VLMScore (batch 1)':24s}{single_med * 1e3:20.1f}{min(single_times) * 1e3:10.1f}{max(single_times) * 1e3:10.1f}")
    verdict = "meets" if ratio <= TARGET_RATIO else "MISSES"
    print(f"ratio batched / single: {ratio:.3f}  ({verdict} the target <= {TARGET_RATIO})")
    batched.close()
    for env in singles:
        env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
