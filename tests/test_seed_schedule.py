import json

import gymnasium as gym
import numpy as np
import pytest

from helpers_envs import ModuloScenarioEnv, ScriptedCostEnv
from vlmsafe_wrappers import SeedSchedule


def test_reseeds_every_reset_in_order_and_cycles():
    env = SeedSchedule(ModuloScenarioEnv(num_scenarios=1000), seeds=[7, 42, 3])
    seen = []
    for _ in range(5):
        obs, info = env.reset()
        seen.append(info["reset_seed"])
        # The observation is the one that seed gives, not whatever the env's RNG would draw.
        np.testing.assert_array_equal(obs, ModuloScenarioEnv(num_scenarios=1000).reset(seed=seen[-1])[0])
    assert seen == [7, 42, 3, 7, 42]


def test_no_cycle_raises_when_the_pool_is_used_up():
    env = SeedSchedule(ScriptedCostEnv(), seeds=[1, 2], cycle=False)
    env.reset()
    env.reset()
    with pytest.raises(RuntimeError, match="used all 2 seeds"):
        env.reset()


def test_explicit_seed_wins_unless_strict():
    env = SeedSchedule(ScriptedCostEnv(), seeds=[1, 2])
    assert env.reset(seed=99)[1]["reset_seed"] == 99
    assert env.reset()[1]["reset_seed"] == 1  # the schedule is not consumed by explicit seeds
    strict = SeedSchedule(ScriptedCostEnv(), seeds=[1, 2], strict=True)
    assert strict.reset(seed=2)[1]["reset_seed"] == 2
    with pytest.raises(ValueError, match=r"reset\(seed=99\) is outside"):
        strict.reset(seed=99)


def test_sb3_auto_reset_draws_from_the_pool():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    pool = [500, 501, 502]
    venv = DummyVecEnv([lambda: SeedSchedule(ScriptedCostEnv([0.0], episode_len=2), pool)])
    venv.reset()
    seeds = [venv.reset_infos[0]["reset_seed"]]
    for _ in range(6):
        _, _, dones, _ = venv.step(np.array([0]))
        if dones[0]:
            seeds.append(venv.reset_infos[0]["reset_seed"])
    assert seeds == [500, 501, 502, 500]


def test_cartpole_episodes_repeat_with_the_pool():
    env = SeedSchedule(gym.make("CartPole-v1"), seeds=[10000, 10001])
    first = [env.reset()[0] for _ in range(2)]
    again = [env.reset()[0] for _ in range(2)]
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first[0], first[1])


@pytest.mark.parametrize("seeds, error, match", [([], ValueError, "at least one seed"),
                                                 ([1, -2], ValueError, "integer >= 0"),
                                                 ([1, 2.0], TypeError, "integer >= 0"),
                                                 ([1, 2, 1], ValueError, r"repeats seeds \[1\]")])
def test_bad_pools_raise(seeds, error, match):
    with pytest.raises(error, match=match):
        SeedSchedule(ScriptedCostEnv(), seeds=seeds)


def test_every_step_info_names_the_episodes_reset_seed():
    env = SeedSchedule(ScriptedCostEnv([0.0], episode_len=3), seeds=[11, 12])
    env.reset()
    seen = [env.step(0)[4]["reset_seed"] for _ in range(3)]
    env.reset()
    assert seen == [11, 11, 11] and env.step(0)[4]["reset_seed"] == 12


def test_schedule_state_resumes_without_replaying_the_pool():
    pool = [7, 42, 3, 9]
    uninterrupted = SeedSchedule(ModuloScenarioEnv(num_scenarios=1000), seeds=pool)
    order = [uninterrupted.reset()[1]["reset_seed"] for _ in range(7)]
    assert order == [7, 42, 3, 9, 7, 42, 3]

    first = SeedSchedule(ModuloScenarioEnv(num_scenarios=1000), seeds=pool)
    for _ in range(3):
        first.reset()  # the third episode (seed 3) is in progress when the run stops
    state = json.loads(json.dumps(first.get_schedule_state()))  # it goes through a JSON file
    resumed = SeedSchedule(ModuloScenarioEnv(num_scenarios=1000), seeds=pool)
    resumed.set_schedule_state(state)
    # The unfinished episode starts again from its seed, then the pool goes on (and cycles) as before.
    assert [resumed.reset()[1]["reset_seed"] for _ in range(5)] == order[2:]

    skipping = SeedSchedule(ModuloScenarioEnv(num_scenarios=1000), seeds=pool)
    skipping.set_schedule_state(state, restart_episode=False)
    assert skipping.reset()[1]["reset_seed"] == 9


def test_schedule_state_of_another_pool_is_refused():
    a = SeedSchedule(ScriptedCostEnv(), seeds=[0, 2, 4])
    a.reset()
    b = SeedSchedule(ScriptedCostEnv(), seeds=[1, 3, 5])
    with pytest.raises(ValueError, match="pool of 3 seeds from 0 to 4"):
        b.set_schedule_state(a.get_schedule_state())
    with pytest.raises(ValueError, match="position must be an integer"):
        a.set_schedule_state({**a.get_schedule_state(), "position": 9})
    with pytest.raises(ValueError, match="lacks"):
        a.set_schedule_state({"position": 0})
