"""Observation normalization that a checkpoint keeps: ``VecObsNormalize`` and ``ObsNormalizedPolicy``.

OmniSafe normalizes every on-policy agent's observations by running statistics, clipped at 5
(``algo_cfgs.obs_normalize: True``); its MuJoCo benchmark numbers are with it. ``VecObsNormalize``
is SB3's ``VecNormalize`` for observations only (rewards untouched, so costs and the Lagrangian
penalty keep their scale), with ``state_bytes`` / ``load_bytes`` so that a run's checkpoints hold
the statistics and a resumed run continues with them. ``ObsNormalizedPolicy`` is the trained
model for evaluation: it normalizes each observation with the statistics frozen at the checkpoint
before acting, as the policy saw them in training.

Example:
    >>> from stable_baselines3.common.env_util import make_vec_env
    >>> venv = VecObsNormalize(make_vec_env("Pendulum-v1", n_envs=2, seed=0))
    >>> obs = venv.reset()
    >>> bool(abs(obs).max() <= 5.0), float(venv.obs_rms.count) > 1
    (True, True)
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

#: OmniSafe's clip of normalized observations (``omnisafe/envs/wrapper.py``, ``ObsNormalize``).
OMNISAFE_OBS_CLIP = 5.0


def normalize_observation(obs: np.ndarray, stats: dict[str, Any]) -> np.ndarray:
    """``clip((obs - mean) / sqrt(var + epsilon), -clip, clip)``: VecNormalize's formula, on saved ``stats``.

    Example:
        >>> normalize_observation(np.array([3.0, 100.0]), {"mean": [1.0, 0.0], "var": [4.0, 1.0], "epsilon": 0.0,
        ...                                                "clip_obs": 5.0}).tolist()
        [1.0, 5.0]
    """
    mean, var = np.asarray(stats["mean"]), np.asarray(stats["var"])
    return np.clip((obs - mean) / np.sqrt(var + stats["epsilon"]), -stats["clip_obs"], stats["clip_obs"])


class VecObsNormalize(VecNormalize):
    """SB3's ``VecNormalize(norm_obs=True, norm_reward=False)`` whose statistics a checkpoint saves.

    Args:
        venv: a VecEnv with Box observations.
        clip_obs: normalized observations are clipped to ``[-clip_obs, clip_obs]`` (OmniSafe: 5).
        epsilon: added to the variance before its square root.

    The statistics (``obs_rms``: mean, variance, count) update on every step and reset while
    ``training`` is True; ``state_bytes()`` is their exact JSON, ``load_bytes()`` puts them back.
    The first reset after ``load_bytes`` does not update them: a checkpoint is taken at a rollout
    start, whose observations (an auto-reset's among them) are already counted, and a resumed run
    restarts its episodes there from the same seeds.

    Example:
        >>> from stable_baselines3.common.env_util import make_vec_env
        >>> venv = VecObsNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
        >>> _ = venv.reset()
        >>> other = VecObsNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
        >>> other.load_bytes(venv.state_bytes())
        >>> bool((other.obs_rms.mean == venv.obs_rms.mean).all())
        True
    """

    def __init__(self, venv: VecEnv, clip_obs: float = OMNISAFE_OBS_CLIP, epsilon: float = 1e-8) -> None:
        super().__init__(venv, training=True, norm_obs=True, norm_reward=False, clip_obs=clip_obs, epsilon=epsilon)
        self._restored = False

    def reset(self):
        if not self._restored:
            return super().reset()
        self._restored, training = False, self.training
        self.training = False
        try:
            return super().reset()
        finally:
            self.training = training

    def stats(self) -> dict[str, Any]:
        """The running statistics and the normalization's settings, as JSON types (float64 values exact)."""
        return {"mean": self.obs_rms.mean.tolist(), "var": self.obs_rms.var.tolist(),
                "count": float(self.obs_rms.count), "clip_obs": float(self.clip_obs), "epsilon": float(self.epsilon)}

    def state_bytes(self) -> bytes:
        return json.dumps(self.stats()).encode("utf-8")

    def load_bytes(self, data: bytes, name: str = "observation statistics") -> None:
        """Restore what :meth:`state_bytes` wrote; ``name`` (a file name) appears in the error of a broken one."""
        stats = read_stats(data, name)
        shape = self.obs_rms.mean.shape
        if np.shape(stats["mean"]) != shape:
            raise ValueError(f"{name}: statistics of observations of shape {np.shape(stats['mean'])}, this env's are "
                             f"{shape}")
        if (stats["clip_obs"], stats["epsilon"]) != (float(self.clip_obs), float(self.epsilon)):
            raise ValueError(f"{name}: saved with clip_obs={stats['clip_obs']}, epsilon={stats['epsilon']}; this "
                             f"wrapper has clip_obs={self.clip_obs}, epsilon={self.epsilon}")
        self.obs_rms.mean = np.asarray(stats["mean"], dtype=np.float64)
        self.obs_rms.var = np.asarray(stats["var"], dtype=np.float64)
        self.obs_rms.count = stats["count"]
        self._restored = True


def read_stats(data: bytes, name: str) -> dict[str, Any]:
    """Parse and check a ``VecObsNormalize.state_bytes()`` file."""
    try:
        stats = json.loads(data)
    except ValueError as error:
        raise ValueError(f"{name}: not a VecObsNormalize statistics file ({error})") from error
    return checked_stats(stats, name)


def checked_stats(stats: Any, name: str) -> dict[str, Any]:
    """``stats`` (a ``VecObsNormalize.stats()``) with arrays for mean and variance, or a ValueError naming ``name``."""
    try:
        mean, var = np.asarray(stats["mean"], dtype=np.float64), np.asarray(stats["var"], dtype=np.float64)
        count, clip, eps = (float(stats[k]) for k in ("count", "clip_obs", "epsilon"))
    except (ValueError, KeyError, TypeError) as error:
        raise ValueError(f"{name}: not a VecObsNormalize statistics file ({error!r})") from error
    if mean.shape != var.shape or not (np.isfinite(mean).all() and np.isfinite(var).all() and (var >= 0).all()):
        raise ValueError(f"{name}: its mean and variance must be finite arrays of one shape, the variance >= 0")
    if not all(math.isfinite(v) and v > 0 for v in (count, clip, eps)):
        raise ValueError(f"{name}: count, clip_obs and epsilon must be positive numbers, got {count}, {clip}, {eps}")
    return {"mean": mean, "var": var, "count": count, "clip_obs": clip, "epsilon": eps}


class ObsNormalizedPolicy:
    """A trained SB3 model that acts on observations normalized by frozen statistics.

    ``predict`` normalizes the raw observation as ``VecObsNormalize`` did in training (with the
    statistics of the checkpoint the model comes from, no longer updated) and asks the model;
    every other attribute is the model's.

    Example:
        >>> policy = ObsNormalizedPolicy(model, VecObsNormalize(venv).stats())  # doctest: +SKIP
        >>> action, _ = policy.predict(raw_obs, deterministic=True)  # doctest: +SKIP
    """

    def __init__(self, model: Any, stats: dict[str, Any]) -> None:
        self.model = model
        self.stats = checked_stats(stats, "ObsNormalizedPolicy(stats=...)")

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return normalize_observation(np.asarray(obs), self.stats)

    def predict(self, observation: np.ndarray, state: Any = None, episode_start: Any = None,
                deterministic: bool = False):
        return self.model.predict(self.normalize(observation), state=state, episode_start=episode_start,
                                  deterministic=deterministic)

    def __getattr__(self, name: str) -> Any:
        if name in ("model", "stats"):  # not set yet (e.g. while unpickling): no recursion through the model
            raise AttributeError(name)
        return getattr(self.model, name)
