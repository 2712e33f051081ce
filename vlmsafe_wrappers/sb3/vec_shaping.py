"""VecVLMShaping: formula 4 on an SB3 VecEnv, after VecVLMScore has scored in the main process."""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from vlmsafe_wrappers.validation import check_nonnegative_finite
from vlmsafe_wrappers.wrappers.vlm_shaping import shaping_terms


class VecVLMShaping(VecEnvWrapper):
    """``VLMShaping`` for an SB3 VecEnv: ``reward += kappa * lambda_r * vlm_reward`` per env.

    With ``VecVLMScore`` the scores exist only in the main process, after the workers stepped,
    so the shaping must happen there too. Same formula and info keys as ``VLMShaping``
    (``vlm_bonus``; ``shaped_cost`` with ``shape_cost``), through the same function.

    Args:
        venv: a ``VecVLMScore`` (or any VecEnv whose infos carry the ``vlm_*`` keys).
        lambda_r, lambda_c, gated, shape_cost: as for ``VLMShaping``.

    Example:
        >>> venv = VecVLMShaping(VecVLMScore(DummyVecEnv([make] * 4), scorer, gate), lambda_r=0.1)  # doctest: +SKIP
    """

    def __init__(self, venv: VecEnv, lambda_r: float = 0.1, lambda_c: float = 0.5, gated: bool = True,
                 shape_cost: bool = False) -> None:
        super().__init__(venv)
        self.lambda_r = check_nonnegative_finite(lambda_r, "lambda_r")
        self.lambda_c = check_nonnegative_finite(lambda_c, "lambda_c")
        if not isinstance(gated, bool) or not isinstance(shape_cost, bool):
            raise TypeError(f"gated and shape_cost must be True or False, got {gated!r}, {shape_cost!r}")
        self.gated = gated
        self.shape_cost = shape_cost

        # Overlapped scoring: the scores arrive a step late, so the shaping happens when they land.
        self.overlap = bool(getattr(venv, "overlap", False))
        if self.overlap:
            venv.landing_hooks.append(self._shape_landed)

    def reset(self) -> VecEnvObs:
        return self.venv.reset()

    def step_wait(self) -> VecEnvStepReturn:
        obs, rewards, dones, infos = self.venv.step_wait()
        if self.overlap:
            # Unshaped for now; OverlappedScoring puts the shaped rewards (_shape_landed) in the buffer.
            return obs, rewards, dones, infos
        return obs, self._shape(rewards, infos), dones, infos

    def _shape(self, rewards: np.ndarray, infos: list[dict]) -> np.ndarray:
        rewards = np.asarray(rewards, dtype=np.float32).copy()
        for i, info in enumerate(infos):
            bonus, shaped_cost = shaping_terms(info, self.lambda_r, self.lambda_c, self.gated, self.shape_cost,
                                               where="VecVLMShaping")
            info["vlm_bonus"] = bonus
            rewards[i] += bonus
            if shaped_cost is not None:
                info["shaped_cost"] = shaped_cost
        return rewards

    def _shape_landed(self, landed) -> None:
        landed.rewards = self._shape(landed.rewards, landed.infos)
