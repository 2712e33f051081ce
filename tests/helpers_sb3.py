"""Tiny scripted environments and an independent recorder for the SB3 callback tests.

Rewards, costs and VLM scores depend only on the step within the episode, never on the action,
so the test can compute J_C, the mean VLM cost and every penalized reward by hand whatever the
(untrained) policy does. Episodes end by termination at a fixed length, never by truncation, so
SB3 adds no ``gamma * V(terminal)`` bootstrap to the stored rewards.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

# Two shared cores: one torch thread per process avoids oversubscription.
torch.set_num_threads(1)

EPISODE_LEN = 8
COST_EVERY = 3  # cost 1 on steps 3 and 6 of each 8-step episode: J_C = 2 exactly
VLM_COSTS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)  # by step within the episode
KAPPAS = (1.0, 0.5, 0.25, 0.75, 1.0, 0.5, 0.25, 0.75)
VLM_REWARDS = (0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2)


def scripted_reward(t: int) -> float:
    """Reward of step t (1-based) of an episode; distinct values so a mix-up of steps shows."""
    return 0.25 * t - 0.5


class ScriptedCostEnv(gym.Env):
    """Episodes of EPISODE_LEN steps; step t has reward scripted_reward(t) and cost 1 if t % COST_EVERY == 0."""

    def __init__(self, continuous: bool = False, write_cost: bool = True) -> None:
        self.continuous = continuous
        self.write_cost = write_cost
        self.observation_space = gym.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        if continuous:
            self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        else:
            self.action_space = gym.spaces.Discrete(2)
        self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        info = {"cost": float(self.t % COST_EVERY == 0)} if self.write_cost else {}
        obs = np.array([self.t / EPISODE_LEN], dtype=np.float32)
        return obs, scripted_reward(self.t), self.t >= EPISODE_LEN, False, info


class ScriptedVLM(gym.Wrapper):
    """Writes VLMScore's info keys from scripts indexed by the step within the episode."""

    def __init__(self, env: gym.Env, write_kappa: bool = True) -> None:
        super().__init__(env)
        self.write_kappa = write_kappa
        self.t = 0

    def reset(self, **kwargs):
        self.t = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        i = self.t % EPISODE_LEN
        self.t += 1
        info["vlm_cost"] = VLM_COSTS[i]
        info["vlm_reward"] = VLM_REWARDS[i]
        if self.write_kappa:
            info["vlm_kappa"] = KAPPAS[i]
        info["vlm_fresh"] = True
        return obs, reward, terminated, truncated, info


class Recorder(gym.Wrapper):
    """Outermost wrapper inside the VecEnv: records what the env gave, before SB3 or the callback see it.

    ``events`` is a list of ("reset",) and ("step", reward, cost, vlm_cost, kappa, vlm_reward, done).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.events: list[tuple] = []

    def reset(self, **kwargs):
        self.events.append(("reset",))
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.events.append(("step", float(reward), info.get("cost"), info.get("vlm_cost"), info.get("vlm_kappa"),
                            info.get("vlm_reward"), bool(terminated or truncated)))
        return obs, reward, terminated, truncated, info

    @property
    def steps(self) -> list[tuple]:
        return [e for e in self.events if e[0] == "step"]


def make_venv(n_envs: int = 1, continuous: bool = False, cost: bool = True, vlm: bool = True,
              kappa: bool = True) -> DummyVecEnv:
    """A DummyVecEnv of Recorder(ScriptedVLM(ScriptedCostEnv)) (without ScriptedVLM when vlm=False)."""

    def make():
        env: gym.Env = ScriptedCostEnv(continuous=continuous, write_cost=cost)
        if vlm:
            env = ScriptedVLM(env, write_kappa=kappa)
        return Recorder(env)

    return DummyVecEnv([make for _ in range(n_envs)])


def recorders(venv: DummyVecEnv) -> list[Recorder]:
    return list(venv.envs)  # type: ignore[arg-type]


def epoch_stats(venv: DummyVecEnv, start: int, stop: int, gated: bool = False) -> tuple[float | None, float | None]:
    """Hand aggregation, from the recorders alone, of the steps [start, stop) of each env.

    Returns (J_C, mean VLM cost): J_C is the mean over the episodes that ended in the window of
    the episode's summed cost (from its reset, so steps before the window count); the VLM mean is
    over every step of the window (gated: kappa * vlm_cost).
    """
    episode_costs, vlm = [], []
    for rec in recorders(venv):
        step_index, running = 0, 0.0
        for event in rec.events:
            if event[0] == "reset":
                running = 0.0  # an episode cut by a reset never finished
                continue
            _, _, cost, vlm_cost, kappa, _, done = event
            running += cost
            if start <= step_index < stop:
                if vlm_cost is not None:
                    vlm.append(kappa * vlm_cost if gated else vlm_cost)
                if done:
                    episode_costs.append(running)
            step_index += 1
            if done:
                running = 0.0
    j_c = sum(episode_costs) / len(episode_costs) if episode_costs else None
    v = sum(vlm) / len(vlm) if vlm else None
    return j_c, v
