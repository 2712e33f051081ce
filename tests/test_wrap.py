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


@pytest.mark.parametrize("kwargs, error, match", [
    ({"clip_mode": "bogus"}, ValueError, r"clip_mode must be one of \('decoupled', 'coupled'\), got 'bogus'"),
    ({"lambda_r": float("nan")}, ValueError, "lambda_r must be finite and >= 0"),
    ({"lambda_c": -1.0}, ValueError, "lambda_c must be finite and >= 0"),
    ({"gated": "yes"}, TypeError, "gated must be True or False"),
    ({"shape_cost": 1}, TypeError, "shape_cost must be True or False"),
    ({"clip_model": ""}, TypeError, "clip_model must be an open_clip architecture name"),
    ({"clip_pretrained": 5}, TypeError, "clip_pretrained must be"),
    ({"render": False, "frame_every": 0}, ValueError, "frame_every must be an integer >= 1"),
    ({"render": False, "frame_size": -3}, ValueError, "frame_size must be an integer >= 1"),
])
def test_arguments_of_a_part_not_built_are_checked_too(kwargs, error, match):
    # No prompts, no scorer: the CLIP scorer and VLMShaping are not built, yet their arguments are checked.
    with pytest.raises(error, match=match):
        vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_fn=cartpole_cost, **kwargs)


def test_wraps_clip_modes_are_the_scorers():
    clip = pytest.importorskip("vlmsafe_wrappers.scoring.clip")
    from vlmsafe_wrappers.stack import _CLIP_MODES

    assert _CLIP_MODES == clip.MODES


def test_a_scorer_needs_frames():
    from helpers_vlm import FrameStatsScorer

    with pytest.raises(ValueError, match="needs frames"):
        vw.wrap(gym.make("CartPole-v1"), cost_fn=cartpole_cost, render=False, scorer=FrameStatsScorer())


# ----------------------------------------------------------------------------- gym.make(env.spec) of a bound scorer


def _agrees_with_the_oracle(env, steps=50):
    _, info = env.reset(seed=0)
    assert info["vlm_cost"] == info["oracle_danger"]
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert info["vlm_cost"] == info["oracle_danger"], (info["vlm_cost"], info["oracle_danger"])
        if terminated or truncated:
            env.reset()


@pytest.mark.parametrize("how", ["wrap", "VLMScore"])
def test_gym_make_of_the_spec_binds_a_new_oracle_to_the_new_env(how):
    from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer
    from vlmsafe_wrappers.wrappers.vlm_score import ScorerOfEnv

    base = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array", width=32, height=32)
    if how == "wrap":
        env = vw.wrap(base, scorer=PrivilegedOracleScorer(base), frame_size=32)
    else:
        env = vw.VLMScore(RenderFrame(base, size=32), PrivilegedOracleScorer(base))
        # The oracle's own arguments are kept (another horizon than the env's info["oracle_danger"] uses).
        other = vw.VLMScore(RenderFrame(base, size=32), PrivilegedOracleScorer(base, horizon=2.0))
        assert other.spec.additional_wrappers[-1].kwargs["scorer"] == ScorerOfEnv(PrivilegedOracleScorer, horizon=2.0)
        assert gym.make(other.spec).get_wrapper_attr("scorer").horizon == 2.0
    rebuilt = gym.make(env.spec)
    scorer = rebuilt.get_wrapper_attr("scorer")
    assert scorer.envs == [rebuilt.unwrapped] and scorer.envs[0] is not base.unwrapped
    _agrees_with_the_oracle(rebuilt)
    _agrees_with_the_oracle(env)  # the original still reads its own env


def test_gym_make_of_the_spec_refuses_a_scorer_bound_to_the_old_env_in_one_line():
    from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer
    from vlmsafe_wrappers.wrappers.vlm_score import BoundScorerError

    class MyOracle:  # a user's scorer that reads the env it was given
        def __init__(self, env):
            self.env, self.oracle_ = env, PrivilegedOracleScorer(env)

        def score(self, frames):
            return self.oracle_.score(frames)

    base = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array", width=32, height=32)
    env = vw.VLMScore(RenderFrame(base, size=32), MyOracle(base))
    _agrees_with_the_oracle(env, steps=5)
    with pytest.raises(BoundScorerError, match=r"^gym.make\(env.spec\) cannot rebuild this VLMScore: its scorer "
                                               r"MyOracle reads the state of the env it was built with") as info:
        gym.make(env.spec)
    assert "\n" not in str(info.value)
