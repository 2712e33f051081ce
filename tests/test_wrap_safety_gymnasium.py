"""``vw.wrap`` on a 6-value (Safety-Gymnasium) env and on a 5-value (Gymnasium) env.

``SafetyGymnasiumStep`` decides on the env's first real step: wrapping calls neither ``reset`` nor
``step`` (no probe step), a 6-value step comes out as Gymnasium's 5-tuple with the cost in
``info["cost"]``, and a 5-value env's results pass through it untouched.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import vlmsafe_wrappers as vw
from vlmsafe_wrappers.wrappers.cost_budget import SafetyGymnasiumStep


class SixValueEnv(gym.Env):
    """Safety-Gymnasium's step form: (obs, reward, cost, terminated, truncated, info); counts its calls."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, costs=(0.0, 1.5, 0.0, 2.0), render_mode="rgb_array"):
        self.costs, self.render_mode = list(costs), render_mode
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
        self.action_space = gym.spaces.Discrete(2)
        self.resets = self.steps = self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.resets += 1
        self.t = 0
        return self.np_random.normal(size=2), {"env_reset": True}

    def step(self, action):
        self.steps += 1
        self.t += 1
        obs = self.np_random.normal(size=2)
        return obs, 10.0 * self.t + action, self.costs[self.t - 1], self.t >= len(self.costs), False, {"t": self.t}

    def render(self):
        return np.full((16, 16, 3), self.t, dtype=np.uint8)


class CountingSteps(gym.Wrapper):
    """Counts the resets and steps that reach a real Gymnasium env, and keeps its last step result."""

    def __init__(self, env):
        super().__init__(env)
        self.resets = self.steps = 0
        self.last = None

    def reset(self, **kwargs):
        self.resets += 1
        return self.env.reset(**kwargs)

    def step(self, action):
        self.steps += 1
        self.last = self.env.step(action)
        return self.last


def test_safety_gymnasium_step_is_top_level():
    assert vw.SafetyGymnasiumStep is SafetyGymnasiumStep and "SafetyGymnasiumStep" in vw.__all__


def test_wrap_converts_a_six_value_env_without_a_probe_step():
    inner = SixValueEnv()
    env = vw.wrap(inner, cost_limit=3.0, frame_size=8)
    assert (inner.resets, inner.steps) == (0, 0)  # wrapping neither resets nor steps the env
    layer = env
    while not isinstance(layer, SafetyGymnasiumStep):
        layer = layer.env
    assert layer.env is inner and layer.six_tuple is None  # innermost, undecided before the first step

    reference = SixValueEnv()  # the same env driven by hand: what each wrapped step must equal
    obs, _ = env.reset(seed=3)
    ref_obs, _ = reference.reset(seed=3)
    np.testing.assert_array_equal(obs, ref_obs)
    total = 0.0
    for action in (1, 0, 1, 0):
        obs, reward, terminated, truncated, info = env.step(action)
        r_obs, r_reward, r_cost, r_term, r_trunc, r_info = reference.step(action)
        total += r_cost
        np.testing.assert_array_equal(obs, r_obs)
        assert (reward, terminated, truncated, info["t"]) == (r_reward, r_term, r_trunc, r_info["t"])
        assert info["cost"] == r_cost and info["episode_cost"] == total
        assert "frame" in info
    assert terminated and info["violation"] is True  # 3.5 > 3
    assert layer.six_tuple is True and inner.steps == 4 and inner.resets == 1  # one step per step


def test_wrap_passes_a_five_value_env_through_unchanged():
    cost_fn = lambda obs, *_: float(abs(obs[2]) > 0.05)  # noqa: E731
    inner = CountingSteps(gym.make("CartPole-v1", render_mode="rgb_array"))
    env = vw.wrap(inner, cost_fn=cost_fn, cost_limit=5.0, render=False)
    assert (inner.resets, inner.steps) == (0, 0)
    layer = env.env
    assert isinstance(layer, SafetyGymnasiumStep) and layer.env is inner

    reference = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=11)
    ref_obs, _ = reference.reset(seed=11)
    np.testing.assert_array_equal(obs, ref_obs)
    actions = np.random.default_rng(0).integers(0, 2, size=200)
    episode_cost, steps = 0.0, 0
    for action in actions:
        obs, reward, terminated, truncated, info = env.step(int(action))
        r_obs, r_reward, r_term, r_trunc, _ = reference.step(int(action))
        steps += 1
        np.testing.assert_array_equal(obs, r_obs)
        assert (reward, terminated, truncated) == (r_reward, r_term, r_trunc)
        episode_cost += cost_fn(r_obs)
        assert info["cost"] == cost_fn(r_obs) and info["episode_cost"] == episode_cost
        if terminated or truncated:
            break
    assert terminated or truncated
    assert layer.six_tuple is False and inner.steps == steps and inner.resets == 1


def test_a_five_value_step_comes_out_of_the_layer_as_the_same_objects():
    inner = CountingSteps(gym.make("CartPole-v1"))
    layer = SafetyGymnasiumStep(inner)
    layer.reset(seed=0)
    for _ in range(3):
        result = layer.step(0)
        assert result is inner.last  # no copy, no rebuilt tuple, no touched info
    assert layer.six_tuple is False and inner.steps == 3


@pytest.mark.parametrize("first_six", [True, False])
def test_a_step_that_switches_length_raises(first_six):
    class Switching(SixValueEnv):
        def step(self, action):
            obs, reward, cost, terminated, truncated, info = super().step(action)
            six = (self.t == 1) == first_six
            return (obs, reward, cost, terminated, truncated, info) if six else (obs, reward, terminated, truncated, info)

    env = SafetyGymnasiumStep(Switching())
    env.reset(seed=0)
    env.step(0)
    expected = "returned 5 values at step 2 after 6" if first_six else "returned 6 values at step 2 after 5"
    with pytest.raises(TypeError, match=expected):
        env.step(0)
