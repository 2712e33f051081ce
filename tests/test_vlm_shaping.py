import math

import gymnasium as gym
import numpy as np
import pytest

from helpers_vlm import FrameStatsScorer, cartpole_cost, expected_scores, make_cartpole, scorer_view
from vlmsafe_wrappers import CostBudget, RenderFrame
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.wrappers.vlm_score import VLMScore
from vlmsafe_wrappers.wrappers.vlm_shaping import VLMShaping

GATE = ConfidenceGate(s=50.0, c=0.49)


def shaped_stack(every=2, **kwargs):
    return VLMShaping(VLMScore(make_cartpole(every=every), FrameStatsScorer(), gate=GATE), **kwargs)


def run(env, steps=12, seed=3):
    """Yield (obs, reward, info, scores-by-hand) for each step, the scores held between frames."""
    _, info = env.reset(seed=seed)
    last = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)
    for t in range(steps):
        obs, reward, terminated, truncated, info = env.step(t % 2)
        if "frame" in info:
            last = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)
        yield obs, reward, info, last
        if terminated or truncated:
            _, info = env.reset()
            last = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)


def test_gated_reward_shaping_formula():
    env = shaped_stack(every=2, lambda_r=0.3)
    seen_kappas = set()
    for _, reward, info, by_hand in run(env):
        bonus = by_hand["vlm_kappa"] * 0.3 * by_hand["vlm_reward"]
        # CartPole pays 1.0 a step.
        assert reward == pytest.approx(1.0 + bonus, rel=1e-12)
        assert info["vlm_bonus"] == pytest.approx(bonus, rel=1e-12)
        assert type(reward) is float
        assert "shaped_cost" not in info
        seen_kappas.add(round(by_hand["vlm_kappa"], 9))
    assert len(seen_kappas) > 1  # kappa really varied, so a wrong kappa would show


def test_ungated_shaping_uses_kappa_one():
    env = shaped_stack(every=1, lambda_r=0.1, gated=False)
    for _, reward, info, by_hand in run(env, steps=6):
        assert by_hand["vlm_kappa"] < 0.9  # gating would have changed the number
        assert reward == pytest.approx(1.0 + 0.1 * by_hand["vlm_reward"], rel=1e-12)
        assert info["vlm_bonus"] == pytest.approx(0.1 * by_hand["vlm_reward"], rel=1e-12)


def test_zero_lambda_leaves_the_reward_alone():
    for _, reward, info, _ in run(shaped_stack(lambda_r=0.0), steps=4):
        assert reward == 1.0 and info["vlm_bonus"] == 0.0


def test_cost_shaping_writes_shaped_cost_and_leaves_cost_untouched():
    env = shaped_stack(every=2, lambda_r=0.1, lambda_c=0.7, shape_cost=True)
    costs = []
    for obs, reward, info, by_hand in run(env, steps=30):
        # The env's own cost, as CostBudget's cost_fn defines it from the observation.
        own_cost = cartpole_cost(obs, None, None, None, None, None)
        assert info["cost"] == own_cost
        assert info["shaped_cost"] == pytest.approx(own_cost + by_hand["vlm_kappa"] * 0.7 * by_hand["vlm_cost"], rel=1e-12)
        assert reward == pytest.approx(1.0 + by_hand["vlm_kappa"] * 0.1 * by_hand["vlm_reward"], rel=1e-12)
        costs.append(own_cost)
    assert set(costs) == {0.0, 1.0}  # both branches of the cost were exercised


def test_episode_cost_stays_the_environments_own():
    env = shaped_stack(every=1, shape_cost=True)
    env.reset(seed=0)
    total = 0.0
    for t in range(8):
        obs, _, terminated, truncated, info = env.step(t % 2)
        total += cartpole_cost(obs, None, None, None, None, None)
        assert info["episode_cost"] == total
        if terminated or truncated:
            break


@pytest.mark.parametrize("name", ["lambda_r", "lambda_c"])
@pytest.mark.parametrize("bad", [-0.1, math.inf, math.nan])
def test_bad_lambdas_are_rejected(name, bad):
    with pytest.raises(ValueError, match=f"{name} must be finite and >= 0"):
        shaped_stack(**{name: bad})


def test_bad_argument_types_are_rejected():
    with pytest.raises(TypeError, match="lambda_r must be a real number"):
        shaped_stack(lambda_r="0.1")
    with pytest.raises(TypeError, match="lambda_c must be a real number"):
        shaped_stack(lambda_c=True)
    with pytest.raises(TypeError, match="gated must be True or False"):
        shaped_stack(gated=1)
    with pytest.raises(TypeError, match="shape_cost must be True or False"):
        shaped_stack(shape_cost="yes")


def test_missing_scores_name_the_wrapper_that_provides_them():
    env = VLMShaping(make_cartpole())  # no VLMScore
    env.reset(seed=0)
    with pytest.raises(KeyError, match=r"info\['vlm_kappa'\], which VLMScore writes"):
        env.step(0)
    env = VLMShaping(make_cartpole(), gated=False)
    env.reset(seed=0)
    with pytest.raises(KeyError, match=r"info\['vlm_reward'\], which VLMScore writes"):
        env.step(0)


def test_missing_cost_names_cost_budget():
    no_budget = RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=32)
    env = VLMShaping(VLMScore(no_budget, FrameStatsScorer()), shape_cost=True)
    env.reset(seed=0)
    with pytest.raises(KeyError, match=r"info\['cost'\], which CostBudget writes"):
        env.step(0)
    # Without shape_cost the cost is not needed.
    env = VLMShaping(VLMScore(no_budget, FrameStatsScorer()))
    env.reset(seed=0)
    assert np.isfinite(env.step(0)[1])


def test_attributes_record_the_arguments():
    env = shaped_stack(lambda_r=0.2, lambda_c=0.4, gated=False, shape_cost=True)
    assert (env.lambda_r, env.lambda_c, env.gated, env.shape_cost) == (0.2, 0.4, False, True)
    assert isinstance(env.env, VLMScore) and isinstance(env.env.env, RenderFrame)
    assert isinstance(env.env.env.env, CostBudget)


def test_vector_shaping_equals_single_env_shaping():
    """VecVLMShaping over VecVLMScore gives each env the reward VLMShaping gives it alone."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from vlmsafe_wrappers.sb3 import VecVLMScore, VecVLMShaping
    from vlmsafe_wrappers.scoring import ConfidenceGate
    from vlmsafe_wrappers.wrappers import VLMScore, VLMShaping

    gate = ConfidenceGate(s=5.0, c=0.0)
    scorer = FrameStatsScorer()

    def make():
        return RenderFrame(CostBudget(gym.make("CartPole-v1", render_mode="rgb_array"), cost_limit=5.0,
                                      cost_fn=lambda obs, *_: float(abs(obs[2]) > 0.05)), size=32, every=2)

    venv = VecVLMShaping(VecVLMScore(DummyVecEnv([make, make]), scorer, gate), lambda_r=0.3, lambda_c=0.7,
                         shape_cost=True)
    venv.seed(7)
    venv.reset()
    singles = [VLMShaping(VLMScore(make(), scorer, gate), lambda_r=0.3, lambda_c=0.7, shape_cost=True)
               for _ in range(2)]
    for i, env in enumerate(singles):
        env.reset(seed=7 + i)
    for _ in range(6):
        actions = np.array([0, 1])
        _, rewards, dones, infos = venv.step(actions)
        assert not dones.any()
        for i, env in enumerate(singles):
            _, reward, _, _, info = env.step(int(actions[i]))
            assert rewards[i] == pytest.approx(reward, rel=1e-6)
            assert infos[i]["shaped_cost"] == pytest.approx(info["shaped_cost"])
            assert infos[i]["vlm_bonus"] == pytest.approx(info["vlm_bonus"])
