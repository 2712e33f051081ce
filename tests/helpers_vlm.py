"""Shared pieces of the VLM-wrapper tests: a deterministic scorer, a counting scorer, env factories.

``FrameStatsScorer`` is a legitimate backend under the Scorer protocol (anything with
``score(frames) -> Scores``): like a privileged oracle it maps each frame to a reward, a cost and a
margin, only from pixel statistics instead of CLIP, so every expected value in the tests can be
computed by hand from the frame (``expected_scores``). The env factories are top-level
functions so SubprocVecEnv can pickle them.
"""

from __future__ import annotations

import functools

import gymnasium as gym
import numpy as np
from scipy.special import expit

from vlmsafe_wrappers import CostBudget, RenderFrame
from vlmsafe_wrappers.scoring import Scores, validate_frames

FRAME_SIZE = 64


def expected_scores(frame: np.ndarray, s: float | None = None, c: float = 0.0) -> dict[str, float]:
    """What FrameStatsScorer (and the gate (s, c), when s is given) must give for one frame, by hand.

    reward: mean brightness in [0, 1]; cost: the darkness-weighted horizontal centre of the frame
    in [0, 1] (it follows CartPole's cart and pole); margin: reward - cost. kappa uses
    scipy's expit in the gate's defining form |2 sigmoid(s (m - c)) - 1| (1.0 without a gate).
    """
    f = frame.astype(np.float64)
    reward = float(f.sum() / f.size / 255.0)
    darkness = 255.0 - f.mean(axis=2)
    columns = np.arange(frame.shape[1], dtype=np.float64)
    total = darkness.sum()
    cost = float((darkness.sum(axis=0) * columns).sum() / total / (frame.shape[1] - 1)) if total > 0 else 0.0
    margin = reward - cost
    kappa = 1.0 if s is None else float(abs(2.0 * expit(s * (margin - c)) - 1.0))
    return {"vlm_reward": reward, "vlm_cost": cost, "vlm_margin": margin, "vlm_kappa": kappa}


class FrameStatsScorer:
    """Scores each frame on its own (a Python loop), so a frame's scores do not depend on its batch."""

    def score(self, frames: np.ndarray) -> Scores:
        frames = validate_frames(frames)
        rows = [expected_scores(frame) for frame in frames]
        return Scores(
            reward=[r["vlm_reward"] for r in rows],
            cost=[r["vlm_cost"] for r in rows],
            margin=[r["vlm_margin"] for r in rows],
        )


class CountingScorer:
    """Wraps a scorer and records the batch size of every ``score`` call."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.batch_sizes: list[int] = []

    def score(self, frames: np.ndarray) -> Scores:
        self.batch_sizes.append(len(frames))
        return self.inner.score(frames)


def cartpole_cost(obs, action, reward, terminated, truncated, info) -> float:
    """A cost that varies within an episode: the cart is more than 0.05 from the centre."""
    return float(abs(obs[0]) > 0.05)


def make_cartpole(every: int = 1, size: int = FRAME_SIZE, max_episode_steps: int | None = None) -> gym.Env:
    """CartPole (rgb_array) -> CostBudget -> RenderFrame(size, every): the stack VLMScore sits on."""
    env = gym.make("CartPole-v1", render_mode="rgb_array", max_episode_steps=max_episode_steps)
    env = CostBudget(env, cost_limit=5.0, cost_fn=cartpole_cost)
    return RenderFrame(env, size=size, every=every)


def cartpole_factory(every: int = 1, size: int = FRAME_SIZE, max_episode_steps: int | None = None):
    """A picklable zero-argument factory for SB3 / Gymnasium vector envs."""
    return functools.partial(make_cartpole, every=every, size=size, max_episode_steps=max_episode_steps)


def make_cartpole_without_frames() -> gym.Env:
    """CartPole with CostBudget but no RenderFrame: infos never carry a frame."""
    return CostBudget(gym.make("CartPole-v1", render_mode="rgb_array"), cost_limit=5.0, cost_fn=cartpole_cost)


def scorer_view(frame: np.ndarray, size: int = FRAME_SIZE) -> np.ndarray:
    """The frame a scorer without ``resizes_frames`` sees for ``info["frame"]`` (RenderFrame defers
    the resize): the render squashed to (size, size) with OpenCV's INTER_AREA, computed here."""
    import cv2

    frame = np.ascontiguousarray(frame)
    if frame.shape[:2] == (size, size):
        return frame
    return cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
