"""Gymnasium's and SB3's env checkers on the whole ``vw.wrap`` stack over real envs.

Gymnasium's ``check_env`` (default arguments) rebuilds the stack from ``env.spec`` in every render
mode the metadata lists; RenderFrame lists only "rgb_array", the one mode the stack works in.
"""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import vlmsafe_wrappers as vw
from helpers_vlm import FrameStatsScorer, cartpole_cost

ENVS = [
    pytest.param("CartPole-v1", {}, id="cartpole"),
    pytest.param("HalfCheetah-v5", {"width": 64, "height": 64}, id="mujoco", marks=pytest.mark.slow),
    pytest.param("highway-fast-v0", {}, id="highway", marks=pytest.mark.slow),
]


def make_stack(env_id, kwargs):
    if env_id.startswith("highway"):
        pytest.importorskip("highway_env")
    if env_id.startswith("HalfCheetah"):
        pytest.importorskip("mujoco")
    env = vw.make_env(env_id, render_mode="rgb_array", **kwargs)
    cost_fn = cartpole_cost if env_id == "CartPole-v1" else None
    if env_id.startswith("HalfCheetah"):
        cost_fn = lambda obs, *_: float(abs(obs[0]) > 0.5)  # noqa: E731  (any cost; the checker reads it)
    return vw.wrap(env, cost_limit=25.0, cost_fn=cost_fn, scorer=FrameStatsScorer(), frame_size=32)


@pytest.mark.parametrize("env_id, kwargs", ENVS)
def test_gymnasium_check_env_with_default_arguments(env_id, kwargs):
    env = make_stack(env_id, kwargs)
    assert "human" in env.unwrapped.metadata["render_modes"]  # the case that used to fail
    assert env.metadata["render_modes"] == ["rgb_array"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checker's advice on unbounded boxes and wrapped envs
        gym_check_env(env)
    # The stack really scores in the rebuilt mode: the spec makes a working stack.
    rebuilt = env.spec.make(render_mode="rgb_array")
    _, info = rebuilt.reset(seed=0)
    assert info["frame"].dtype == np.uint8 and 0.0 <= info["vlm_reward"] <= 1.0
    rebuilt.close()
    env.close()


@pytest.mark.parametrize("env_id, kwargs", ENVS)
def test_sb3_check_env_keeps_passing(env_id, kwargs):
    env = make_stack(env_id, kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # SB3's checker warns about what it finds wrong
        warnings.filterwarnings("ignore", message=".*(normaliz|symmetric|Box|unbounded|render|unconventional shape).*")
        sb3_check_env(env, warn=True)
    env.close()


def test_render_modes_of_the_env_itself_are_untouched():
    raw = gym.make("CartPole-v1", render_mode="rgb_array")
    env = vw.RenderFrame(raw, size=32)
    assert raw.metadata["render_modes"] == ["human", "rgb_array"]
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.metadata["render_fps"] == raw.metadata["render_fps"]
