"""VecVLMScore: VLMScore for a Stable-Baselines3 VecEnv, every env's fresh frame in one scorer call."""

from __future__ import annotations

from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from vlmsafe_wrappers.scoring.base import Scorer
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.wrappers.vlm_score import _RENDER_HINT, SCORE_KEYS, check_scorer_and_gate, score_frames


#: overlap: more unread landed steps than this means no OverlappedScoring callback reads them.
_MAX_UNREAD_LANDED = 4


@dataclass
class LandedStep:
    """One vector step whose scores have landed (``VecVLMScore(overlap=True)``).

    ``infos`` are the very dicts that step returned, now with their ``vlm_*`` keys (and
    ``vlm_bonus`` once ``VecVLMShaping`` shaped them); ``rewards`` are that step's rewards as the
    stack above the scorer gives them (shaped, float32); ``dones`` its done flags.
    """

    infos: list[dict[str, Any]]
    rewards: np.ndarray
    dones: np.ndarray


@dataclass
class _StepToScore:
    fresh: list[int]
    done: list[int]
    reset_infos: list[dict[str, Any]]
    infos: list[dict[str, Any]]
    rewards: np.ndarray
    dones: np.ndarray


def _base_vec_env(venv: VecEnv) -> VecEnv:
    """The innermost VecEnv, the one that fills ``reset_infos``.

    SB3's VecEnvWrappers (VecMonitor, VecNormalize, ...) do not forward ``reset_infos``: each has
    its own list that stays ``[{}, ...]``, so the reset frames must be read from the bottom.
    """
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


class VecVLMScore(VecEnvWrapper):
    """``VLMScore`` for an SB3 ``VecEnv``: all envs' fresh frames scored in ONE call in the main process.

    The envs inside the VecEnv are wrapped with ``RenderFrame`` (and not with ``VLMScore``): the
    frames travel in the infos from ``DummyVecEnv`` or ``SubprocVecEnv`` workers alike, and one
    model, in this process, scores them. The infos get the same keys as ``VLMScore`` writes
    (``vlm_reward``, ``vlm_cost``, ``vlm_margin``, ``vlm_kappa``, ``vlm_fresh``; scores held
    between frames) and keep their frames.

    Episode ends (SB3 auto-reset): when env i is done, ``infos[i]`` is the last step's info (its
    ``vlm_*`` are the ended episode's last scores: that step's frame, or the held ones) and the
    VecEnv has already reset env i, with the reset info in ``reset_infos[i]``. That reset info's
    frame is scored in the same call as the step's frames and becomes env i's held scores, so the
    next episode starts from its own reset frame and never from the ended episode. Those first
    scores are also written into this wrapper's ``reset_infos[i]`` (as ``reset()`` does for all
    envs). ``reset_infos`` is read from the innermost VecEnv, because SB3's VecEnvWrappers do not
    forward it; only entries of envs that are done on this step are read, since SubprocVecEnv
    repeats an env's last reset info on every step.

    Overlapped scoring (``overlap=True``): ``step_wait`` hands the step's frames to the scorer in
    a background thread and returns at once, so the envs compute step t+1 while the model scores
    step t (torch releases the GIL). The step's infos then lack the ``vlm_*`` keys; they are written
    into those same info dicts when the scores land (at the next step, or ``flush()``), and the
    step is queued for ``OverlappedScoring``, the callback that corrects what SB3 stored from it
    (rewards in the rollout buffer, the multiplier's VLM cost). Train with
    ``model.learn(..., callback=OverlappedScoring(callback))``; without it stepping stops with an
    error after a few steps. With a deterministic scorer the rollout buffer and the multiplier
    equal the synchronous stack's exactly.

    Args:
        venv: an SB3 VecEnv of envs wrapped with ``RenderFrame``.
        scorer: anything with ``score(frames) -> Scores``.
        gate: a ``ConfidenceGate`` for ``vlm_kappa``, or None for kappa = 1.
        overlap: score in the background while the envs step (see above).

    Example:
        >>> import gymnasium as gym
        >>> from stable_baselines3.common.vec_env import DummyVecEnv
        >>> from vlmsafe_wrappers import RenderFrame
        >>> from vlmsafe_wrappers.scoring import Scores
        >>> class Brightness:
        ...     def score(self, frames):
        ...         b = frames.mean(axis=(1, 2, 3)) / 255.0
        ...         return Scores(reward=b, cost=1 - b, margin=2 * b - 1)
        >>> make = lambda: RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=32, every=2)
        >>> venv = VecVLMScore(DummyVecEnv([make, make]), Brightness())
        >>> _ = venv.reset()
        >>> venv.reset_infos[0]["vlm_fresh"], venv.step([0, 0])[3][0]["vlm_fresh"]
        (True, False)
    """

    def __init__(self, venv: VecEnv, scorer: Scorer, gate: ConfidenceGate | None = None, overlap: bool = False) -> None:
        super().__init__(venv)
        check_scorer_and_gate(scorer, gate)
        if not isinstance(overlap, bool):
            raise TypeError(f"overlap must be True or False, got {overlap!r}")
        self.scorer = scorer
        self.gate = gate
        self.overlap = overlap
        n = self.num_envs
        #: the held scores, float64 arrays (num_envs,) under SCORE_KEYS.
        self.held_scores: dict[str, np.ndarray] = {key: np.full(n, np.nan) for key in SCORE_KEYS}
        #: which envs hold scores of their current episode.
        self.has_scores = np.zeros(n, dtype=bool)
        # overlap: the scoring of the last step, running in the background, and what it is for.
        self._executor: ThreadPoolExecutor | None = None
        self._pending: tuple[Future, _StepToScore] | None = None
        #: overlap: steps whose scores have landed, oldest first, until a reader takes them
        #: (``OverlappedScoring``, through ``take_landed``).
        self.landed: deque[LandedStep] = deque()
        #: overlap: called with each LandedStep as its scores land (VecVLMShaping shapes there).
        self.landing_hooks: list[Callable[[LandedStep], None]] = []

    def reset(self) -> VecEnvObs:
        self.flush()
        self.has_scores[:] = False
        obs = self.venv.reset()
        reset_infos = self._read_reset_infos(range(self.num_envs), "reset()")
        scored = score_frames(self.scorer, self.gate, [info["frame"] for info in reset_infos],
                              [info.get("frame_size") for info in reset_infos])
        for key in SCORE_KEYS:
            self.held_scores[key][:] = scored[key]
        self.has_scores[:] = True
        self.reset_infos = [self._with_scores(info, i, fresh=True) for i, info in enumerate(reset_infos)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        # Checked before the envs move: after a failed step there would be no scores to hold.
        if not self.has_scores.all():
            raise RuntimeError("VecVLMScore.step was called before VecVLMScore.reset; reset the VecEnv first")
        if self.overlap and len(self.landed) > _MAX_UNREAD_LANDED:
            raise RuntimeError(
                f"VecVLMScore(overlap=True): the scores of {len(self.landed)} steps landed and nobody read them, so "
                f"the rewards SB3 stored were never corrected; pass the learn() callback through "
                f"vlmsafe_wrappers.sb3.OverlappedScoring(callback), or use overlap=False"
            )
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        n = self.num_envs
        fresh = [i for i in range(n) if "frame" in infos[i]]
        done = [i for i in range(n) if dones[i]]
        reset_infos = self._read_reset_infos(done, "an auto-reset after an episode end")
        batch = [infos[i]["frame"] for i in fresh] + [info["frame"] for info in reset_infos]
        sizes = [infos[i].get("frame_size") for i in fresh] + [info.get("frame_size") for info in reset_infos]
        step = _StepToScore(fresh, done, reset_infos, infos, np.array(rewards, dtype=np.float32), np.array(dones))
        if not self.overlap:
            self._land(step, score_frames(self.scorer, self.gate, batch, sizes) if batch else None)
            return obs, rewards, dones, infos
        # The envs' next step runs while the model scores this one (torch releases the GIL).
        self.flush()
        if self._executor is None:
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="VecVLMScore")
        future = self._executor.submit(score_frames, self.scorer, self.gate, batch, sizes) if batch else None
        self._pending = (future, step)
        return obs, rewards, dones, infos

    def flush(self) -> None:
        """overlap: wait for the scores in flight and land them on their step's infos (no-op otherwise).

        Example:
            >>> venv.flush()  # doctest: +SKIP
        """
        if self._pending is None:
            return
        future, step = self._pending
        self._pending = None
        self._land(step, None if future is None else future.result())

    def take_landed(self) -> list["LandedStep"]:
        """overlap: the landed steps not read yet, oldest first (and forget them).

        Example:
            >>> venv.take_landed()  # doctest: +SKIP
            []
        """
        out = list(self.landed)
        self.landed.clear()
        return out

    def close(self) -> None:
        try:
            self._pending = None
            if self._executor is not None:
                self._executor.shutdown(wait=True)
                self._executor = None
        finally:
            super().close()

    def _land(self, step: "_StepToScore", scored: dict[str, np.ndarray] | None) -> None:
        """Write a step's scores (held ones where it had no frame) into its infos and reset infos."""
        fresh, done, infos = step.fresh, step.done, step.infos
        if scored is not None:
            for key in SCORE_KEYS:
                self.held_scores[key][fresh] = scored[key][: len(fresh)]
        fresh_set = set(fresh)
        for i in range(self.num_envs):
            # The ended episode's last scores go in its last info, before the reset ones replace them.
            self._with_scores(infos[i], i, fresh=i in fresh_set, in_place=True)
        if done:
            for key in SCORE_KEYS:
                self.held_scores[key][done] = scored[key][len(fresh) :]
            reset_infos_out = list(self.reset_infos)
            for i, info in zip(done, step.reset_infos):
                reset_infos_out[i] = self._with_scores(info, i, fresh=True)
            self.reset_infos = reset_infos_out
        if self.overlap:
            landed = LandedStep(infos=infos, rewards=step.rewards, dones=step.dones)
            for hook in self.landing_hooks:
                hook(landed)
            self.landed.append(landed)

    def _read_reset_infos(self, indices, when: str) -> list[dict[str, Any]]:
        base = _base_vec_env(self.venv)
        stored = getattr(base, "reset_infos", None)
        if stored is None:
            raise AttributeError(
                f"{type(base).__name__} has no reset_infos, which VecVLMScore reads the reset frames from "
                f"(SB3 >= 2.0 DummyVecEnv and SubprocVecEnv store them); use one of those"
            )
        out = []
        for i in indices:
            info = stored[i]
            if "frame" not in info:
                raise KeyError(
                    f"VecVLMScore found no 'frame' in reset_infos[{i}] of {type(base).__name__} at {when}; "
                    f"{_RENDER_HINT} (each env factory must return RenderFrame(...))"
                )
            out.append(info)
        return out

    def _with_scores(self, info: dict[str, Any], i: int, fresh: bool, in_place: bool = False) -> dict[str, Any]:
        if "vlm_reward" in info:
            raise ValueError(
                f"info of env {i} already has 'vlm_reward' before VecVLMScore wrote it: the envs are wrapped with "
                f"VLMScore too (each frame would be scored twice); keep only VecVLMScore"
            )
        # reset_infos belong to the inner VecEnv: write into a copy (the frame is shared, not copied).
        out = info if in_place else dict(info)
        for key in SCORE_KEYS:
            out[key] = float(self.held_scores[key][i])
        out["vlm_fresh"] = fresh
        return out
