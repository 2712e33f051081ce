"""Random network distillation (Burda et al. 2018) novelty as the per-step danger cost: PPOLag-RND.

The paper's non-VLM anticipation baseline replaces c_vlm by the novelty of the policy's
observations, routed the same way (into the eta2 term of the multiplier). As its appendix
describes it: a fixed, randomly initialized target MLP f_theta and a trained predictor f_phi
(both observation -> 64 -> 64 -> 32, ReLU; predictor Adam learning rate 1e-4), the prediction
error ``e = mean_k (f_phi(s)_k - f_theta(s)_k)^2``, its running-mean/std standardization
``z = (e - mu_e) / sigma_e`` and the novelty

    nu = 1 - exp(-max(z, 0))      in [0, 1),

so an error at or below its running mean costs 0 and one several standard deviations above it
approaches 1. Observations are standardized by their own running mean and std and clipped to
[-5, 5] before both networks (as in Burda et al.), so the scale of a state variable does not
decide its novelty. Both running statistics are updated with every observation (``observe``);
the predictor is trained on the observations gathered since its last update (``fit``).

RND works on observations, not frames, so it is not a ``Scorer``: :class:`VecRNDCost` sits on
the SB3 VecEnv, writes ``info["vlm_cost"]`` (the key the multiplier's eta2 term reads; RND
replaces c_vlm) plus ``info["rnd_novelty"]`` and ``info["rnd_error"]`` for every step, and fits
the predictor every ``update_every`` env steps (the rollout size in ``build_training``).
This module imports torch and stable_baselines3.
"""

from __future__ import annotations

import io
import os
from typing import Any

import numpy as np
from gymnasium import spaces

from vlmsafe_wrappers._optional import require

require("stable_baselines3", "sb3", "the RND novelty scorer (RNDScorer, VecRNDScore)")
import torch  # noqa: E402
from stable_baselines3.common.running_mean_std import RunningMeanStd  # noqa: E402
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from torch import nn

from vlmsafe_wrappers.fileio import atomic_write_bytes
from vlmsafe_wrappers.validation import check_positive_finite, check_positive_int

__all__ = ["RNDNovelty", "VecRNDCost", "find_rnd_cost"]

_OBS_CLIP = 5.0
_STATE_VERSION = 1


def _mlp(inputs: int, hidden: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                         nn.Linear(hidden, outputs))


class RNDNovelty:
    """The RND novelty of flat observations: a fixed random target, a trained predictor, running stats.

    Args:
        obs_dim: the length of a (flattened) observation.
        hidden, features: the MLPs' hidden width and output size (the paper: 64 and 32).
        learning_rate: the predictor's Adam learning rate (the paper: 1e-4).
        epochs, batch_size: passes and minibatch size of each ``fit``.
        seed: seeds both networks' initialization and the minibatch order.
        device: torch device of the networks.

    Example:
        >>> import numpy as np
        >>> rnd = RNDNovelty(obs_dim=3, seed=0)
        >>> nu = rnd.observe(np.zeros((4, 3), np.float32))
        >>> nu.shape, bool(((0 <= nu) & (nu < 1)).all())
        ((4,), True)
    """

    def __init__(self, obs_dim: int, hidden: int = 64, features: int = 32, learning_rate: float = 1e-4,
                 epochs: int = 4, batch_size: int = 64, seed: int = 0, device: str | torch.device = "cpu") -> None:
        self.obs_dim = check_positive_int(obs_dim, "obs_dim")
        self.hidden = check_positive_int(hidden, "hidden")
        self.features = check_positive_int(features, "features")
        self.learning_rate = check_positive_finite(learning_rate, "learning_rate")
        self.epochs = check_positive_int(epochs, "epochs")
        self.batch_size = check_positive_int(batch_size, "batch_size")
        self.device = torch.device(device)
        generator = torch.Generator().manual_seed(int(seed))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            self.target = _mlp(self.obs_dim, self.hidden, self.features).to(self.device)
            self.predictor = _mlp(self.obs_dim, self.hidden, self.features).to(self.device)
        self.target.requires_grad_(False)  # the target stays random forever
        self.optimizer = torch.optim.Adam(self.predictor.parameters(), lr=self.learning_rate)
        self._generator = generator
        # A negligible prior count: the statistics are those of everything observed so far (SB3's
        # default prior, variance 1 at count 1e-4, visibly inflates the variance of small errors).
        self.obs_stats = RunningMeanStd(epsilon=1e-12, shape=(self.obs_dim,))
        self.error_stats = RunningMeanStd(epsilon=1e-12, shape=())
        self.n_fits = 0

    # --- the signal ---------------------------------------------------------------------------

    def _check(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float64)
        if obs.ndim != 2 or obs.shape[1] != self.obs_dim:
            raise ValueError(f"RNDNovelty expects observations of shape (N, {self.obs_dim}), got {obs.shape}")
        if not np.isfinite(obs).all():
            raise ValueError("RNDNovelty: observations must be finite")
        return obs

    def _normalized(self, obs: np.ndarray) -> torch.Tensor:
        z = (obs - self.obs_stats.mean) / np.sqrt(self.obs_stats.var + 1e-8)
        return torch.as_tensor(np.clip(z, -_OBS_CLIP, _OBS_CLIP), dtype=torch.float32, device=self.device)

    def errors(self, obs: np.ndarray) -> np.ndarray:
        """The prediction error e per observation (no statistics change)."""
        x = self._normalized(self._check(obs))
        with torch.no_grad():
            return (self.predictor(x) - self.target(x)).pow(2).mean(dim=1).double().cpu().numpy()

    def novelty(self, obs: np.ndarray) -> np.ndarray:
        """nu = 1 - exp(-max(z, 0)) with the current statistics (no statistics change)."""
        return self._novelty_of(self.errors(obs))

    def _novelty_of(self, errors: np.ndarray) -> np.ndarray:
        z = (errors - self.error_stats.mean) / np.sqrt(self.error_stats.var + 1e-8)
        return 1.0 - np.exp(-np.maximum(z, 0.0))

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """Update the observation and error statistics with ``obs``, then return its novelty."""
        obs = self._check(obs)
        self.obs_stats.update(obs)
        errors = self.errors(obs)
        self.error_stats.update(errors)
        return self._novelty_of(errors)

    def fit(self, obs: np.ndarray) -> float:
        """Train the predictor on ``obs`` (``epochs`` shuffled passes); returns the mean minibatch loss.

        Example:
            >>> rnd = RNDNovelty(obs_dim=2, learning_rate=1e-3, seed=0)
            >>> obs = np.random.default_rng(0).normal(size=(256, 2))
            >>> _ = rnd.observe(obs)
            >>> before = rnd.errors(obs).mean()
            >>> _ = [rnd.fit(obs) for _ in range(5)]
            >>> bool(rnd.errors(obs).mean() < before)
            True
        """
        x = self._normalized(self._check(obs))
        losses = []
        for _ in range(self.epochs):
            order = torch.randperm(len(x), generator=self._generator).to(self.device)
            for start in range(0, len(x), self.batch_size):
                batch = x[order[start : start + self.batch_size]]
                loss = (self.predictor(batch) - self.target(batch)).pow(2).mean()
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                losses.append(loss.item())
        self.n_fits += 1
        return float(np.mean(losses))

    # --- state --------------------------------------------------------------------------------

    def _config(self) -> dict[str, Any]:
        return {"obs_dim": self.obs_dim, "hidden": self.hidden, "features": self.features,
                "learning_rate": self.learning_rate, "epochs": self.epochs, "batch_size": self.batch_size}

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimizer, running statistics and the shuffling RNG: everything ``fit`` and ``observe`` use."""
        return {
            "version": _STATE_VERSION, "config": self._config(),
            "target": self.target.state_dict(), "predictor": self.predictor.state_dict(),
            "optimizer": self.optimizer.state_dict(), "generator": self._generator.get_state(),
            # tensors and numbers only, so the file loads with torch.load(weights_only=True)
            "obs_stats": [torch.from_numpy(self.obs_stats.mean.copy()), torch.from_numpy(self.obs_stats.var.copy()),
                          float(self.obs_stats.count)],
            "error_stats": [float(self.error_stats.mean), float(self.error_stats.var), float(self.error_stats.count)],
            "n_fits": self.n_fits,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore a ``state_dict()`` into an ``RNDNovelty`` built with the same arguments."""
        if not isinstance(state, dict) or state.get("version") != _STATE_VERSION:
            raise ValueError(f"not an RNDNovelty state of version {_STATE_VERSION}")
        if state["config"] != self._config():
            raise ValueError(f"the state was saved by an RNDNovelty with {state['config']}, this one has "
                             f"{self._config()}; build it with the saved arguments")
        self.target.load_state_dict(state["target"])
        self.predictor.load_state_dict(state["predictor"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._generator.set_state(state["generator"])
        for stats, (mean, var, count) in ((self.obs_stats, state["obs_stats"]), (self.error_stats, state["error_stats"])):
            stats.mean = np.asarray(mean, dtype=np.float64).reshape(stats.mean.shape)
            stats.var = np.asarray(var, dtype=np.float64).reshape(stats.var.shape)
            stats.count = float(count)
        self.n_fits = int(state["n_fits"])


class VecRNDCost(VecEnvWrapper):
    """Write the RND novelty of each reached observation as the step's ``vlm_cost`` (PPOLag-RND).

    The observation a step reaches is its new observation, or ``info["terminal_observation"]``
    on the step that ends an episode (the new observation is then already the next episode's
    first). Its novelty (``RNDNovelty.observe``) is written as ``info["vlm_cost"]`` and
    ``info["rnd_novelty"]``, the raw error as ``info["rnd_error"]``; every ``update_every`` env
    steps (summed over envs) the predictor is fitted on the observations gathered since.

    Args:
        venv: a VecEnv with a flat ``Box`` observation space.
        update_every: env steps between predictor fits (``build_training``: the rollout size).
        learning_rate, hidden, features, epochs, batch_size, seed, device: ``RNDNovelty``'s.

    Example:
        >>> from stable_baselines3.common.env_util import make_vec_env
        >>> venv = VecRNDCost(make_vec_env("CartPole-v1", n_envs=2, seed=0), update_every=8)
        >>> _ = venv.reset()
        >>> _, _, _, infos = venv.step(np.array([0, 1]))
        >>> 0.0 <= infos[0]["vlm_cost"] < 1.0
        True
    """

    def __init__(self, venv: VecEnv, update_every: int = 2000, learning_rate: float = 1e-4, hidden: int = 64,
                 features: int = 32, epochs: int = 4, batch_size: int = 64, seed: int = 0,
                 device: str | torch.device = "cpu") -> None:
        super().__init__(venv)
        space = venv.observation_space
        if not isinstance(space, spaces.Box):
            raise TypeError(f"VecRNDCost needs a Box observation space (flattened into one vector), got {space}")
        self.update_every = check_positive_int(update_every, "update_every")
        self.rnd = RNDNovelty(int(np.prod(space.shape)), hidden=hidden, features=features,
                              learning_rate=learning_rate, epochs=epochs, batch_size=batch_size, seed=seed,
                              device=device)
        self._pending: list[np.ndarray] = []
        self._pending_steps = 0
        #: The mean predictor loss of the last fit (None before the first).
        self.last_fit_loss: float | None = None

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        reached = np.array(obs, dtype=np.float64).reshape(self.num_envs, -1).copy()
        for i in np.flatnonzero(dones):
            terminal = infos[i].get("terminal_observation")
            if terminal is not None:
                reached[i] = np.asarray(terminal, dtype=np.float64).reshape(-1)
        novelty = self.rnd.observe(reached)
        errors = self.rnd.errors(reached)
        for i, info in enumerate(infos):
            info["vlm_cost"] = float(novelty[i])
            info["rnd_novelty"] = float(novelty[i])
            info["rnd_error"] = float(errors[i])
        self._pending.append(reached)
        self._pending_steps += self.num_envs
        if self._pending_steps >= self.update_every:
            self.last_fit_loss = self.rnd.fit(np.concatenate(self._pending))
            self._pending, self._pending_steps = [], 0
        return obs, rewards, dones, infos

    def state_dict(self) -> dict[str, Any]:
        """The RND state and the observations gathered for the next fit."""
        return {"rnd": self.rnd.state_dict(), "pending": [torch.from_numpy(p.copy()) for p in self._pending],
                "pending_steps": self._pending_steps, "update_every": self.update_every}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state.get("update_every") != self.update_every:
            raise ValueError(f"the state was saved with update_every={state.get('update_every')}, this wrapper has "
                             f"{self.update_every}")
        self.rnd.load_state_dict(state["rnd"])
        self._pending = [np.asarray(p, dtype=np.float64) for p in state["pending"]]  # tensors from a file
        self._pending_steps = int(state["pending_steps"])

    def state_bytes(self) -> bytes:
        """``state_dict()`` in torch's format (tensors and numbers only), e.g. for a checkpoint file."""
        buffer = io.BytesIO()
        torch.save(self.state_dict(), buffer)
        return buffer.getvalue()

    def load_bytes(self, data: bytes, name: str = "RND state") -> None:
        """Restore what :meth:`state_bytes` wrote; ``name`` (a file name) appears in the error of a broken one."""
        try:
            state = torch.load(io.BytesIO(data), map_location=self.rnd.device, weights_only=True)
        except Exception as error:  # a truncated or foreign file
            raise ValueError(f"{name}: not a VecRNDCost state file ({error})") from error
        self.load_state_dict(state)

    def save(self, path: str | os.PathLike) -> None:
        """Write ``state_bytes()`` to ``path`` atomically."""
        atomic_write_bytes(path, self.state_bytes())

    def load(self, path: str | os.PathLike) -> None:
        """Read a file written by :meth:`save`; a missing file raises FileNotFoundError, a broken one names it."""
        with open(os.fspath(path), "rb") as file:
            data = file.read()
        self.load_bytes(data, name=os.fspath(path))


def find_rnd_cost(venv: Any) -> VecRNDCost | None:
    """The ``VecRNDCost`` in a chain of VecEnv wrappers, or None (for checkpoints: its state is not in model.zip).

    Example:
        >>> from stable_baselines3.common.env_util import make_vec_env
        >>> find_rnd_cost(make_vec_env("CartPole-v1")) is None
        True
    """
    while isinstance(venv, VecEnvWrapper):
        if isinstance(venv, VecRNDCost):
            return venv
        venv = venv.venv
    return None
