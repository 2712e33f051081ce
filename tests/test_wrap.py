import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env

import vlmsafe_wrappers as vw
from vlmsafe_wrappers import CostBudget, RenderFrame, SeedSchedule

# check_env says it prefers env.unwrapped; checking the wrapped stack is the point here.
pytestmark = pytest.mark.filterwarnings("ignore:.*is different from the unwrapped version")


def layers(env):
    out = []
    while isinstance(env, gym.Wrapper):
        out.append(type(env))
        env = env.env
    return out


def cartpole_cost(obs, *_):
    return float(abs(obs[0]) > 0.5)


def test_stack_order_follows_the_data_flow():
    env = vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_fn=cartpole_cost, seeds=[1, 2])
    order = [t for t in layers(env) if t in (CostBudget, RenderFrame, SeedSchedule)]
    assert order == [RenderFrame, CostBudget, SeedSchedule]  # outermost first
    env = vw.wrap(gym.make("CartPole-v1"), cost_fn=cartpole_cost, render=False)
    assert RenderFrame not in layers(env) and SeedSchedule not in layers(env)


def test_three_line_usage_on_highway_env():
    pytest.importorskip("highway_env")
    env = gym.make("highway-fast-v0", render_mode="rgb_array")
    env = vw.wrap(env, cost_limit=25.0, frame_every=2)
    _, info = env.reset(seed=10000)
    # RenderFrame defers the resize to the scorer: the render as drawn, and the size it is meant for.
    assert info["frame"].shape == (150, 600, 3) and info["frame_size"] == 224 and info["episode_cost"] == 0.0
    _, _, _, _, info = env.step(1)
    assert {"cost", "episode_cost", "cost_limit"} <= set(info) and "frame" not in info
    _, _, _, _, info = env.step(1)
    assert "frame" in info or info.get("crashed")


def test_gymnasium_check_env_accepts_the_stack():
    env = vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_fn=cartpole_cost, frame_size=64)
    gym_check_env(env, skip_render_check=True)


@pytest.mark.slow
def test_checkers_accept_the_highway_stack():
    pytest.importorskip("highway_env")
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = vw.wrap(gym.make("highway-fast-v0", render_mode="rgb_array"), frame_size=64)
    gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True)


def test_sb3_check_env_accepts_the_cartpole_stack():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_fn=cartpole_cost, seeds=range(5))
    sb3_check_env(env, warn=True)


def test_mujoco_stack_runs_and_the_checker_accepts_it():
    pytest.importorskip("mujoco")
    base = gym.make("HalfCheetah-v5", render_mode="rgb_array", width=96, height=96)
    env = vw.wrap(base, cost_fn=lambda obs, action, *_: float(np.abs(action).max() > 0.9), frame_size=64)
    gym_check_env(env, skip_render_check=True)
    _, info = env.reset(seed=0)
    _, _, _, _, info = env.step(np.ones(6, dtype=np.float32))
    assert info["cost"] == 1.0 and info["frame"].shape == (96, 96, 3) and info["frame_size"] == 64


def test_vlm_stack_order_and_keys():
    from helpers_vlm import FrameStatsScorer

    from vlmsafe_wrappers import ConfidenceGate, VLMScore, VLMShaping

    env = vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_fn=cartpole_cost, frame_size=32,
                  scorer=FrameStatsScorer(), gate=ConfidenceGate(s=5.0), lambda_r=0.2)
    order = [t for t in layers(env) if t in (CostBudget, RenderFrame, VLMScore, VLMShaping)]
    assert order == [VLMShaping, VLMScore, RenderFrame, CostBudget]
    env.reset(seed=0)
    _, reward, _, _, info = env.step(0)
    assert {"vlm_reward", "vlm_cost", "vlm_margin", "vlm_kappa", "vlm_fresh", "vlm_bonus"} <= set(info)
    # CartPole's reward is 1 per step; the shaping adds kappa * lambda_r * r_vlm on top.
    assert reward == pytest.approx(1.0 + info["vlm_kappa"] * 0.2 * info["vlm_reward"])
    no_shaping = vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_fn=cartpole_cost, frame_size=32,
                         scorer=FrameStatsScorer(), shaping=False)
    assert VLMShaping not in layers(no_shaping)


def test_prompts_build_a_clip_scorer():
    # open_clip after the MuJoCo test above is safe only because `import vlmsafe_wrappers` (top of this
    # file) installed the triton guard (vlmsafe_wrappers/_llvm_guard.py): without it, MuJoCo's EGL render
    # then `import open_clip` loads triton next to Mesa's LLVM and segfaults (rc 139 by hand;
    # tests/test_package.py runs that order through the guard).
    CLIPScorer = pytest.importorskip("vlmsafe_wrappers.scoring.clip").CLIPScorer

    with pytest.warns(UserWarning, match="random"):
        env = vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_fn=cartpole_cost, frame_size=64,
                      prompts="driving", clip_pretrained=None, clip_mode="coupled")
    scorer = env.get_wrapper_attr("scorer")
    assert isinstance(scorer, CLIPScorer) and scorer.mode == "coupled"
    assert scorer.prompts.positive[0] == "the car is centred on the track and driving safely"
    _, info = env.reset(seed=0)
    assert info["vlm_reward"] + info["vlm_cost"] == pytest.approx(1.0)  # coupled: one softmax


@pytest.mark.parametrize("kwargs, match", [
    ({"scorer": object(), "prompts": "driving"}, "not both"),
    ({"gate": object()}, "gate= needs a scorer"),
])
def test_bad_vlm_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_fn=cartpole_cost, **kwargs)


def test_a_scorer_needs_frames():
    from helpers_vlm import FrameStatsScorer

    with pytest.raises(ValueError, match="needs frames"):
        vw.wrap(gym.make("CartPole-v1"), cost_fn=cartpole_cost, render=False, scorer=FrameStatsScorer())
