"""VLMShaping: add the gated VLM reward to the env reward, and optionally shape the cost (formula 4)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from vlmsafe_wrappers.validation import check_nonnegative_finite


def shaping_terms(
    info: dict[str, Any], lambda_r: float, lambda_c: float, gated: bool, shape_cost: bool, where: str = "VLMShaping"
) -> tuple[float, float | None]:
    """Formula 4 on one step's info: ``(kappa lambda_r r_vlm, cost + kappa lambda_c c_vlm or None)``.

    Shared by ``VLMShaping`` and the vector form ``vlmsafe_wrappers.sb3.VecVLMShaping``, so both
    shape exactly alike.

    Example:
        >>> shaping_terms({"vlm_reward": 0.5, "vlm_kappa": 0.5, "vlm_cost": 0.2, "cost": 1.0}, 0.1, 0.5, True, True)
        (0.025, 1.05)
    """
    kappa = float(_need(info, "vlm_kappa", "VLMScore", where)) if gated else 1.0
    bonus = kappa * lambda_r * float(_need(info, "vlm_reward", "VLMScore", where))
    if not shape_cost:
        return bonus, None
    cost = float(_need(info, "cost", "CostBudget", where))
    return bonus, cost + kappa * lambda_c * float(_need(info, "vlm_cost", "VLMScore", where))


def _need(info: dict[str, Any], key: str, provider: str, where: str) -> Any:
    if key not in info:
        order = "CostBudget -> RenderFrame -> VLMScore -> VLMShaping"
        raise KeyError(
            f"{where} needs info[{key!r}], which {provider} writes, but the step's info has only "
            f"{sorted(info)}; wrap in the order {order}"
        )
    return info[key]


class VLMShaping(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """``reward += kappa * lambda_r * vlm_reward``; with ``shape_cost``, ``shaped_cost = cost + kappa * lambda_c * vlm_cost``.

    Reads the scores ``VLMScore`` writes (``vlm_reward``, ``vlm_kappa``, and ``vlm_cost`` with
    ``shape_cost``) and, with ``shape_cost``, the env cost ``CostBudget`` writes (``cost``). The
    added reward term goes in ``info["vlm_bonus"]``. The cost shaping is the paper's "Coupled"
    injection mode: it writes ``info["shaped_cost"]`` and leaves ``info["cost"]`` (the
    environment's own cost, which budgets and J_C are measured in) untouched.

    Args:
        env: an env wrapped with ``VLMScore`` (and ``CostBudget`` for ``shape_cost``).
        lambda_r: weight of the VLM reward, finite and >= 0 (paper: 0.1).
        lambda_c: weight of the VLM cost in ``shaped_cost``, finite and >= 0 (paper: 0.5).
        gated: multiply by ``vlm_kappa``; False uses kappa = 1 (the ungated ablation).
        shape_cost: write ``shaped_cost``.

    Example:
        >>> import gymnasium as gym
        >>> from vlmsafe_wrappers import RenderFrame
        >>> from vlmsafe_wrappers.scoring import Scores
        >>> from vlmsafe_wrappers.wrappers.vlm_score import VLMScore
        >>> class Constant:
        ...     def score(self, frames):
        ...         n = len(frames)
        ...         return Scores(reward=[0.5] * n, cost=[0.25] * n, margin=[0.0] * n)
        >>> env = VLMShaping(VLMScore(RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=32),
        ...                           Constant()), lambda_r=0.1)
        >>> _ = env.reset(seed=0)
        >>> _, reward, _, _, info = env.step(0)
        >>> reward, info["vlm_bonus"]
        (1.05, 0.05)
    """

    def __init__(
        self,
        env: gym.Env,
        lambda_r: float = 0.1,
        lambda_c: float = 0.5,
        gated: bool = True,
        shape_cost: bool = False,
    ) -> None:
        # Recorded so env.spec can rebuild the stack (Gymnasium's check_env and gym.make(spec) do).
        gym.utils.RecordConstructorArgs.__init__(
            self, lambda_r=lambda_r, lambda_c=lambda_c, gated=gated, shape_cost=shape_cost
        )
        gym.Wrapper.__init__(self, env)
        self.lambda_r = check_nonnegative_finite(lambda_r, "lambda_r")
        self.lambda_c = check_nonnegative_finite(lambda_c, "lambda_c")
        if not isinstance(gated, bool):
            raise TypeError(f"gated must be True or False, got {gated!r}")
        if not isinstance(shape_cost, bool):
            raise TypeError(f"shape_cost must be True or False, got {shape_cost!r}")
        self.gated = gated
        self.shape_cost = shape_cost

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        bonus, shaped_cost = shaping_terms(info, self.lambda_r, self.lambda_c, self.gated, self.shape_cost)
        info["vlm_bonus"] = bonus
        if shaped_cost is not None:
            info["shaped_cost"] = shaped_cost
        return obs, float(reward) + bonus, terminated, truncated, info
