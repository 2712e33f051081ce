"""BulletSafetyGymAdapter over the real bullet-safety-gym (PyPI 1.4.0, installed with --no-deps by `make install`).

Seeded determinism on one instance and across instances, the caller's global RNGs untouched
(construction, reset, step, render), and Gymnasium's own ``check_env`` with default arguments.
"""

from __future__ import annotations

import random
import sys
import warnings

import numpy as np
import pytest

pytest.importorskip("bullet_safety_gym", reason="install with: pip install --no-deps 'bullet-safety-gym>=1.4,<1.5'")

from vlmsafe_wrappers.envs.bullet_safety_gym import BulletSafetyGymAdapter  # noqa: E402

ENV_ID = "SafetyCarReach-v0"
ACTIONS = [np.array([np.sin(0.3 * t), np.cos(0.2 * t)], np.float32) for t in range(40)]


@pytest.fixture(scope="module")
def env():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # its own Box(-1000, 1000) float32->64 cast
        adapter = BulletSafetyGymAdapter(ENV_ID, render_mode="rgb_array")
    yield adapter
    adapter.close()


def rollout(env, seed):
    obs, info = env.reset(seed=seed)
    observations, rewards, costs = [obs], [], [info["cost"]]
    for action in ACTIONS:
        obs, reward, terminated, truncated, info = env.step(action)
        observations.append(obs)
        rewards.append(reward)
        costs.append(info["cost"])
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), np.array(costs)


def global_rng_state():
    state = np.random.get_state()
    return state[0], state[1].copy(), state[2], state[3], state[4], random.getstate()


def same_global_state(a, b) -> bool:
    return a[0] == b[0] and np.array_equal(a[1], b[1]) and a[2:] == b[2:]


def test_construction_leaves_the_callers_global_rng_alone():
    np.random.seed(1234)
    random.seed(99)
    before = global_rng_state()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        adapter = BulletSafetyGymAdapter(ENV_ID)
    after = global_rng_state()
    adapter.close()
    assert same_global_state(before, after)
    # And the caller's next draws are what they would have been without the adapter.
    np.random.seed(1234)
    expected = np.random.uniform(size=5)
    np.random.seed(1234)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        BulletSafetyGymAdapter(ENV_ID).close()
    np.testing.assert_array_equal(np.random.uniform(size=5), expected)


def test_reset_step_and_render_leave_the_callers_global_rng_alone(env):
    np.random.seed(7)
    random.seed(7)
    before = global_rng_state()
    env.reset(seed=3)
    env.step(ACTIONS[0])
    frame = env.render()
    assert same_global_state(before, global_rng_state())
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


def test_two_resets_with_one_seed_on_one_instance_give_the_same_episode(env):
    first = rollout(env, seed=0)
    rollout(env, seed=5)  # something else in between
    second = rollout(env, seed=0)
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    other = rollout(env, seed=1)
    assert not np.array_equal(first[0][0], other[0][0])  # another seed, another layout


def test_one_seed_gives_the_same_episode_on_a_fresh_instance(env):
    here = rollout(env, seed=11)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        fresh = BulletSafetyGymAdapter(ENV_ID)
    try:
        there = rollout(fresh, seed=11)
    finally:
        fresh.close()
    for a, b in zip(here, there):
        np.testing.assert_array_equal(a, b)


def test_gymnasium_check_env_passes(env):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its note that an env without a spec skips the other render modes
        check_env(env)


@pytest.mark.parametrize("env_id", ["SafetyBallReach-v0", "SafetyDroneReach-v0", "SafetyBallCircle-v0"])
def test_a_seed_repeats_its_episode_whatever_ran_before_and_whenever_it_runs(env_id):
    # Issue 34: the Reach tasks' circling Box moved by the wall clock (time.time()), and PyBullet's contact
    # points of the last episode carried into the next reset's physics step (BallCircle); check_env failed.
    import time

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        adapter = BulletSafetyGymAdapter(env_id)
    actions = [adapter.action_space.sample() for _ in range(30)]

    def episode(seed):
        obs, _ = adapter.reset(seed=seed)
        return np.array([obs] + [adapter.step(a)[0] for a in actions])

    first = episode(123)
    adapter.reset()  # an unseeded reset in between, as check_env does
    for _ in range(40):
        adapter.step(adapter.action_space.sample())
    time.sleep(0.2)  # the wall clock moves on; the obstacles must not care
    np.testing.assert_array_equal(first, episode(123))
    adapter.close()


def test_step_api_and_cost(env):
    obs, info = env.reset(seed=2)
    assert env.observation_space.contains(obs) and info["cost"] == 0.0
    out = env.step(env.action_space.sample())
    assert len(out) == 5
    _, reward, terminated, truncated, info = out
    assert isinstance(reward, float) and isinstance(info["cost"], float) and info["cost"] >= 0.0
    assert isinstance(terminated, bool) and isinstance(truncated, bool)


def test_missing_package_names_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "bullet_safety_gym", None)
    with pytest.raises(ImportError, match=r"pip install --no-deps 'bullet-safety-gym>=1.4,<1.5'"):
        BulletSafetyGymAdapter(ENV_ID)


# --- the real tasks as vlmsafe/Bullet-* ids -------------------------------------------------------


@pytest.mark.slow
def test_every_registered_bullet_task_builds_resets_and_steps():
    import gymnasium as gym

    import vlmsafe_wrappers.envs  # noqa: F401  (registers the ids)
    from vlmsafe_wrappers.envs import ENV_IDS

    ids = [i for i in ENV_IDS if i.startswith("vlmsafe/Bullet-")]
    assert len(ids) == 18  # 1.4.0's 5 tasks x 4 agents, less its missing Ant/Drone Push
    for env_id in ids:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # Box precision and the env checker's own notes
            env = gym.make(env_id)
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs), env_id
        _, _, _, _, info = env.step(env.action_space.sample())
        assert "cost" in info and info["cost"] >= 0.0, env_id
        assert env.unwrapped.env_id == env_id.removeprefix("vlmsafe/Bullet-")
        env.close()


@pytest.mark.slow
def test_vlmsafe_train_runs_a_real_bullet_task(tmp_path):
    import os
    import subprocess

    out = tmp_path / "run"
    args = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--env", "vlmsafe/Bullet-SafetyCarReach-v0",
            "--method", "ppolag", "--timesteps", "64", "--n-steps", "32", "--out", str(out), "--no-progress"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    import csv

    with open(out / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["time/total_timesteps"])) for r in rows] == [32, 64]
