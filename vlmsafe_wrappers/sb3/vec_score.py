"""VecVLMScore: VLMScore for a Stable-Baselines3 VecEnv, every env's fresh frame in one scorer call."""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from vlmsafe_wrappers.scoring.base import Scorer
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.wrappers.vlm_score import _RENDER_HINT, SCORE_KEYS, check_scorer_and_gate, score_frames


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

    Args:
        venv: an SB3 VecEnv of envs wrapped with ``RenderFrame``.
        scorer: anything with ``score(frames) -> Scores``.
        gate: a ``ConfidenceGate`` for ``vlm_kappa``, or None for kappa = 1.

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

    def __init__(self, venv: VecEnv, scorer: Scorer, gate: ConfidenceGate | None = None) -> None:
        super().__init__(venv)
        check_scorer_and_gate(scorer, gate)
        self.scorer = scorer
        self.gate = gate
        n = self.num_envs
        #: the held scores, float64 arrays (num_envs,) under SCORE_KEYS.
        self.held_scores: dict[str, np.ndarray] = {key: np.full(n, np.nan) for key in SCORE_KEYS}
        #: which envs hold scores of their current episode.
        self.has_scores = np.zeros(n, dtype=bool)

    def reset(self) -> VecEnvObs:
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
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        n = self.num_envs
        fresh = [i for i in range(n) if "frame" in infos[i]]
        done = [i for i in range(n) if dones[i]]
        reset_infos = self._read_reset_infos(done, "an auto-reset after an episode end")
        batch = [infos[i]["frame"] for i in fresh] + [info["frame"] for info in reset_infos]
        sizes = [infos[i].get("frame_size") for i in fresh] + [info.get("frame_size") for info in reset_infos]
        if batch:
            scored = score_frames(self.scorer, self.gate, batch, sizes)
            for key in SCORE_KEYS:
                self.held_scores[key][fresh] = scored[key][: len(fresh)]
        fresh_set = set(fresh)
        for i in range(n):
            # The ended episode's last scores go in its last info, before the reset ones replace them.
            self._with_scores(infos[i], i, fresh=i in fresh_set, in_place=True)
        if done:
            for key in SCORE_KEYS:
                self.held_scores[key][done] = scored[key][len(fresh) :]
            reset_infos_out = list(self.reset_infos)
            for i, info in zip(done, reset_infos):
                reset_infos_out[i] = self._with_scores(info, i, fresh=True)
            self.reset_infos = reset_infos_out
        return obs, rewards, dones, infos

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
