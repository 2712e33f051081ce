"""VectorVLMScore: VLMScore for Gymnasium vector envs, all sub-envs' frames in one scorer call."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv, VectorWrapper

from vlmsafe_wrappers.scoring.base import Scorer
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.wrappers.vlm_score import _RENDER_HINT, SCORE_KEYS, check_scorer_and_gate, score_frames
from vlmsafe_wrappers.worker_faults import close_async_vector_env, step_vector_env


def _sizes_of(infos: dict[str, Any], indices: np.ndarray) -> list[int | None]:
    """Each listed sub-env's ``info["frame_size"]`` (None where RenderFrame wrote none)."""
    sizes = infos.get("frame_size")
    if sizes is None:
        return [None] * len(indices)
    mask = infos.get("_frame_size", np.ones(len(sizes), dtype=bool))
    return [None if not mask[i] or sizes[i] is None else int(sizes[i]) for i in indices]


def _frames_in(infos: dict[str, Any], num_envs: int) -> np.ndarray:
    """The mask of sub-envs whose info in this (vector) info dict has a frame."""
    if "frame" not in infos:
        return np.zeros(num_envs, dtype=bool)
    return np.asarray(infos["_frame"], dtype=bool)


class VectorVLMScore(VectorWrapper):
    """``VLMScore`` for a Gymnasium ``VectorEnv``: every sub-env's fresh frame, scored in one batch.

    The sub-envs are wrapped with ``RenderFrame``; this wrapper reads their frames from the vector
    info (``infos["frame"]`` with its ``infos["_frame"]`` mask), scores all of them with ONE
    ``scorer.score`` call per ``step`` / ``reset`` in the calling process (so one model serves
    ``AsyncVectorEnv`` workers too), and writes float64 arrays ``vlm_reward``, ``vlm_cost``,
    ``vlm_margin``, ``vlm_kappa`` and a bool array ``vlm_fresh`` (each with its ``_key`` mask, all
    True on ``step``) into the infos. Between frames each sub-env holds its last scores. Frames
    stay in the infos.

    Autoreset (``env.metadata["autoreset_mode"]``, Gymnasium 1.x):

    * ``NEXT_STEP`` (the default): the step after a sub-env's episode ends is its reset step; its
      info is the reset info, so its entry there is the new episode's first scores, from the reset
      frame (``vlm_fresh`` True), and no score is carried over from the ended episode.
    * ``SAME_STEP``: on the ending step the top-level info is the reset info and the last step's
      info is in ``infos["final_info"]``. The ended episode's last scores (that step's frame, or the
      held ones) go into ``infos["final_info"]["vlm_*"]`` (masked by the ended sub-envs) and the
      top-level entry is the new episode's first scores, from the reset frame.
    * ``DISABLED``: sub-envs reset only through ``reset(options={"reset_mask": mask})``; those
      sub-envs' held scores are replaced by their reset frames' (the masks in the reset infos are
      ``mask``), the others keep theirs.

    Args:
        env: a Gymnasium vector env whose sub-envs are wrapped with ``RenderFrame``.
        scorer: anything with ``score(frames) -> Scores``.
        gate: a ``ConfidenceGate`` for ``vlm_kappa``, or None for kappa = 1.

    Example:
        >>> import gymnasium as gym
        >>> from vlmsafe_wrappers import RenderFrame
        >>> from vlmsafe_wrappers.scoring import Scores
        >>> class Brightness:
        ...     def score(self, frames):
        ...         b = frames.mean(axis=(1, 2, 3)) / 255.0
        ...         return Scores(reward=b, cost=1 - b, margin=2 * b - 1)
        >>> make = lambda: RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=32)
        >>> envs = VectorVLMScore(gym.vector.SyncVectorEnv([make, make]), Brightness())
        >>> _, infos = envs.reset(seed=0)
        >>> infos["vlm_reward"].shape, infos["vlm_fresh"].tolist()
        ((2,), [True, True])
    """

    def __init__(self, env: VectorEnv, scorer: Scorer, gate: ConfidenceGate | None = None) -> None:
        super().__init__(env)
        check_scorer_and_gate(scorer, gate)
        if "autoreset_mode" not in env.metadata:
            raise ValueError(
                "VectorVLMScore needs env.metadata['autoreset_mode'] (Gymnasium 1.x vector envs set it) to know "
                "which step's info holds a reset frame; set it to a gymnasium.vector.AutoresetMode"
            )
        mode = env.metadata["autoreset_mode"]
        self.autoreset_mode = mode if isinstance(mode, AutoresetMode) else AutoresetMode(mode)
        self.scorer = scorer
        self.gate = gate
        n = self.num_envs
        #: the held scores, float64 arrays (num_envs,) under SCORE_KEYS.
        self.held_scores: dict[str, np.ndarray] = {key: np.full(n, np.nan) for key in SCORE_KEYS}
        #: which sub-envs hold scores of their current episode.
        self.has_scores = np.zeros(n, dtype=bool)
        # NEXT_STEP: sub-envs whose next step() is a reset (the last one ended their episode).
        self._resets_next = np.zeros(n, dtype=bool)

    def close(self, **kwargs: Any) -> None:
        # Gymnasium's AsyncVectorEnv.close() hangs on a dead worker; this skips dead workers, with timeouts.
        if kwargs:
            self.env.close(**kwargs)
        else:
            close_async_vector_env(self.env)

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        # Read the mask before the call: SyncVectorEnv pops it out of options.
        reset_mask = None if options is None else options.get("reset_mask")
        obs, infos = self.env.reset(seed=seed, options=options)
        resetting = np.ones(self.num_envs, dtype=bool) if reset_mask is None else np.array(reset_mask, dtype=bool)
        self.has_scores[resetting] = False
        self._resets_next[resetting] = False
        with_frame = _frames_in(infos, self.num_envs)
        self._require_frames(resetting, with_frame, "reset")
        self._score_into_held(infos, resetting)
        self._write(infos, resetting, fresh=resetting.copy())
        return obs, infos

    def step(self, actions):
        # A dead AsyncVectorEnv worker: WorkerDiedError naming it, not a bare EOFError (vlmsafe_wrappers.worker_faults).
        obs, rewards, terminations, truncations, infos = step_vector_env(self.env, actions)
        n = self.num_envs
        ended = np.logical_or(terminations, truncations)
        with_frame = _frames_in(infos, n)

        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            resetting = self._resets_next
            self.has_scores[resetting] = False
            self._require_frames(resetting, with_frame, "its autoreset step (NEXT_STEP)")
            self._score_into_held(infos, with_frame)
            self._resets_next = ended.copy()
        elif self.autoreset_mode == AutoresetMode.SAME_STEP:
            final_info = infos.get("final_info", {})
            final_with_frame = _frames_in(final_info, n) & ended
            self._require_frames(ended, with_frame, "its autoreset (SAME_STEP)")
            # One call for both the ended episodes' last frames and every top-level frame (the reset
            # frames of the ended sub-envs, the step frames of the others).
            final_idx, top_idx = np.flatnonzero(final_with_frame), np.flatnonzero(with_frame)
            batch = [final_info["frame"][i] for i in final_idx] + [infos["frame"][i] for i in top_idx]
            sizes = _sizes_of(final_info, final_idx) + _sizes_of(infos, top_idx)
            scored = score_frames(self.scorer, self.gate, batch, sizes) if batch else None
            n_final = int(final_with_frame.sum())
            if ended.any():
                # The ended episodes' last scores: that step's frame, else the ones held so far.
                self._check_held(ended & ~final_with_frame)
                last = {key: self.held_scores[key].copy() for key in SCORE_KEYS}
                for key in SCORE_KEYS:
                    last[key][final_with_frame] = scored[key][:n_final]
                self._write_masked(final_info, last, ended, fresh=final_with_frame)
                infos["final_info"] = final_info
            if scored is not None:
                for key in SCORE_KEYS:
                    self.held_scores[key][with_frame] = scored[key][n_final:]
                self.has_scores[with_frame] = True
        elif self.autoreset_mode == AutoresetMode.DISABLED:
            self._score_into_held(infos, with_frame)
        else:
            raise ValueError(f"VectorVLMScore does not know autoreset mode {self.autoreset_mode!r}")

        self._check_held(np.ones(n, dtype=bool))
        self._write(infos, np.ones(n, dtype=bool), fresh=with_frame)
        return obs, rewards, terminations, truncations, infos

    def _score_into_held(self, infos: dict[str, Any], which: np.ndarray) -> None:
        """Score ``infos["frame"][which]`` in one call (none if no sub-env has a frame) and hold the result."""
        if not which.any():
            return
        indices = np.flatnonzero(which)
        scored = score_frames(self.scorer, self.gate, [infos["frame"][i] for i in indices], _sizes_of(infos, indices))
        for key in SCORE_KEYS:
            self.held_scores[key][which] = scored[key]
        self.has_scores[which] = True

    def _require_frames(self, needed: np.ndarray, with_frame: np.ndarray, when: str) -> None:
        missing = np.flatnonzero(needed & ~with_frame)
        if missing.size:
            raise KeyError(
                f"VectorVLMScore found no info['frame'] for sub-env(s) {missing.tolist()} at {when}; {_RENDER_HINT} "
                f"(each sub-env's factory must return RenderFrame(...))"
            )

    def _check_held(self, which: np.ndarray) -> None:
        missing = np.flatnonzero(which & ~self.has_scores)
        if missing.size:
            raise RuntimeError(
                f"sub-env(s) {missing.tolist()} have no scores for their current episode: step() came before "
                f"reset(), or before a reset(options={{'reset_mask': ...}}) of an ended sub-env (autoreset DISABLED)"
            )

    def _write(self, infos: dict[str, Any], mask: np.ndarray, fresh: np.ndarray) -> None:
        self._write_masked(infos, self.held_scores, mask, fresh)

    @staticmethod
    def _write_masked(infos: dict[str, Any], scores: dict[str, np.ndarray], mask: np.ndarray, fresh: np.ndarray) -> None:
        for key in SCORE_KEYS:
            if key in infos:
                raise ValueError(
                    f"the vector info already has {key!r} before VectorVLMScore wrote it: the sub-envs are wrapped "
                    f"with VLMScore, or VectorVLMScore is applied twice; score in one place only"
                )
            # Gymnasium's convention: entries of sub-envs outside the mask are zeros.
            infos[key] = np.where(mask, scores[key], 0.0)
            infos[f"_{key}"] = mask.copy()
        infos["vlm_fresh"] = fresh & mask
        infos["_vlm_fresh"] = mask.copy()
