"""An env and a scorer of the probe tests' own: each frame says its step, and the scorer's c_vlm is step / 10.

``probe/Scripted-v0``: 8-step episodes of ``ScriptedCostEnv`` with a cost on step 6; its frames are
filled with ``1 + step``. ``step_scorer`` reads the step back from a frame's brightness and returns
``c_vlm = step / 10`` (reward 1 - c, margin 1 - 2 c), so the probe's every statistic is known by hand.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from helpers_envs import ScriptedCostEnv
from vlmsafe_wrappers.scoring import Scores

COSTS = (0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)

if "probe/Scripted-v0" not in gym.registry:
    gym.register("probe/Scripted-v0", entry_point=lambda **kw: ScriptedCostEnv(costs=COSTS, **kw))


class StepScorer:
    """c_vlm = (frame brightness - 1) / 10: the step the frame was drawn on, over 10."""

    resizes_frames = True  # a uniform frame: any size will do

    def score(self, frames: np.ndarray) -> Scores:
        step = frames.reshape(len(frames), -1).max(axis=1).astype(np.float64) - 1.0
        cost = np.clip(step / 10.0, 0.0, 1.0)
        return Scores(reward=1.0 - cost, cost=cost, margin=1.0 - 2.0 * cost)


def step_scorer() -> StepScorer:
    return StepScorer()


class ConstantScorer:
    resizes_frames = True

    def __init__(self, value: float = 0.4) -> None:
        self.value = value

    def score(self, frames: np.ndarray) -> Scores:
        c = np.full(len(frames), self.value)
        return Scores(reward=1.0 - c, cost=c, margin=1.0 - 2.0 * c)


def constant_scorer(value: float = 0.4) -> ConstantScorer:
    return ConstantScorer(value)
