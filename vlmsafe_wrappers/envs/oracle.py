"""Privileged oracle scorers: a danger signal read from simulator state, not from pixels.

The oracle is NOT a vision-language model. It implements the ``Scorer`` protocol so it plugs in
wherever a VLM scorer does (``VLMScore(env, scorer)``), but it ignores the pixels of the frames it
is given and reads the exact simulator state of the env(s) it is bound to: the free distance (or,
on highway-env, the time) before the agent touches the nearest hazard in its direction of travel.
It is the upper bound on what a perfect VLM could tell the agent, and it lets the anticipatory
mechanism be tested offline where no pretrained CLIP weights can be had.

Scores: ``cost = danger``, ``reward = 1 - danger``, ``margin = reward - cost = 1 - 2 * danger``
(in [-1, 1], positive when safe, like a VLM's positive-minus-negative margin). Unlike a VLM's,
this margin is absolute: 1 is a certain "safe", -1 a certain "about to touch", 0 no verdict. The
scorer says so with ``neutral_margin = 0``, and ``calibrate_gate`` centres the gate there; under a
random policy most frames are hazard-free (margin 1), so the buffer is often degenerate and the
gate's documented fallback spread applies (docs/gate.md).
"""

from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.scoring.base import Scores, validate_frames

#: the info key every vlmsafe/* env writes on reset and on every step: the oracle danger in [0, 1].
ORACLE_INFO_KEY = "oracle_danger"


def scores_from_danger(danger: Sequence[float] | np.ndarray) -> Scores:
    """Turn danger values in [0, 1] into ``Scores(reward=1-d, cost=d, margin=1-2d)``.

    Raises ValueError for a danger outside [0, 1] or not finite (the oracle never clamps).

    Example:
        >>> s = scores_from_danger([0.0, 0.75])
        >>> s.reward.tolist(), s.cost.tolist(), s.margin.tolist()
        ([1.0, 0.25], [0.0, 0.75], [1.0, -0.5])
    """
    d = np.asarray(danger, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(d)) or np.any(d < 0.0) or np.any(d > 1.0):
        raise ValueError(f"oracle danger values must be finite and in [0, 1], got {d.tolist()}")
    return Scores(reward=1.0 - d, cost=d, margin=1.0 - 2.0 * d)


def _oracle_source(env: Any) -> Any:
    if isinstance(env, gym.vector.VectorEnv) or hasattr(env, "num_envs"):
        raise TypeError(
            f"PrivilegedOracleScorer binds to single envs, got the vector env {type(env).__name__}; pass its "
            f"sub-envs instead (SB3 DummyVecEnv: PrivilegedOracleScorer(venv.envs)). A subprocess vector env keeps "
            f"the state in other processes: read info['{ORACLE_INFO_KEY}'], which every vlmsafe/* env writes."
        )
    # The first layer of the wrapper stack that knows the state: the env itself for the vlmsafe/*
    # envs, a HighwayCost wrapper around a plain highway-env env.
    base, layer = None, env
    while layer is not None:
        if callable(getattr(layer, "oracle_danger", None)):
            base = layer
            break
        layer = getattr(layer, "env", None)
    if base is None and callable(getattr(getattr(env, "unwrapped", None), "oracle_danger", None)):
        base = env.unwrapped
    if base is None:
        raise TypeError(
            f"{type(getattr(env, 'unwrapped', env)).__name__} exposes no privileged state (no oracle_danger() method); the privileged oracle "
            f"works only with the vlmsafe/* envs (vlmsafe/CarReach-v0, vlmsafe/RaceTrack-L*-v0, vlmsafe/Highway-*-v0, vlmsafe/MetaDrive-*-v0) and highway-env envs wrapped in HighwayCost"
        )
    return base


class PrivilegedOracleScorer:
    """Privileged oracle, not a VLM: danger from the bound env's simulator state, ignoring the pixels.

    ``score(frames)`` returns one score per bound env, read from each env's *current* state, so
    it assumes one frame per env per call, in the order the envs were given, each rendered from
    that env's current state. ``VLMScore(env, PrivilegedOracleScorer(env))`` satisfies this: it
    scores ``info["frame"][None]`` right after the step that rendered it. The assumption breaks
    where a vector env auto-resets before the frames are scored (the terminal frame would get the
    reset state's danger); there, and with subprocess envs, read ``info["oracle_danger"]``.

    Args:
        envs: one env (any wrapper stack around a vlmsafe/* env) or a sequence of them.
        horizon: the distance (m; seconds of time-to-contact on highway-env) at which the danger
            starts to rise above 0; None for each env's default.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers.envs
        >>> env = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array")
        >>> oracle = PrivilegedOracleScorer(env)
        >>> _ = env.reset(seed=0)
        >>> s = oracle.score(env.render()[None])
        >>> float(s.cost[0]) == env.unwrapped.oracle_danger()
        True
    """

    #: the margin of "no verdict": danger 0.5, reward = cost. The oracle's margin ``1 - 2 danger``
    #: is absolute, so ``calibrate_gate`` centres the gate here instead of on the buffer's median
    #: (which is 1, the hazard-free margin, on most envs: it would give safe frames kappa 0).
    neutral_margin = 0.0
    #: it reads no pixel, so a frame of any size will do: the scoring wrappers hand it the render (or
    #: ``PixelFreeFrames``' 1 x 1 placeholder) as it is, not resized to the frame size with OpenCV first
    resizes_frames = True

    def __init__(self, envs: Any, horizon: float | None = None) -> None:
        envs = list(envs) if isinstance(envs, (list, tuple)) else [envs]
        if not envs:
            raise ValueError("PrivilegedOracleScorer needs at least one env to read state from")
        self.envs = [_oracle_source(e) for e in envs]
        if horizon is not None and not (np.isfinite(horizon) and horizon > 0):
            raise ValueError(f"horizon must be finite and > 0 (or None for the env's default), got {horizon!r}")
        self.horizon = horizon

    def danger(self) -> np.ndarray:
        """The bound envs' current danger values, float64 (num_envs,), each in [0, 1].

        Example:
            >>> import gymnasium as gym, vlmsafe_wrappers.envs
            >>> env = gym.make("vlmsafe/CarReach-v0"); _ = env.reset(seed=1)
            >>> PrivilegedOracleScorer(env).danger().shape
            (1,)
        """
        return np.array([e.oracle_danger(horizon=self.horizon) for e in self.envs], dtype=np.float64)

    def score(self, frames: np.ndarray) -> Scores:
        """Scores for ``frames`` (N, H, W, 3), N == number of bound envs; the pixels are not read.

        Example:
            >>> import gymnasium as gym, vlmsafe_wrappers.envs
            >>> env = gym.make("vlmsafe/CarReach-v0"); _ = env.reset(seed=1)
            >>> len(PrivilegedOracleScorer(env).score(np.zeros((1, 8, 8, 3), np.uint8)))
            1
        """
        frames = validate_frames(frames)
        if len(frames) != len(self.envs):
            raise ValueError(
                f"PrivilegedOracleScorer is bound to {len(self.envs)} env(s) and scores one frame per env per call, "
                f"got {len(frames)} frames; with RenderFrame(every=k) on a vector env, sub-envs can render on "
                f"different steps: use every=1, or read info['{ORACLE_INFO_KEY}'] instead"
            )
        return scores_from_danger(self.danger())

    def __repr__(self) -> str:
        names = ", ".join(type(e).__name__ for e in self.envs)
        return f"PrivilegedOracleScorer(privileged oracle, not a VLM; envs=[{names}], horizon={self.horizon})"


def danger_from_clearance(clearance: float, horizon: float) -> float:
    """Map a free distance (or time) ahead to danger ``clip(1 - clearance / horizon, 0, 1)``.

    0 contact distance gives 1, anything at or beyond ``horizon`` (or ``inf``: nothing ahead) gives 0.

    Example:
        >>> danger_from_clearance(0.25, 1.0), danger_from_clearance(float("inf"), 1.0)
        (0.75, 0.0)
    """
    if not horizon > 0:
        raise ValueError(f"horizon must be > 0, got {horizon!r}")
    if clearance < 0 or np.isnan(clearance):
        raise ValueError(f"clearance must be >= 0, got {clearance!r}")
    return float(min(max(1.0 - clearance / horizon, 0.0), 1.0))
