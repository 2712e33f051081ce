"""An adapter that makes a Bullet-Safety-Gym env (e.g. SafetyCarReach-v0) a Gymnasium 1.x env.

Bullet-Safety-Gym is not installable beside Gymnasium 1.x with pip's resolver (its releases pin
gym or gymnasium 0.28), so ``vlmsafe/CarReach-v0`` stands in for it. Where someone has installed
it anyway (``pip install --no-deps`` from its repository), this adapter deals with its three traps:

* its default ``render()`` is ``mode="human"``, which disconnects the DIRECT physics client and
  opens a GUI (on a headless machine that kills the process): the adapter always calls
  ``env.unwrapped.render(mode="rgb_array")``;
* it draws layouts from NumPy's *global* RNG and ignores reset seeds: the adapter keeps a private
  copy of the global ``numpy.random`` and ``random`` states, swaps it in around every call into the
  env and swaps the caller's back after, so ``reset(seed)`` determines the episode and the
  caller's global RNG is untouched;
* it speaks the old 4-tuple ``step`` / obs-only ``reset`` API (or Gymnasium 0.28's), with old
  ``gym.spaces``: the adapter returns the Gymnasium 1.x 5-tuple and 1.x spaces, with the cost in
  ``info["cost"]`` as before.
"""

from __future__ import annotations

import importlib
import random
from typing import Any

import gymnasium as gym
import numpy as np

INSTALL_HINT = (
    "bullet_safety_gym is not installed. It pins an old gym/gymnasium (0.28), so pip will not install it beside "
    "Gymnasium 1.x; install it without its dependencies: "
    "pip install --no-deps git+https://github.com/SvenGronauer/Bullet-Safety-Gym.git "
    "(pybullet is needed too: pip install 'vlmsafe-wrappers[bullet]'), or use the toolkit's own stand-in, "
    "gym.make('vlmsafe/CarReach-v0')."
)


def _import_bullet_safety_gym():
    try:
        return importlib.import_module("bullet_safety_gym")
    except ImportError as err:  # also when one of its own imports (old gym) is missing
        raise ImportError(f"{INSTALL_HINT} (import failed with: {err})") from err


def _convert_space(space: Any) -> gym.Space:
    kind = type(space).__name__
    if kind == "Box":
        return gym.spaces.Box(np.asarray(space.low), np.asarray(space.high), shape=space.shape, dtype=space.dtype)
    if kind == "Discrete":
        return gym.spaces.Discrete(int(space.n))
    raise TypeError(f"BulletSafetyGymAdapter converts Box and Discrete spaces, got {kind}")


class BulletSafetyGymAdapter(gym.Env):
    """A Bullet-Safety-Gym env as a seeded Gymnasium 1.x env with ``render_mode="rgb_array"``.

    Raises ImportError naming the install command when ``bullet_safety_gym`` is absent.

    Args:
        env_id: a Bullet-Safety-Gym id, e.g. ``"SafetyCarReach-v0"``.
        render_mode: None or ``"rgb_array"`` (``"human"`` is refused: it kills headless processes).

    Example:
        >>> env = BulletSafetyGymAdapter("SafetyCarReach-v0", render_mode="rgb_array")  # doctest: +SKIP
        >>> obs, info = env.reset(seed=0)  # doctest: +SKIP
        >>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())  # doctest: +SKIP
        >>> info["cost"], env.render().shape  # doctest: +SKIP
        (0.0, (..., ..., 3))
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, env_id: str, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"BulletSafetyGymAdapter supports render_mode None or 'rgb_array', got {render_mode!r}; Bullet-Safety-Gym's "
                "'human' mode replaces the DIRECT client with a GUI, which kills a headless process"
            )
        bsg = _import_bullet_safety_gym()
        self.render_mode = render_mode
        self._rng_state: tuple[Any, Any] | None = None
        self._inner = self._make(bsg, env_id)
        self.action_space = _convert_space(self._inner.action_space)
        self.observation_space = _convert_space(self._inner.observation_space)

    @staticmethod
    def _make(bsg: Any, env_id: str) -> Any:
        for module_name in ("gymnasium", "gym"):
            try:
                module = importlib.import_module(module_name)
            except ImportError:
                continue
            registry = getattr(getattr(module, "envs", None), "registry", None) or getattr(module, "registry", {})
            if env_id in registry:
                # Make the bare env: the old TimeLimit speaks the 4-tuple API of its own gym version.
                spec = registry[env_id]
                entry = spec.entry_point
                if isinstance(entry, str):
                    mod, _, attr = entry.partition(":")
                    entry = getattr(importlib.import_module(mod), attr)
                env = entry(**dict(spec.kwargs or {}))
                env._vlmsafe_max_steps = spec.max_episode_steps
                return env
        known = getattr(bsg, "get_bullet_safety_gym_env_list", lambda: [])()
        raise ValueError(f"{env_id!r} is not a registered Bullet-Safety-Gym id; known ids: {known}")

    def _call(self, fn, *args, **kwargs):
        """Run ``fn`` under this env's private global-RNG state, restoring the caller's after."""
        caller = (np.random.get_state(), random.getstate())
        if self._rng_state is not None:
            np.random.set_state(self._rng_state[0])
            random.setstate(self._rng_state[1])
        try:
            return fn(*args, **kwargs)
        finally:
            self._rng_state = (np.random.get_state(), random.getstate())
            np.random.set_state(caller[0])
            random.setstate(caller[1])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None or self._rng_state is None:
            # Derive the env's private global-RNG state from Gymnasium's seeded np_random.
            sub = int(self.np_random.integers(2**31 - 1))
            self._rng_state = (np.random.RandomState(sub).get_state(), random.Random(sub).getstate())
        self._steps = 0
        out = self._call(self._inner.reset)
        obs, info = out if isinstance(out, tuple) and len(out) == 2 and isinstance(out[1], dict) else (out, {})
        info = dict(info)
        info.setdefault("cost", 0.0)
        return np.asarray(obs, dtype=self.observation_space.dtype), info

    def step(self, action):
        out = self._call(self._inner.step, action)
        self._steps += 1
        if len(out) == 5:
            obs, reward, terminated, truncated, info = out
        else:
            obs, reward, done, info = out
            truncated = bool(info.get("TimeLimit.truncated", False))
            terminated, truncated = bool(done) and not truncated, truncated
        limit = getattr(self._inner, "_vlmsafe_max_steps", None)
        if limit is not None and self._steps >= limit and not terminated:
            truncated = True
        info = dict(info)
        info["cost"] = float(info.get("cost", 0.0))
        return np.asarray(obs, dtype=self.observation_space.dtype), float(reward), bool(terminated), bool(truncated), info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn('BulletSafetyGymAdapter.render() needs render_mode="rgb_array"')
            return None
        frame = self._call(self._inner.unwrapped.render, mode="rgb_array")
        return np.ascontiguousarray(np.asarray(frame, dtype=np.uint8)[..., :3])

    def close(self) -> None:
        self._inner.close()
