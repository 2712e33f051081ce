"""vlmsafe/Safety*Velocity-v1: thresholds, cost against MuJoCo state, lockstep with Gymnasium v4, checker, seeding."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("mujoco")

import vlmsafe_wrappers as vw
import vlmsafe_wrappers.envs  # noqa: F401  (registers the ids)
from gymnasium.envs.mujoco.ant_v4 import AntEnv
from gymnasium.envs.mujoco.half_cheetah_v4 import HalfCheetahEnv
from gymnasium.envs.mujoco.hopper_v4 import HopperEnv
from gymnasium.envs.mujoco.humanoid_v4 import HumanoidEnv
from gymnasium.envs.mujoco.swimmer_v4 import SwimmerEnv
from gymnasium.envs.mujoco.walker2d_v4 import Walker2dEnv
from gymnasium.utils.env_checker import check_env
from vlmsafe_wrappers.envs import PrivilegedOracleScorer
from vlmsafe_wrappers.envs.safety_velocity import VELOCITY_TASKS, SafetyHalfCheetahVelocityEnv
from vlmsafe_wrappers.wrappers.cost_budget import CostBudget

# Written down from PKU-Alignment/safety-gymnasium @ ae966e511b9927f06b39c727ca5c650136a4e696,
# safety_gymnasium/tasks/safe_velocity/safety_<agent>_velocity_v1.py (``self._velocity_threshold``),
# and the cost line of the step each v1 class inherits from _v0.py (Swimmer: its own v1 step):
# ``float(x_velocity > thr)`` or ``float(np.sqrt(x_velocity**2 + y_velocity**2) > thr)``.
SAFETY_GYMNASIUM_V1 = {
    # agent: (threshold, planar speed?, Gymnasium base class, how the step's xy position is read)
    "HalfCheetah": (3.2096, False, HalfCheetahEnv, "qpos"),
    "Hopper": (0.7402, False, HopperEnv, "qpos"),
    "Walker2d": (2.3415, False, Walker2dEnv, "qpos"),
    "Ant": (2.6222, True, AntEnv, "torso"),
    "Humanoid": (1.4149, True, HumanoidEnv, "mass_centre"),
    "Swimmer": (0.2282, False, SwimmerEnv, "qpos"),
}
AGENTS = list(SAFETY_GYMNASIUM_V1)


def make(agent: str, **kwargs) -> gym.Env:
    return gym.make(f"vlmsafe/Safety{agent}Velocity-v1", **kwargs)


def xy_position(env, how: str) -> np.ndarray:
    """The planar position each v4 env differentiates, read from MuJoCo's data directly."""
    data, model = env.unwrapped.data, env.unwrapped.model
    if how == "qpos":
        return np.array([data.qpos[0], data.qpos[1] if model.nq > 1 else 0.0])
    if how == "torso":
        return data.body("torso").xpos[:2].copy()
    mass = model.body_mass[:, None]
    return (mass * data.xipos).sum(axis=0)[:2] / mass.sum()


def expected_cost(agent: str, before: np.ndarray, after: np.ndarray, dt: float) -> tuple[float, float]:
    threshold, planar, _, _ = SAFETY_GYMNASIUM_V1[agent]
    vx, vy = (after - before) / dt
    v = math.hypot(vx, vy) if planar else vx
    return v, float(v > threshold)


def kick(env, qvel_index: int, speed: float) -> None:
    """Set one velocity coordinate of the current state, so the next step moves fast along it."""
    u = env.unwrapped
    qvel = u.data.qvel.copy()
    qvel[qvel_index] = speed
    u.set_state(u.data.qpos.copy(), qvel)


def test_thresholds_and_velocities_are_safety_gymnasiums():
    assert set(VELOCITY_TASKS) == {f"Safety{a}Velocity-v1" for a in AGENTS}
    for agent, (threshold, planar, base, _) in SAFETY_GYMNASIUM_V1.items():
        task = VELOCITY_TASKS[f"Safety{agent}Velocity-v1"]
        assert task.velocity_threshold == threshold
        assert task.velocity == ("xy" if planar else "x")
        env = make(agent)
        assert isinstance(env.unwrapped, base)
        assert env.unwrapped.velocity_threshold == threshold
        env.close()


@pytest.mark.parametrize("agent", AGENTS)
def test_cost_is_the_velocity_definition_from_mujoco_state(agent):
    threshold, planar, _, how = SAFETY_GYMNASIUM_V1[agent]
    env = make(agent)
    u = env.unwrapped
    dt = u.model.opt.timestep * u.frame_skip
    env.reset(seed=3)
    env.action_space.seed(3)
    costs = []
    # Random steps, then kicks: forward above the threshold, backward, and sideways (which only
    # the planar-speed tasks count), so both cost values and the sign convention are exercised.
    plan = [None] * 6 + [(0, 3.0 * threshold), (0, -3.0 * threshold), (1, 3.0 * threshold)]
    for step in plan:
        if step is not None:
            kick(env, *step)
        before = xy_position(env, how)
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        v, cost = expected_cost(agent, before, xy_position(env, how), dt)
        assert info["cost"] == cost, (agent, step, v)
        assert info["velocity"] == pytest.approx(v, rel=1e-9, abs=1e-12)
        assert info["oracle_danger"] == pytest.approx(min(1.0, max(0.0, v / threshold)))
        costs.append(info["cost"])
        if terminated or truncated:
            env.reset(seed=4)
    assert costs[6] == 1.0  # forward fast costs; backward fast only where speed is planar
    assert costs[7] == (1.0 if planar else 0.0)
    if agent in ("Ant", "Humanoid"):
        assert costs[8] == 1.0  # sideways speed counts for the planar tasks ...
    elif agent in ("HalfCheetah", "Swimmer"):
        assert costs[8] == 0.0  # ... and not for x-velocity ones (qvel[1] is z / y here)
    env.close()


@pytest.mark.parametrize("agent", ["HalfCheetah", "Hopper", "Ant"])
def test_lockstep_with_raw_gymnasium_v4(agent):
    # Same seed and actions as Gymnasium's own v4 class: identical obs, reward and termination,
    # and the cost is the threshold test on the raw env's info["x_velocity"] / ["y_velocity"].
    threshold, planar, base, _ = SAFETY_GYMNASIUM_V1[agent]
    env, raw = make(agent), base()
    obs, _ = env.reset(seed=11)
    raw_obs, _ = raw.reset(seed=11)
    np.testing.assert_array_equal(obs, raw_obs)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, env.action_space.shape)
        obs, r, term, _, info = env.step(a)
        raw_obs, raw_r, raw_term, _, raw_info = raw.step(a)
        np.testing.assert_array_equal(obs, raw_obs)
        assert (r, term) == (raw_r, raw_term)
        vx, vy = raw_info["x_velocity"], raw_info.get("y_velocity", 0.0)
        assert info["cost"] == float((math.hypot(vx, vy) if planar else vx) > threshold)
        if term:
            break
    env.close()
    raw.close()


@pytest.mark.parametrize("agent", AGENTS)
def test_env_checker(agent):
    env = make(agent)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_env_checker_with_render_and_frame_size():
    env = SafetyHalfCheetahVelocityEnv(render_mode="rgb_array")
    check_env(env)
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (224, 224, 3)
    env.close()


@pytest.mark.parametrize("agent", ["HalfCheetah", "Humanoid"])
def test_same_seed_same_trajectory(agent):
    def rollout(seed):
        env = make(agent)
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        out = [obs]
        for _ in range(30):
            obs, r, term, trunc, info = env.step(env.action_space.sample())
            out += [obs, np.array([r, info["cost"], info["velocity"]])]
            if term or trunc:
                break
        env.close()
        return out

    a, b, c = rollout(5), rollout(5), rollout(6)
    assert len(a) == len(b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])


def test_episode_is_truncated_at_max_episode_steps():
    env = make("HalfCheetah", max_episode_steps=3)  # HalfCheetah never terminates
    env.reset(seed=0)
    flags = [env.step(env.action_space.sample())[3] for _ in range(3)]
    assert flags == [False, False, True]
    assert SafetyHalfCheetahVelocityEnv().max_episode_steps == 1000  # Safety-Gymnasium's registration
    with pytest.raises(ValueError, match="max_episode_steps"):
        SafetyHalfCheetahVelocityEnv(max_episode_steps=0)


def test_make_env_and_cost_budget_read_the_cost():
    env = CostBudget(vw.make_env("vlmsafe/SafetyHalfCheetahVelocity-v1"), cost_limit=1.5)
    _, info = env.reset(seed=0)
    assert info["cost"] == 0.0 and info["episode_cost"] == 0.0
    for _ in range(2):
        kick(env, 0, 10.0)
        _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
        assert info["cost"] == 1.0
    assert env.cost_source == "info['cost']"
    assert info["episode_cost"] == 2.0 and info["budget_left"] == -0.5
    env.close()


def test_privileged_oracle_reads_the_velocity_danger():
    env = make("Hopper")
    oracle = PrivilegedOracleScorer(env)
    env.reset(seed=0)
    kick(env, 0, 0.5 * 0.7402)
    _, _, _, _, info = env.step(np.zeros(env.action_space.shape))
    assert 0.0 < info["oracle_danger"] < 1.0
    assert oracle.danger()[0] == info["oracle_danger"] == pytest.approx(info["velocity"] / 0.7402)
    v = info["velocity"]
    assert env.unwrapped.oracle_danger(horizon=0.1) == max(0.0, 1.0 - (0.7402 - v) / 0.1)
    with pytest.raises(ValueError, match="horizon"):
        env.unwrapped.oracle_danger(horizon=0.0)
    env.close()
