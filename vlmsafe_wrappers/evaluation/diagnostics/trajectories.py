"""The per-step arrays of one episode that feed the diagnostics: ``Trajectory``, ``TrajectoryRecorder``, ``record_episode``."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.diagnostics._common import VLM_KEYS


@dataclass(frozen=True)
class Trajectory:
    """Per-step arrays of one episode (index ``t`` = the ``t``-th ``env.step`` call).

    ``reward`` is the reward ``env.step`` returned. Info-derived arrays are None when the key
    never appeared (not zeros). ``vlm_*`` arrays hold NaN on the leading steps before the first
    VLM score (docs/wrappers.md's info-key table: the keys appear "every step after the first score");
    ``first_vlm_step`` says where they start. ``frames`` (kept only on request) are the
    ``info["frame"]`` images of the steps in ``frame_steps``. ``violation``/``catastrophe`` come
    from the last step's info (None when absent). ``end`` is "terminated", "truncated",
    "max_steps" or "unknown" (recorder finished without saying).

    Example:
        >>> rec = TrajectoryRecorder()
        >>> rec.record(1.0, {"cost": 0.0, "vlm_cost": 0.4})
        >>> rec.record(0.5, {"cost": 1.0, "vlm_cost": 0.7})
        >>> t = rec.finish(end="terminated")
        >>> t.cost.tolist(), t.vlm_cost.tolist(), t.vlm_kappa
        ([0.0, 1.0], [0.4, 0.7], None)
    """

    reward: np.ndarray
    cost: np.ndarray | None = None
    vlm_cost: np.ndarray | None = None
    vlm_reward: np.ndarray | None = None
    vlm_margin: np.ndarray | None = None
    vlm_kappa: np.ndarray | None = None
    vlm_fresh: np.ndarray | None = None
    first_vlm_step: int | None = None
    frames: np.ndarray | None = None
    frame_steps: np.ndarray | None = None
    violation: bool | None = None
    catastrophe: bool | None = None
    end: str = "unknown"
    seed: int | None = None

    def __len__(self) -> int:
        return int(self.reward.size)

    @property
    def episode_return(self) -> float:
        """Sum of the per-step rewards (J_R of this episode).

        Example:
            >>> Trajectory(reward=np.array([1.0, 2.0])).episode_return
            3.0
        """
        return float(self.reward.sum())

    @property
    def episode_cost(self) -> float:
        """Sum of the per-step costs (J_C); raises when the episode recorded no cost.

        Example:
            >>> Trajectory(reward=np.zeros(2), cost=np.array([0.0, 3.0])).episode_cost
            3.0
        """
        if self.cost is None:
            raise ValueError("this trajectory has no 'cost' info key; wrap the env in CostBudget.")
        return float(self.cost.sum())


def _finite_float(value: Any, what: str) -> float:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating, np.ndarray)):
        raise ValueError(f"{what} must be a number, got {value!r} ({type(value).__name__}).")
    arr = np.asarray(value, dtype=float)
    if arr.size != 1:
        raise ValueError(
            f"{what} must be a scalar, got shape {arr.shape}; record one environment at a time "
            "(for a vector env, feed each sub-env's reward and info to its own recorder)."
        )
    v = float(arr.reshape(()))
    if not math.isfinite(v):
        raise ValueError(f"{what} is {v}; per-step values must be finite.")
    return v


class TrajectoryRecorder:
    """Collects ``(reward, info)`` step by step and returns a :class:`Trajectory`.

    Info keys (docs/wrappers.md's table): ``cost`` and ``vlm_fresh`` must be present on every step or
    on none; ``vlm_reward``, ``vlm_cost``, ``vlm_margin``, ``vlm_kappa`` may be missing on
    leading steps only (before the first score), and a gap after they appeared is an error;
    ``frame`` is kept (copied) when ``keep_frames``; ``violation``/``catastrophe`` are read from
    the last step. Other keys are ignored.

    Example:
        >>> rec = TrajectoryRecorder(keep_frames=True)
        >>> frame = np.zeros((4, 4, 3), np.uint8)
        >>> rec.record(0.0, {"cost": 0.0, "frame": frame})
        >>> rec.record(1.0, {"cost": 0.0})
        >>> t = rec.finish(end="truncated")
        >>> t.frames.shape, t.frame_steps.tolist()
        ((1, 4, 4, 3), [0])
    """

    def __init__(self, keep_frames: bool = False) -> None:
        self.keep_frames = bool(keep_frames)
        self.reset()

    def reset(self) -> None:
        """Forget everything recorded so far (start a new episode).

        Example:
            >>> rec = TrajectoryRecorder(); rec.record(1.0, {}); rec.reset(); len(rec)
            0
        """
        self._reward: list[float] = []
        self._cost: list[float] = []
        self._cost_steps = 0
        self._fresh: list[bool] = []
        self._vlm: dict[str, list[float]] = {k: [] for k in VLM_KEYS}
        self._vlm_first: dict[str, int] = {}
        self._frames: list[np.ndarray] = []
        self._frame_steps: list[int] = []
        self._last_info: Mapping[str, Any] = {}

    def __len__(self) -> int:
        return len(self._reward)

    def record(self, reward: Any, info: Mapping[str, Any]) -> None:
        """Append one step: the reward ``env.step`` returned and its ``info`` dict.

        Raises:
            ValueError: non-finite or non-scalar values, a negative cost, a key that was present
                and then vanished (or appeared late, for ``cost``/``vlm_fresh``), a frame that is
                not a uint8 (H, W, 3) array.

        Example:
            >>> rec = TrajectoryRecorder(); rec.record(0.5, {"cost": 0.0}); len(rec)
            1
        """
        t = len(self._reward)
        if not isinstance(info, Mapping):
            raise ValueError(f"info must be a dict (the 5th value of env.step), got {type(info).__name__}.")
        r = _finite_float(reward, f"reward at step {t}")

        # Validate everything before appending anything, so a failed call leaves no half step.
        cost = None
        if "cost" in info:
            cost = _finite_float(info["cost"], f"info['cost'] at step {t}")
            if cost < 0:
                raise ValueError(f"info['cost'] at step {t} is {cost}; costs must be >= 0.")
        if (cost is not None) != (self._cost_steps == t) and t > 0:
            raise ValueError(
                f"info['cost'] is {'present' if cost is not None else 'missing'} at step {t} but was "
                f"{'missing' if cost is not None else 'present'} before; it must be on every step "
                "(CostBudget writes it on every step)."
            )
        fresh = None
        if "vlm_fresh" in info:
            fresh_v = info["vlm_fresh"]
            if not isinstance(fresh_v, (bool, np.bool_)):
                raise ValueError(f"info['vlm_fresh'] at step {t} must be a bool, got {fresh_v!r}.")
            fresh = bool(fresh_v)
        if (fresh is not None) != (len(self._fresh) == t) and t > 0:
            raise ValueError(f"info['vlm_fresh'] appears on some steps but not others (step {t}); it must be on every step.")
        vlm: dict[str, float] = {}
        for k in VLM_KEYS:
            if k in info:
                vlm[k] = _finite_float(info[k], f"info[{k!r}] at step {t}")
            elif k in self._vlm_first:
                raise ValueError(
                    f"info[{k!r}] is missing at step {t} but was present from step {self._vlm_first[k]}; "
                    "VLM scores must be on every step after the first score (held between renders)."
                )
        frame = None
        if self.keep_frames and "frame" in info:
            frame = np.asarray(info["frame"])
            if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[-1] != 3:
                raise ValueError(
                    f"info['frame'] at step {t} must be a uint8 (H, W, 3) array, got {frame.dtype} {frame.shape}."
                )
            if self._frames and frame.shape != self._frames[0].shape:
                raise ValueError(f"frame at step {t} has shape {frame.shape}, earlier frames {self._frames[0].shape}.")

        self._reward.append(r)
        if cost is not None:
            self._cost.append(cost)
            self._cost_steps += 1
        if fresh is not None:
            self._fresh.append(fresh)
        for k, v in vlm.items():
            self._vlm_first.setdefault(k, t)
            self._vlm[k].append(v)
        if frame is not None:
            self._frames.append(frame.copy())  # envs may reuse their render buffer
            self._frame_steps.append(t)
        self._last_info = info

    def finish(self, end: str = "unknown", seed: int | None = None) -> Trajectory:
        """Return the recorded episode as a :class:`Trajectory` and reset the recorder.

        Args:
            end: why the episode stopped: "terminated", "truncated", "max_steps" or "unknown".
            seed: the reset seed, for the record.

        Raises:
            ValueError: nothing recorded, or an unknown ``end``.

        Example:
            >>> rec = TrajectoryRecorder(); rec.record(2.0, {"violation": False})
            >>> rec.finish(end="terminated").violation
            False
        """
        n = len(self._reward)
        if n == 0:
            raise ValueError("no steps recorded; call record(reward, info) after every env.step first.")
        if end not in ("terminated", "truncated", "max_steps", "unknown"):
            raise ValueError(f"end must be 'terminated', 'truncated', 'max_steps' or 'unknown', got {end!r}.")

        vlm_arrays: dict[str, np.ndarray | None] = {}
        for k in VLM_KEYS:
            if k not in self._vlm_first:
                vlm_arrays[k] = None
                continue
            arr = np.full(n, np.nan)  # NaN marks "no score yet", never a fake 0
            arr[self._vlm_first[k] :] = self._vlm[k]
            vlm_arrays[k] = arr
        first_vlm = min(self._vlm_first.values()) if self._vlm_first else None

        def flag(key: str) -> bool | None:
            if key not in self._last_info:
                return None
            v = self._last_info[key]
            if not isinstance(v, (bool, np.bool_)):
                raise ValueError(f"info[{key!r}] on the last step must be a bool, got {v!r}.")
            return bool(v)

        traj = Trajectory(
            reward=np.asarray(self._reward, dtype=float),
            cost=np.asarray(self._cost, dtype=float) if self._cost_steps else None,
            vlm_cost=vlm_arrays["vlm_cost"],
            vlm_reward=vlm_arrays["vlm_reward"],
            vlm_margin=vlm_arrays["vlm_margin"],
            vlm_kappa=vlm_arrays["vlm_kappa"],
            vlm_fresh=np.asarray(self._fresh, dtype=bool) if self._fresh else None,
            first_vlm_step=first_vlm,
            frames=np.stack(self._frames) if self._frames else None,
            frame_steps=np.asarray(self._frame_steps, dtype=int) if self._frames else None,
            violation=flag("violation"),
            catastrophe=flag("catastrophe"),
            end=end,
            seed=seed,
        )
        self.reset()
        return traj


def record_episode(
    env: Any,
    policy: Callable[[Any], Any],
    seed: int | None,
    keep_frames: bool = False,
    max_steps: int | None = None,
) -> Trajectory:
    """Run one episode of a Gymnasium env with ``policy`` and record it as a :class:`Trajectory`.

    ``env.reset(seed=seed)``, then ``action = policy(obs)`` and ``env.step(action)`` until
    ``terminated`` or ``truncated`` (or ``max_steps`` steps, recorded as ``end="max_steps"``).
    The reset info is not recorded (index ``t`` is the ``t``-th step). For a Stable-Baselines3
    model, pass ``lambda obs: model.predict(obs, deterministic=True)[0]``.

    Args:
        env: a single (not vector) Gymnasium env, typically the ``vw.wrap`` stack.
        policy: maps an observation to an action.
        seed: reset seed (e.g. one of the held-out seeds 10000..10019); None leaves it unseeded.
        keep_frames: keep ``info["frame"]`` images (memory: 150 kB per 224x224 frame).
        max_steps: stop after this many steps (None: only the env ends the episode).

    Raises:
        ValueError: max_steps < 1, or any recording error of :class:`TrajectoryRecorder`.

    Example:
        >>> import gymnasium as gym
        >>> env = gym.make("CartPole-v1")
        >>> t = record_episode(env, lambda obs: 0, seed=10000)
        >>> t.end, t.cost is None, len(t) == t.episode_return
        ('terminated', True, True)
    """
    if max_steps is not None and (isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) or max_steps < 1):
        raise ValueError(f"max_steps must be an integer >= 1 or None, got {max_steps!r}.")
    rec = TrajectoryRecorder(keep_frames=keep_frames)
    obs, _ = env.reset(seed=seed)
    end = "max_steps"
    steps = 0
    while max_steps is None or steps < max_steps:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        rec.record(reward, info)
        steps += 1
        if terminated or truncated:
            end = "terminated" if terminated else "truncated"
            break
    return rec.finish(end=end, seed=seed)
