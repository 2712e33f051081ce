import math
import re

import gymnasium as gym
import numpy as np
import pytest

from helpers_envs import ScriptedCostEnv
from vlmsafe_wrappers import CostBudget


def run_episode(env, seed=0):
    env.reset(seed=seed)
    infos = []
    while True:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        infos.append(info)
        if terminated or truncated:
            return infos


def test_cost_from_info_and_running_episode_cost():
    costs = [0.0, 2.0, 0.5, 0.0, 3.0]
    env = CostBudget(ScriptedCostEnv(costs), cost_limit=5.0)
    infos = run_episode(env)
    assert [i["cost"] for i in infos] == costs
    assert [i["episode_cost"] for i in infos] == list(np.cumsum(costs))
    assert all(i["cost_limit"] == 5.0 for i in infos)
    assert [i["budget_left"] for i in infos] == [5.0 - c for c in np.cumsum(costs)]
    assert env.cost_source == "info['cost']"


def test_violation_and_catastrophe_only_on_last_step_and_strict():
    # J_C = 5.5 > d = 5 (violation), not > 4d.
    infos = run_episode(CostBudget(ScriptedCostEnv([0.0, 2.0, 0.5, 0.0, 3.0]), cost_limit=5.0))
    assert all("violation" not in i and "catastrophe" not in i for i in infos[:-1])
    assert infos[-1]["violation"] is True and infos[-1]["catastrophe"] is False
    # J_C == d exactly is within budget: the contract is J_C > d.
    last = run_episode(CostBudget(ScriptedCostEnv([1.0] * 5), cost_limit=5.0))[-1]
    assert last["episode_cost"] == 5.0 and last["violation"] is False
    # J_C = 21 > 4 * 5.
    last = run_episode(CostBudget(ScriptedCostEnv([7.0] * 3), cost_limit=5.0))[-1]
    assert last["violation"] is True and last["catastrophe"] is True
    # Exactly 4d is not a catastrophe.
    last = run_episode(CostBudget(ScriptedCostEnv([10.0] * 2), cost_limit=5.0))[-1]
    assert last["episode_cost"] == 20.0 and last["catastrophe"] is False


def test_truncation_ends_the_episode_for_the_accounting():
    env = CostBudget(gym.wrappers.TimeLimit(ScriptedCostEnv([1.0], episode_len=100), max_episode_steps=3), 2.0)
    infos = run_episode(env)
    assert len(infos) == 3 and infos[-1]["violation"] is True


def test_reset_clears_the_accounting():
    env = CostBudget(ScriptedCostEnv([1.0, 1.0]), cost_limit=5.0)
    run_episode(env)
    obs, info = env.reset(seed=1)
    assert info["episode_cost"] == 0.0 and info["cost_limit"] == 5.0 and "cost" not in info
    _, _, _, _, info = env.step(0)
    assert info["episode_cost"] == 1.0


def test_cost_fn_wins_over_info_cost():
    seen = []

    def cost_fn(obs, action, reward, terminated, truncated, info):
        seen.append((float(obs[0]), action, reward, terminated, truncated, dict(info)))
        return 0.25

    env = CostBudget(ScriptedCostEnv([9.0, 9.0]), cost_limit=1.0, cost_fn=cost_fn)
    infos = run_episode(env)
    assert [i["cost"] for i in infos] == [0.25, 0.25]
    assert seen[0][0] == 1.0 and seen[0][2] == 1.0 and seen[0][5]["cost"] == 9.0
    assert seen[1][3] is True  # terminated is passed through
    assert env.cost_source == "cost_fn"


def test_cost_from_highway_env_crashes():
    pytest.importorskip("highway_env")
    env = CostBudget(gym.make("highway-fast-v0"), cost_limit=25.0)
    env.action_space.seed(0)
    crashed_any = False
    for seed in range(5):
        env.reset(seed=seed)
        done, total = False, 0.0
        while not done:
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            done = terminated or truncated
            assert info["cost"] == (1.0 if info["crashed"] else 0.0)
            total += info["cost"]
            assert info["episode_cost"] == total
        crashed_any |= total > 0
    assert env.cost_source == "info['crashed']"
    assert crashed_any, "a random policy on highway-fast-v0 should crash within 5 episodes"


def test_missing_cost_raises_at_first_step_naming_cost_fn():
    env = CostBudget(ScriptedCostEnv([0.0], cost_key=None), cost_limit=1.0)
    env.reset(seed=0)
    with pytest.raises(KeyError, match="cost_fn"):
        env.step(0)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -0.5])
def test_bad_cost_values_raise_naming_step_and_value(bad):
    env = CostBudget(ScriptedCostEnv([0.0, bad]), cost_limit=1.0)
    env.reset(seed=0)
    env.step(0)
    with pytest.raises(ValueError, match=rf"step 2 .*{re.escape(repr(bad))}"):
        env.step(0)


def test_non_numeric_cost_raises():
    env = CostBudget(ScriptedCostEnv(["high"]), cost_limit=1.0)
    env.reset(seed=0)
    with pytest.raises(TypeError, match="not a number"):
        env.step(0)


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_bad_cost_limit_raises(bad):
    with pytest.raises(ValueError, match="cost_limit must be finite and > 0"):
        CostBudget(ScriptedCostEnv(), cost_limit=bad)


@pytest.mark.parametrize("bad", ["25", True, None])
def test_non_number_cost_limit_raises(bad):
    with pytest.raises(TypeError, match="cost_limit must be a real number"):
        CostBudget(ScriptedCostEnv(), cost_limit=bad)


def test_non_callable_cost_fn_raises():
    with pytest.raises(TypeError, match="cost_fn must be callable"):
        CostBudget(ScriptedCostEnv(), cost_fn="crashed")
