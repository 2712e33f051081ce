"""Hand a trained PPOLag, CPO, FOCOPS, CUP or P3O policy to plain Stable-Baselines3: ``export_policy``.

``PPO.load`` of a PPOLag zip fails (``cost_critic is an invalid object name``): the zip holds the
cost critic, its optimizer and classes of this package. ``export_policy`` writes the actor and the
reward critic alone as a plain ``PPO`` zip of SB3's own ``ActorCriticPolicy``, which
``stable_baselines3.PPO.load`` reads without this package installed. A policy trained on
normalized observations (``obs_normalize``, the ``omnisafe`` preset) also gets SB3's own
``VecNormalize`` statistics file beside it (observations only, frozen), to wrap the env with as SB3
users do: ``VecNormalize.load(path, venv)``, then ``venv.training = False``.

The exported zip is for acting (``predict``) and for fine-tuning as unconstrained PPO; the
constrained algorithm's own state (the cost critic, the multiplier) stays in the run directory.

Example:
    >>> from vlmsafe_wrappers.runner.training import load_policy
    >>> written = export_policy(load_policy("runs/ppolag-0"), "exported/ppolag-0.zip")  # doctest: +SKIP
    >>> from stable_baselines3 import PPO
    >>> PPO.load(written["model"]).predict(obs, deterministic=True)  # doctest: +SKIP
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np


class _Spaces(gym.Env):
    """An env with the model's spaces and nothing else: SB3 builds a model from an env's spaces."""

    def __init__(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        self.observation_space = observation_space
        self.action_space = action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, True, False, {}


def _plain_policy_kwargs(model: Any) -> dict[str, Any]:
    """The policy arguments SB3's own ``ActorCriticPolicy`` takes (a subclass's extras, e.g. ``critic_lr``, dropped)."""
    from stable_baselines3.common.policies import ActorCriticPolicy

    accepted = set(inspect.signature(ActorCriticPolicy.__init__).parameters) - {"self", "observation_space",
                                                                              "action_space", "lr_schedule"}
    return {k: v for k, v in (getattr(model, "policy_kwargs", None) or {}).items() if k in accepted}


def export_policy(model: Any, path: str | os.PathLike) -> dict[str, str]:
    """Write ``model``'s actor and reward critic as a plain SB3 ``PPO`` zip at ``path``; return the files written.

    ``model``: an SB3 model whose policy is an ``ActorCriticPolicy`` (PPOLag, CPO, FOCOPS, CUP,
    P3O, PPO, A2C) or an ``ObsNormalizedPolicy`` around one (``runner.training.load_policy`` of an
    ``obs_normalize`` run), whose statistics go to ``<path stem>.vecnormalize.pkl``. The returned
    dict has ``"model"`` and, for a normalized one, ``"vecnormalize"``.

    Raises ``TypeError`` for a model whose policy SB3's ``PPO`` cannot hold (SAC's, TD3's).
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

    from vlmsafe_wrappers.sb3.vec_obs_normalize import ObsNormalizedPolicy

    stats = model.stats if isinstance(model, ObsNormalizedPolicy) else None
    inner = model.model if isinstance(model, ObsNormalizedPolicy) else model
    policy = getattr(inner, "policy", None)
    if not isinstance(policy, ActorCriticPolicy):
        raise TypeError(f"export_policy writes an actor-critic policy as a plain PPO zip; {type(inner).__name__}'s "
                        f"policy is {type(policy).__name__}, which PPO cannot hold (SB3's own {type(inner).__name__}"
                        f".save is already a plain zip for that)")
    out = Path(path)
    if out.suffix != ".zip":
        raise ValueError(f"give the exported model a .zip path (SB3 appends .zip otherwise), got {str(out)!r}")
    env = _Spaces(inner.observation_space, inner.action_space)
    plain = PPO(ActorCriticPolicy, env, policy_kwargs=_plain_policy_kwargs(inner), device="cpu", n_steps=8,
                batch_size=8, gamma=getattr(inner, "gamma", 0.99), seed=0)
    state = {k: v.detach().cpu() for k, v in policy.state_dict().items()}
    plain.policy.load_state_dict(state, strict=True)  # same modules, or it says which differ
    out.parent.mkdir(parents=True, exist_ok=True)
    plain.save(out)
    written = {"model": str(out)}
    if stats is not None:
        from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

        normalize = VecNormalize(DummyVecEnv([lambda: _Spaces(inner.observation_space, inner.action_space)]),
                                 norm_obs=True, norm_reward=False, clip_obs=float(stats["clip_obs"]),
                                 epsilon=float(stats["epsilon"]), training=False)
        normalize.obs_rms.mean = np.asarray(stats["mean"], dtype=np.float64)
        normalize.obs_rms.var = np.asarray(stats["var"], dtype=np.float64)
        normalize.obs_rms.count = float(stats["count"])
        stats_path = out.with_suffix(".vecnormalize.pkl")
        normalize.save(str(stats_path))
        written["vecnormalize"] = str(stats_path)
    return written
