"""VLMScore: score the rendered frame with a VLM and put reward, cost, margin and kappa in info."""

from __future__ import annotations

import math
import sys
from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.scoring.base import Scorer, Scores
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.scoring.frames import frames_for_scorer
from vlmsafe_wrappers.validation import UserFacingError

#: the info keys VLMScore (and its vector forms) write, besides ``vlm_fresh``.
SCORE_KEYS = ("vlm_reward", "vlm_cost", "vlm_margin", "vlm_kappa")

_RENDER_HINT = (
    "wrap the env with RenderFrame first (RenderFrame(gym.make(env_id, render_mode='rgb_array')), or "
    "vw.wrap(env, render=True)), so that every reset puts info['frame'] in the info"
)


def check_scorer_and_gate(scorer: Any, gate: Any) -> None:
    """Raise TypeError unless ``scorer`` has ``score(frames)`` and ``gate`` is None or has ``kappa``.

    Example:
        >>> check_scorer_and_gate(object(), None)
        Traceback (most recent call last):
        ...
        TypeError: scorer must have a score(frames) -> Scores method (the Scorer protocol), got object
    """
    if not callable(getattr(scorer, "score", None)):
        raise TypeError(
            f"scorer must have a score(frames) -> Scores method (the Scorer protocol), got {type(scorer).__name__}"
        )
    if gate is not None and not callable(getattr(gate, "kappa", None)):
        raise TypeError(f"gate must be a ConfidenceGate (or have kappa(margins)), or None; got {type(gate).__name__}")


def score_frames(
    scorer: Scorer,
    gate: ConfidenceGate | None,
    frames: list[np.ndarray],
    sizes: Sequence[int | None] | None = None,
) -> dict[str, np.ndarray]:
    """Score ``frames`` in ONE scorer call; return float64 arrays under the ``SCORE_KEYS``.

    ``sizes`` are the frames' ``info["frame_size"]`` (None: score them as they are); the batch the
    scorer gets is ``frames_for_scorer(scorer, frames, sizes)``. ``vlm_kappa`` is
    ``gate.kappa(margin)``, or 1.0 everywhere without a gate. The scorer's output is checked (a
    Scores of the right length, finite values, reward and cost in [0, 1]) so a broken backend
    fails here, naming it, rather than as a NaN or runaway reward many steps later.

    Example:
        >>> class Brightness:
        ...     def score(self, frames):
        ...         b = frames.mean(axis=(1, 2, 3)) / 255.0
        ...         return Scores(reward=b, cost=1 - b, margin=2 * b - 1)
        >>> out = score_frames(Brightness(), None, [np.full((4, 4, 3), 255, np.uint8)])
        >>> out["vlm_reward"].tolist(), out["vlm_kappa"].tolist()
        ([1.0], [1.0])
    """
    batch = frames_for_scorer(scorer, frames, [None] * len(frames) if sizes is None else sizes)
    scores = scorer.score(batch)
    name = type(scorer).__name__
    if not isinstance(scores, Scores):
        raise TypeError(f"{name}.score returned {type(scores).__name__}, expected vlmsafe_wrappers.scoring.Scores")
    if len(scores) != len(batch):
        raise ValueError(f"{name}.score returned {len(scores)} scores for a batch of {len(batch)} frames")
    # The common case in few operations (NaN fails every comparison); the messages come after.
    # One frame (one env per step) is checked on Python floats: numpy's per-call cost dominates there.
    if len(batch) == 1:
        reward, cost, margin = float(scores.reward[0]), float(scores.cost[0]), float(scores.margin[0])
        valid = 0.0 <= reward <= 1.0 and 0.0 <= cost <= 1.0 and -math.inf < margin < math.inf
    else:
        reward_and_cost = np.concatenate((scores.reward, scores.cost))
        valid = reward_and_cost.min() >= 0.0 and reward_and_cost.max() <= 1.0 and np.isfinite(scores.margin).all()
    if not valid:
        _raise_for_bad_scores(name, scores)
    kappa = np.ones(len(batch)) if gate is None else np.asarray(gate.kappa(scores.margin), dtype=np.float64)
    return {"vlm_reward": scores.reward, "vlm_cost": scores.cost, "vlm_margin": scores.margin, "vlm_kappa": kappa}


def _raise_for_bad_scores(name: str, scores: Scores) -> None:
    for field in ("reward", "cost", "margin"):
        values = getattr(scores, field)
        if not np.all(np.isfinite(values)):
            raise ValueError(f"{name}.score returned non-finite {field} values: {values.tolist()}")
    for field in ("reward", "cost"):
        values = getattr(scores, field)
        if np.any(values < 0.0) or np.any(values > 1.0):
            # Formula 4 and the multiplier assume [0, 1]; clamping would hide a broken backend.
            raise ValueError(
                f"{name}.score returned {field} values outside [0, 1]: {values.tolist()}; a scorer's reward and "
                f"cost must lie in [0, 1] (rescale them in the scorer, e.g. (cos + 1) / 2)"
            )


class ScorerOfEnv:
    """A scorer made from the env it scores: ``ScorerOfEnv(PrivilegedOracleScorer, horizon=2.0)(env)``.

    ``VLMScore(env, ScorerOfEnv(...))`` binds the scorer to ``env``; ``VLMScore`` records a scorer
    that reads the state of the env it wraps (the privileged oracle, the surrogate VLM) as one of
    these in ``env.spec``, so ``gym.make(env.spec)`` binds a new scorer to the new env.

    Example:
        >>> import vlmsafe_wrappers.envs
        >>> from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer
        >>> make = ScorerOfEnv(PrivilegedOracleScorer, horizon=2.0)
        >>> make(gym.make("vlmsafe/CarReach-v0")).horizon, make
        (2.0, ScorerOfEnv(PrivilegedOracleScorer, horizon=2.0))
    """

    def __init__(self, factory: Any, **kwargs: Any) -> None:
        if not callable(factory):
            raise TypeError(f"ScorerOfEnv needs a callable factory(env, **kwargs), got {factory!r}")
        self.factory, self.kwargs = factory, kwargs

    def __call__(self, env: gym.Env) -> Any:
        return self.factory(env, **self.kwargs)

    def __repr__(self) -> str:
        args = "".join(f", {k}={v!r}" for k, v in self.kwargs.items())
        return f"ScorerOfEnv({getattr(self.factory, '__qualname__', None) or repr(self.factory)}{args})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ScorerOfEnv) and (self.factory, self.kwargs) == (other.factory, other.kwargs)


class BoundScorerError(UserFacingError, TypeError):
    """``gym.make(env.spec)`` of a stack whose scorer reads the state of the env it was built with.

    A scorer bound to an env that ``VLMScore`` cannot bind again (not the privileged oracle nor
    the surrogate VLM) would, deep-copied into the new stack, score a stale copy of the old env.
    ``VLMScore`` records this error in ``env.spec`` in its place, and raises it when the spec is made.
    """

    def __deepcopy__(self, memo: dict) -> "BoundScorerError":
        return self


def _layers(env: Any) -> list[Any]:
    out, layer = [], env
    while layer is not None and all(layer is not seen for seen in out):
        out.append(layer)
        layer = getattr(layer, "env", None)
    unwrapped = getattr(env, "unwrapped", None)
    if unwrapped is not None and all(unwrapped is not seen for seen in out):
        out.append(unwrapped)
    return out


def _refers_to(obj: Any, layers: list[Any]) -> bool:
    """Whether ``obj``'s attributes (or the items of a list or tuple among them) are one of ``layers``."""
    values = list(vars(obj).values()) if hasattr(obj, "__dict__") else []
    for value in list(values):
        if isinstance(value, (list, tuple)):
            values.extend(value)
    return any(value is layer for value in values for layer in layers if isinstance(value, gym.Env))


def _recordable_scorer(scorer: Any, env: gym.Env) -> Any:
    """What ``env.spec`` records for ``scorer``: itself, or for one that reads ``env``'s state, how to bind one again."""
    oracle = getattr(sys.modules.get("vlmsafe_wrappers.envs.oracle"), "PrivilegedOracleScorer", None)
    surrogate = getattr(sys.modules.get("vlmsafe_wrappers.envs.surrogate"), "SurrogateVLMScorer", None)
    layers = _layers(env)
    bound = getattr(scorer, "envs", None)
    if oracle is not None and type(scorer) is oracle and _bound_to_this_env(bound, layers):
        return ScorerOfEnv(oracle, horizon=scorer.horizon)
    if surrogate is not None and type(scorer) is surrogate and _bound_to_this_env(scorer.oracle.envs, layers) \
            and scorer.oracle.horizon is None:
        return ScorerOfEnv(surrogate, model=scorer.model.to_dict())
    inner = getattr(scorer, "oracle", None)
    if _refers_to(scorer, layers) or (inner is not None and _refers_to(inner, layers)):
        return BoundScorerError(
            f"gym.make(env.spec) cannot rebuild this VLMScore: its scorer {type(scorer).__name__} reads the state of "
            f"the env it was built with, and a copy of it would score that old env, not the new one; build the stack "
            f"again with a scorer bound to the new env (or pass VLMScore a ScorerOfEnv(factory, ...), which binds one)")
    return scorer


def _bound_to_this_env(bound: Any, layers: list[Any]) -> bool:
    return isinstance(bound, list) and len(bound) == 1 and any(bound[0] is layer for layer in layers)


class VLMScore(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Score ``info["frame"]`` with a VLM and write the scores into ``info``, holding them between frames.

    Info keys written on reset and every step: ``vlm_reward``, ``vlm_cost``, ``vlm_margin``,
    ``vlm_kappa`` (floats; kappa is 1.0 without a gate) and ``vlm_fresh`` (bool). When the step's
    info has a frame (``RenderFrame`` renders at reset and every k-th step) the scores are that
    frame's and ``vlm_fresh`` is True; otherwise they are the last frame's and ``vlm_fresh`` is
    False. Reset forgets the held scores and scores the reset frame, so no score carries over
    from the previous episode; a reset info without a frame is an error. A scorer with per-episode
    state (``SurrogateVLMScorer``'s noise) gets ``scorer.start_episode(seed)`` at every reset, the
    seed being ``info["reset_seed"]`` where ``SeedSchedule`` chose it, else the one passed.

    Each step scores one frame; to serve many envs with one batched model call use
    ``VecVLMScore`` (Stable-Baselines3) or ``VectorVLMScore`` (Gymnasium vector envs) instead.

    Args:
        env: an env whose infos carry ``"frame"`` (wrapped with ``RenderFrame``).
        scorer: anything with ``score(frames) -> Scores`` (e.g. ``CLIPScorer``).
        gate: a ``ConfidenceGate`` for ``vlm_kappa``, or None for kappa = 1.

    Example:
        >>> import gymnasium as gym
        >>> from vlmsafe_wrappers import RenderFrame
        >>> class Brightness:
        ...     def score(self, frames):
        ...         b = frames.mean(axis=(1, 2, 3)) / 255.0
        ...         return Scores(reward=b, cost=1 - b, margin=2 * b - 1)
        >>> env = VLMScore(RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=32, every=2),
        ...                Brightness(), gate=ConfidenceGate(s=10.0))
        >>> _, info = env.reset(seed=0)
        >>> info["vlm_fresh"], [env.step(0)[4]["vlm_fresh"] for _ in range(2)]
        (True, [False, True])
    """

    def __init__(self, env: gym.Env, scorer: Scorer, gate: ConfidenceGate | None = None) -> None:
        if isinstance(scorer, BoundScorerError):
            raise scorer  # what env.spec recorded for a scorer that reads another env's state (see below)
        if isinstance(scorer, ScorerOfEnv):
            recorded, scorer = scorer, scorer(env)
        else:
            recorded = _recordable_scorer(scorer, env)
        # Recorded so env.spec can rebuild the stack (Gymnasium's check_env and gym.make(spec) do). A scorer
        # bound to this env (the privileged oracle) is recorded as how to bind one to the rebuilt env: the spec's
        # deep copy of it would read a stale copy of this env's state.
        gym.utils.RecordConstructorArgs.__init__(self, scorer=recorded, gate=gate)
        gym.Wrapper.__init__(self, env)
        check_scorer_and_gate(scorer, gate)
        self.scorer = scorer
        self.gate = gate
        #: the scores now held (floats under SCORE_KEYS); None before the first reset.
        self.held_scores: dict[str, float] | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        # Forget first: if the reset below fails, no stale episode's scores stay behind.
        self.held_scores = None
        obs, info = self.env.reset(seed=seed, options=options)
        if "frame" not in info:
            raise KeyError(f"VLMScore found no info['frame'] at reset; {_RENDER_HINT}")
        # A scorer with per-episode state (the surrogate VLM's noise stream) is told of the new episode and its seed.
        start_episode = getattr(self.scorer, "start_episode", None)
        if callable(start_episode):
            start_episode(info.get("reset_seed", seed))
        self._check_not_scored_twice(info)
        self.held_scores = self._score(info["frame"], info.get("frame_size"))
        info.update(self.held_scores)
        info["vlm_fresh"] = True
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._check_not_scored_twice(info)
        fresh = "frame" in info
        if fresh:
            self.held_scores = self._score(info["frame"], info.get("frame_size"))
        elif self.held_scores is None:
            raise RuntimeError("VLMScore.step was called before VLMScore.reset; reset the env first")
        info.update(self.held_scores)
        info["vlm_fresh"] = fresh
        return obs, reward, terminated, truncated, info

    def _score(self, frame: np.ndarray, size: int | None) -> dict[str, float]:
        if not isinstance(frame, np.ndarray):
            raise TypeError(f"info['frame'] must be a numpy uint8 (H, W, 3) array, got {type(frame).__name__}")
        scores = score_frames(self.scorer, self.gate, [frame], [size])
        return {key: float(values[0]) for key, values in scores.items()}

    @staticmethod
    def _check_not_scored_twice(info: dict) -> None:
        if "vlm_reward" in info:
            raise ValueError(
                "info already has 'vlm_reward' before VLMScore wrote it: the env is wrapped with VLMScore twice "
                "(each frame would be scored twice); keep one VLMScore"
            )
