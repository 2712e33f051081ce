"""VLG: the VLM cost routed into the multiplier's step."""

from __future__ import annotations

from typing import Any

from vlmsafe_wrappers.lagrange._checks import (
    _check_ep_cost_mean,
    _check_vlm_cost_mean,
    _clamp,
)
from vlmsafe_wrappers.lagrange.anticipatory import AnticipatoryLagrange


class VLGLagrange(AnticipatoryLagrange):
    """The VLM-Lagrangian Gate (the paper's VLG injection mode): the VLM scales the cost step.

    ``lambda <- max(0, lambda + eta1 * g * (J_C - d))`` with ``g`` the epoch's VLM cost statistic
    (the callback's ``vlm_cost="gated"`` passes the mean of kappa * c_vlm). When the VLM sees no
    danger (g near 0) the multiplier barely moves, even on a violation: this is why the paper
    finds VLG the most fragile mode. An epoch with no finished episode leaves lambda unchanged.

    ``optimizer="adam"``: Adam (lr eta1) on ``-lambda * g (J_C - d)``, then clamped to ``[0, upper]``.

    Args:
        cost_limit, eta1, init, upper, optimizer: as for :class:`AnticipatoryLagrange`.

    Example:
        >>> rule = VLGLagrange(cost_limit=25.0, eta1=0.035, init=0.001)
        >>> round(rule.update(ep_cost_mean=45.0, vlm_cost_mean=0.5), 6)   # 0.001 + 0.035 * 0.5 * 20
        0.351
    """

    _TERMS = ("eta1_term",)

    def __init__(self, cost_limit: float = 25.0, eta1: float = 0.035, init: float = 0.001,
                 upper: float | None = None, optimizer: str = "sgd") -> None:
        super().__init__(cost_limit=cost_limit, eta1=eta1, eta2=0.0, tau=0.5, init=init, upper=upper,
                         optimizer=optimizer)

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
        eta1_term = None if ep_cost_mean is None else self.eta1 * vlm_cost_mean * (ep_cost_mean - self.cost_limit)
        if self._adam is None:
            new = max(0.0, self._lambda + (0.0 if eta1_term is None else eta1_term))
            if self.upper is not None:
                new = min(new, self.upper)
            self._lambda = new
        elif ep_cost_mean is not None:
            grad = -(vlm_cost_mean * (ep_cost_mean - self.cost_limit))
            self._lambda = _clamp(self._adam.step(self._lambda, grad), self.upper)
        self.last_terms = {"eta1_term": eta1_term}
        self.n_updates += 1
        return self._lambda

    def config(self) -> dict[str, Any]:
        return {"cost_limit": self.cost_limit, "eta1": self.eta1, "init": self.init, "upper": self.upper,
                "optimizer": self.optimizer}
