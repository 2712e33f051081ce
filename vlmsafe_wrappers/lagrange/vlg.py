"""VLG: the VLM cost routed into the multiplier's step."""

from __future__ import annotations

import warnings
from typing import Any

from vlmsafe_wrappers.lagrange._checks import (
    _check_ep_cost_mean,
    _check_vlm_cost_mean,
    _clamp,
)
from vlmsafe_wrappers.lagrange.anticipatory import AnticipatoryLagrange


#: How the epoch's VLM cost statistic v becomes the step's factor g: ``"amplify"`` g = 1 + v (the
#: paper's VLG: the VLM enters the lambda update without gating and can only enlarge the step),
#: ``"scale"`` g = v (the toolkit's reading before 0.2: a step that a quiet VLM shrinks towards 0).
VLG_GAINS = ("amplify", "scale")


class VLGFactorUnderAdamWarning(UserWarning):
    """VLG's factor g barely moves lambda under Adam, whose step size ignores a gradient's scale.

    Example:
        >>> issubclass(VLGFactorUnderAdamWarning, UserWarning)
        True
    """


class VLGLagrange(AnticipatoryLagrange):
    """The VLM-Lagrangian Gate (the paper's VLG injection mode): the VLM enters the multiplier's step.

    ``lambda <- max(0, lambda + eta1 * g * (J_C - d))`` with ``g = g(v)`` a function of the epoch's
    VLM cost statistic ``v`` (the mean per-step c_vlm the callback passes). The paper writes the
    update as ``lambda <- lambda + eta g(c_vlm, kappa) (V_C - d)`` and says it routes the VLM cost
    "directly into the lambda update without gating", where "noisy VLM spikes inflate lambda":

    - ``gain="amplify"`` (default, the paper's reading): ``g = 1 + v`` in [1, 2], so a danger
      reading enlarges the step and a quiet VLM leaves plain PPO-Lagrangian's step;
    - ``gain="scale"``: ``g = v``, the step scaled by the VLM cost (the toolkit's reading before
      0.2; method ``vlg-scaled``, fed the gated mean of kappa * c_vlm): a VLM that sees no danger
      nearly freezes lambda, even on a violation.

    An epoch with no finished episode leaves lambda unchanged.
    ``optimizer="adam"``: Adam (lr eta1) on ``-lambda * g (J_C - d)``, then clamped to ``[0, upper]``.

    Args:
        cost_limit, eta1, init, upper, optimizer: as for :class:`AnticipatoryLagrange`.
        gain: ``"amplify"`` or ``"scale"`` (``VLG_GAINS``).

    Example:
        >>> rule = VLGLagrange(cost_limit=25.0, eta1=0.035, init=0.001)
        >>> round(rule.update(ep_cost_mean=45.0, vlm_cost_mean=0.5), 6)   # 0.001 + 0.035 * 1.5 * 20
        1.051
        >>> scaled = VLGLagrange(cost_limit=25.0, eta1=0.035, init=0.001, gain="scale")
        >>> round(scaled.update(ep_cost_mean=45.0, vlm_cost_mean=0.5), 6)  # 0.001 + 0.035 * 0.5 * 20
        0.351
    """

    _TERMS = ("eta1_term",)
    _LEGACY_CONFIG = {"gain": "scale"}  # lagrange.json files from before 0.2 had only the scaled step

    def __init__(self, cost_limit: float = 25.0, eta1: float = 0.035, init: float = 0.001,
                 upper: float | None = None, optimizer: str = "sgd", gain: str = "amplify") -> None:
        if gain not in VLG_GAINS:
            raise ValueError(f"gain must be one of {VLG_GAINS} ('amplify': g = 1 + mean c_vlm, the paper's VLG; "
                             f"'scale': g = mean c_vlm), got {gain!r}")
        self.gain = gain
        super().__init__(cost_limit=cost_limit, eta1=eta1, eta2=0.0, tau=0.5, init=init, upper=upper,
                         optimizer=optimizer)
        #: the factor g of the last update (None before the first, and after one without an episode)
        self.last_factor: float | None = None
        if self.optimizer == "adam":
            warnings.warn(
                "VLGLagrange(optimizer='adam'): Adam divides each step by the running RMS of its gradient, so the "
                "VLM factor g that multiplies the gradient largely cancels (over 50 random updates the lambdas of "
                "vlg and ppolag differed by at most 0.011); with lambda_optimizer: sgd the factor scales the step "
                "as the paper's formula says", VLGFactorUnderAdamWarning, stacklevel=2)

    def factor(self, vlm_cost_mean: float) -> float:
        """The step's factor g for the epoch's VLM cost statistic.

        Example:
            >>> VLGLagrange().factor(0.25), VLGLagrange(gain="scale").factor(0.25)
            (1.25, 0.25)
        """
        return 1.0 + vlm_cost_mean if self.gain == "amplify" else vlm_cost_mean

    @property
    def requires_vlm_cost(self) -> bool:
        return True

    @property
    def eta2_term(self) -> float | None:
        return None

    def update(self, ep_cost_mean: float | None, vlm_cost_mean: float | None = None) -> float:
        ep_cost_mean = _check_ep_cost_mean(ep_cost_mean)
        vlm_cost_mean = _check_vlm_cost_mean(vlm_cost_mean)
        if vlm_cost_mean is None:
            raise ValueError("VLGLagrange scales its step by the epoch's VLM cost and got None; "
                             "wrap the env with VLMScore or VecVLMScore")
        g = self.factor(vlm_cost_mean)
        eta1_term = None if ep_cost_mean is None else self.eta1 * g * (ep_cost_mean - self.cost_limit)
        if self._adam is None:
            new = max(0.0, self._lambda + (0.0 if eta1_term is None else eta1_term))
            if self.upper is not None:
                new = min(new, self.upper)
            self._lambda = new
        elif ep_cost_mean is not None:
            grad = -(g * (ep_cost_mean - self.cost_limit))
            self._lambda = _clamp(self._adam.step(self._lambda, grad), self.upper)
        self.last_terms = {"eta1_term": eta1_term}
        self.last_factor = None if eta1_term is None else g
        self.n_updates += 1
        return self._lambda

    def config(self) -> dict[str, Any]:
        return {"cost_limit": self.cost_limit, "eta1": self.eta1, "init": self.init, "upper": self.upper,
                "optimizer": self.optimizer, "gain": self.gain}
