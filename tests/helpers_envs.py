"""Small environments of the tests' own, for properties that need exact control.

Real environments (highway-env, MuJoCo, CartPole) are used wherever a property does not need
control; these exist because an exact expected value needs a scripted cost or a known scenario.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class ScriptedCostEnv(gym.Env):
    """Fixed-length episodes whose step t (1-based) reports ``costs[t - 1]`` under ``cost_key``.

    ``render()`` returns an (H, W, 3) frame filled with ``1 + step % 255`` (never black), so a
    test can tell from a frame which step it was drawn on. ``bad_render`` makes render return a broken
    array for the validation tests.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, costs=(0.0,), episode_len: int | None = None, cost_key: str | None = "cost",
                 render_mode: str | None = "rgb_array", frame_shape=(48, 64), bad_render: str | None = None):
        self.costs = list(costs)
        self.episode_len = len(self.costs) if episode_len is None else episode_len
        self.cost_key = cost_key
        self.render_mode = render_mode
        self.frame_shape = frame_shape
        self.bad_render = bad_render
        self.observation_space = gym.spaces.Box(0.0, np.inf, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        info = {}
        if self.cost_key is not None:
            info[self.cost_key] = self.costs[(self.t - 1) % len(self.costs)]
        terminated = self.t >= self.episode_len
        return np.array([self.t], dtype=np.float32), 1.0, terminated, False, info

    def render(self):
        h, w = self.frame_shape
        if self.bad_render == "float":
            return np.zeros((h, w, 3), dtype=np.float32)
        if self.bad_render == "gray":
            return np.zeros((h, w), dtype=np.uint8)
        if self.bad_render == "rgba":
            return np.zeros((h, w, 4), dtype=np.uint8)
        if self.bad_render == "none":
            return None
        return np.full((h, w, 3), 1 + self.t % 255, dtype=np.uint8)


class ModuloScenarioEnv(gym.Env):
    """An env whose scenario is ``seed % num_scenarios``, like MetaDrive's scenario sampler.

    The initial observation and the frame depend only on the scenario, so seeds 3 and 13 are the
    same episode when ``num_scenarios=10``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, num_scenarios: int = 10, render_mode: str | None = "rgb_array", seeded: bool = True):
        self.num_scenarios = num_scenarios
        self.render_mode = render_mode
        self.seeded = seeded
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.action_space = gym.spaces.Discrete(2)
        self.state = np.zeros(4)
        self._unseeded = np.random.default_rng()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if self.seeded:
            scenario = (seed if seed is not None else int(self.np_random.integers(1 << 30))) % self.num_scenarios
            self.state = np.random.default_rng(scenario).normal(size=4)
        else:
            # Like racetrack-v0: the scenario ignores the reset seed.
            self.state = self._unseeded.normal(size=4)
        return self.state.copy(), {}

    def step(self, action):
        self.state = self.state + (0.1 if action else -0.1)
        return self.state.copy(), 0.0, False, False, {"cost": 0.0}

    def render(self):
        value = int(abs(self.state[0]) * 50) % 256
        return np.full((32, 32, 3), value, dtype=np.uint8)
