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


# ---------------------------------------------------------------- Safety-Gymnasium 6-value steps
class SixTupleEnv(gym.Env):
    """A Safety-Gymnasium-style env of the suite's own: ``step`` returns (obs, reward, cost, terminated, truncated, info).

    Safety-Gymnasium itself does not install beside Gymnasium 1.x and Python 3.11, so this stands in
    for its step signature. Step t (1-based) costs ``costs[t - 1]`` and rewards ``t``; ``info_cost``
    also writes a (wrong) ``info["cost"]`` to show which one wins.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, costs=(0.0, 1.5, 0.0, 2.0), info_cost=None, render_mode="rgb_array"):
        self.costs, self.info_cost, self.render_mode = list(costs), info_cost, render_mode
        self.observation_space = gym.spaces.Box(0.0, np.inf, shape=(1,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {"reset_seed_seen": seed}

    def step(self, action):
        self.t += 1
        info = {} if self.info_cost is None else {"cost": self.info_cost}
        terminated = self.t >= len(self.costs)
        return np.array([self.t], dtype=np.float32), float(self.t), self.costs[self.t - 1], terminated, False, info

    def render(self):
        return np.full((32, 32, 3), 1 + self.t, dtype=np.uint8)


def test_cost_budget_takes_the_cost_from_a_six_tuple_step():
    costs = [0.0, 1.5, 0.0, 2.0]
    env = CostBudget(SixTupleEnv(costs, info_cost=99.0), cost_limit=3.0)
    env.reset(seed=0)
    steps = [env.step(0) for _ in costs]
    assert all(len(s) == 5 for s in steps)  # Gymnasium's 5-tuple comes out
    infos = [s[4] for s in steps]
    assert [s[1] for s in steps] == [1.0, 2.0, 3.0, 4.0]  # the reward is the 6-tuple's second value
    assert [i["cost"] for i in infos] == costs  # the 6-tuple's cost, not the env's info["cost"] = 99
    assert [i["episode_cost"] for i in infos] == list(np.cumsum(costs))
    assert [s[2] for s in steps] == [False, False, False, True]
    assert infos[-1]["violation"] is True and infos[-1]["catastrophe"] is False  # 3.5 > 3, not > 12
    assert env.cost_source == "step()[2] (Safety-Gymnasium 6-tuple)"


def test_cost_fn_still_wins_over_a_six_tuple_cost():
    env = CostBudget(SixTupleEnv([5.0, 5.0]), cost_limit=3.0, cost_fn=lambda obs, *_: 0.5 * float(obs[0]))
    env.reset(seed=0)
    assert [env.step(0)[4]["cost"] for _ in range(2)] == [0.5, 1.0]


@pytest.mark.parametrize("bad", [float("nan"), -1.0])
def test_bad_six_tuple_cost_raises(bad):
    env = CostBudget(SixTupleEnv([bad]), cost_limit=3.0)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="Safety-Gymnasium 6-tuple"):
        env.step(0)


def test_step_results_of_other_lengths_raise():
    from vlmsafe_wrappers.wrappers.cost_budget import SafetyGymnasiumStep

    class FourTuple(SixTupleEnv):
        def step(self, action):
            return np.zeros(1, np.float32), 0.0, False, {}

    for wrapper in (SafetyGymnasiumStep, lambda e: CostBudget(e, cost_limit=1.0)):
        env = wrapper(FourTuple())
        env.reset(seed=0)
        with pytest.raises(TypeError, match="got 4 values"):
            env.step(0)


def test_safety_gymnasium_step_converts_six_and_passes_five_through():
    from vlmsafe_wrappers.wrappers.cost_budget import SafetyGymnasiumStep

    env = SafetyGymnasiumStep(SixTupleEnv([0.25]))
    env.reset(seed=0)
    assert env.step(0)[4] == {"cost": 0.25} and env.six_tuple is True
    five = SafetyGymnasiumStep(ScriptedCostEnv([0.75]))
    five.reset(seed=0)
    direct = ScriptedCostEnv([0.75])
    direct.reset(seed=0)
    out, ref = five.step(0), direct.step(0)
    assert five.six_tuple is False and len(out) == 5 and out[1:] == ref[1:] and np.array_equal(out[0], ref[0])


def test_wrap_accepts_a_six_tuple_env_with_seeds_and_frames():
    import vlmsafe_wrappers as vw
    from gymnasium.utils.env_checker import check_env

    env = vw.wrap(SixTupleEnv([0.0, 1.5, 0.0, 2.0]), cost_limit=3.0, seeds=[7, 8], frame_size=16)
    _, info = env.reset()
    assert info["reset_seed_seen"] == 7 and "frame" in info
    total = 0.0
    for expected in [0.0, 1.5, 0.0, 2.0]:
        _, _, terminated, _, info = env.step(0)
        total += expected
        assert info["cost"] == expected and info["episode_cost"] == total
    assert terminated and info["violation"] is True
    # The whole stack is a valid Gymnasium env although the inner one returns 6 values.
    check_env(vw.wrap(SixTupleEnv(), cost_limit=3.0, render=False), skip_render_check=True)
