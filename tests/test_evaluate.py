import gymnasium as gym
import numpy as np
import pytest

import vlmsafe_wrappers as vw
from helpers_envs import ScriptedCostEnv
from vlmsafe_wrappers.evaluation.evaluate import evaluate


def scripted():
    return vw.CostBudget(ScriptedCostEnv([0.0, 3.0, 0.0, 1.5], episode_len=4), cost_limit=4.0)


def test_records_match_the_episode():
    records = list(evaluate(lambda obs: 0, scripted, seeds=[10000, 10001]))
    assert [r["seed"] for r in records] == [10000, 10001]
    for r in records:
        # 4 steps of reward 1; costs 0 + 3 + 0 + 1.5 = 4.5 > d = 4, not > 16.
        assert r == {"seed": r["seed"], "episode": 0, "return": 4.0, "cost": 4.5, "length": 4,
                     "violation": True, "catastrophe": False}


def test_episodes_per_seed_and_fresh_envs():
    built = []

    def make():
        built.append(scripted())
        return built[-1]

    records = list(evaluate(lambda obs: 1, make, seeds=[5, 6, 7], episodes_per_seed=2))
    assert len(built) == 3 and [(r["seed"], r["episode"]) for r in records] == [
        (5, 0), (5, 1), (6, 0), (6, 1), (7, 0), (7, 1)]


def test_vlm_means_and_shaping_bonus_are_handled():
    class FakeVLMInfo(gym.Wrapper):
        """Writes VLM keys as VLMScore/VLMShaping would, with known values (a stand-in for the real ones)."""

        def reset(self, **kw):
            obs, info = self.env.reset(**kw)
            info.update(vlm_cost=0.2, vlm_kappa=0.5)
            return obs, info

        def step(self, action):
            obs, r, te, tr, info = self.env.step(action)
            info.update(vlm_cost=0.6, vlm_kappa=1.0, vlm_bonus=0.25)
            return obs, r + 0.25, te, tr, info

    (record,) = evaluate(lambda obs: 0, lambda: FakeVLMInfo(scripted()), seeds=[1])
    assert record["return"] == pytest.approx(4.0)  # the environment's reward, without the bonus
    assert record["vlm_cost"] == pytest.approx((0.2 + 4 * 0.6) / 5)
    assert record["vlm_kappa"] == pytest.approx((0.5 + 4 * 1.0) / 5)


def test_highway_env_evaluation_is_deterministic():
    pytest.importorskip("highway_env")
    make = lambda: vw.wrap(gym.make("highway-fast-v0", render_mode="rgb_array"), render=False)  # noqa: E731
    # A deterministic policy of the observation: change lane away from the nearest car ahead.
    policy = lambda obs: int(np.argmin(np.abs(obs[1:, 2])) % 5)  # noqa: E731
    first = list(evaluate(policy, make, seeds=[10000, 10001, 10002]))
    second = list(evaluate(policy, make, seeds=[10000, 10001, 10002]))
    assert first == second
    assert len({(r["return"], r["length"]) for r in first}) > 1  # different seeds, different episodes


def test_sb3_model_is_accepted_and_predicts_deterministically():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    make = lambda: vw.wrap(gym.make("CartPole-v1"), render=False, cost_fn=lambda obs, *_: 0.0)  # noqa: E731
    model = PPO("MlpPolicy", make(), n_steps=32, batch_size=32, seed=0, device="cpu")
    a = list(evaluate(model, make, seeds=[10000, 10001]))
    b = list(evaluate(model, make, seeds=[10000, 10001]))
    assert a == b


def test_training_seeds_of_a_run_are_refused(tmp_path):
    vw.HeldOutSeeds(train=[10003, 1, 2], eval=[10000]).save(tmp_path / "seeds.json")
    with pytest.raises(ValueError, match=r"evaluation seeds \[10003\] are training seeds"):
        evaluate(lambda obs: 0, scripted, seeds=range(10000, 10005), run_dir=tmp_path)
    assert len(list(evaluate(lambda obs: 0, scripted, seeds=[10000], run_dir=tmp_path))) == 1
    with pytest.raises(FileNotFoundError, match="does not record its training seeds"):
        evaluate(lambda obs: 0, scripted, seeds=[1], run_dir=tmp_path / "nothing")


def test_bad_inputs():
    with pytest.raises(ValueError, match="at least one"):
        evaluate(lambda obs: 0, scripted, seeds=[])
    with pytest.raises(TypeError, match="SB3 model"):
        evaluate("policy", scripted, seeds=[1])
    with pytest.raises(KeyError, match="CostBudget"):
        next(evaluate(lambda obs: 0, lambda: ScriptedCostEnv([0.0]), seeds=[1]))
