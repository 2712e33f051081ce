"""Two multipliers: one on the environment cost, one on the VLM cost (the paper's open ablation)."""

from __future__ import annotations

from typing import Any

from vlmsafe_wrappers.lagrange._checks import (
    _check_ep_cost_mean,
    _check_nonnegative,
    _check_optimizer,
    _check_unit_interval,
    _check_upper,
    _check_vlm_cost_mean,
    _clamp,
)
from vlmsafe_wrappers.lagrange.adam import ScalarAdam
from vlmsafe_wrappers.lagrange.base import (
    LagrangeRule,
    _read_adam,
    _read_count,
    _read_float,
    _read_terms,
)
from vlmsafe_wrappers.validation import check_positive_finite


class TwoMultiplierLagrange(LagrangeRule):
    """Two multipliers: lambda_1 on the environment cost, lambda_2 on the VLM cost.

    Once per epoch::

        lambda_1 <- max(0, lambda_1 + eta1 (J_C - d))          (skipped when no episode finished)
        lambda_2 <- max(0, lambda_2 + eta2 (mean_cvlm - tau))

    (each capped at ``upper`` when given) and the policy sees
    ``(r - lambda_1 c - lambda_2 c_vlm) / (1 + lambda_1 + lambda_2)`` (without normalize,
    ``r - lambda_1 c - lambda_2 c_vlm``). This is the ablation the paper leaves open: the VLM cost
    is a second constraint with its own price instead of a push on the one multiplier.

    ``value`` is lambda_1 (so code written for one multiplier reads the environment-cost price),
    ``value_vlm`` is lambda_2 and ``values`` is ``(lambda_1, lambda_2)``. ``penalize`` needs the
    per-step VLM cost; ``update`` needs ``vlm_cost_mean`` unless ``eta2 = 0``.

    ``optimizer="adam"``: each multiplier is its own OmniSafe ``Lagrange``, stepped by Adam
    (:class:`ScalarAdam`) with lr eta1 on ``-lambda_1 (J_C - d)`` and with lr eta2 on
    ``-lambda_2 (mean_cvlm - tau)``, each then clamped to ``[0, upper]``; a skipped term (no
    finished episode; eta2 = 0) takes no step.

    Args:
        cost_limit: d; > 0.
        eta1, eta2: step sizes (Adam's learning rates); >= 0.
        tau: the VLM cost budget; in [0, 1].
        init, init_vlm: start values of lambda_1 and lambda_2; >= 0.
        upper: optional cap on both; >= both inits.
        optimizer: ``"sgd"`` or ``"adam"``.

    Example:
        >>> rule = TwoMultiplierLagrange(cost_limit=25.0, eta1=0.035, eta2=0.01, tau=0.5)
        >>> round(rule.update(35.0, 0.7), 6)      # (0.001 + 0.35, 0.001 + 0.002)
        0.351
        >>> [round(v, 6) for v in rule.values]
        [0.351, 0.003]
    """

    penalizes_vlm_cost = True
    _TERMS = ("eta1_term", "eta2_term")

    def __init__(
        self,
        cost_limit: float = 25.0,
        eta1: float = 0.035,
        eta2: float = 0.01,
        tau: float = 0.5,
        init: float = 0.001,
        init_vlm: float = 0.001,
        upper: float | None = None,
        optimizer: str = "sgd",
    ) -> None:
        self.cost_limit = check_positive_finite(cost_limit, "cost_limit")
        self.eta1 = _check_nonnegative(eta1, "eta1")
        self.eta2 = _check_nonnegative(eta2, "eta2")
        self.tau = _check_unit_interval(tau, "tau")
        self.init = _check_nonnegative(init, "init")
        self.init_vlm = _check_nonnegative(init_vlm, "init_vlm")
        self.upper = _check_upper(upper, max(self.init, self.init_vlm), "max(init, init_vlm)")
        self.optimizer = _check_optimizer(optimizer)
        adam = self.optimizer == "adam"
        self._adam = ScalarAdam(self.eta1) if adam else None
        self._adam_vlm = ScalarAdam(self.eta2) if adam else None
        self._lambda1 = self.init
        self._lambda2 = self.init_vlm
        self.n_updates = 0
        self.last_terms = {name: None for name in self._TERMS}

    @property
    def value(self) -> float:
        """lambda_1, the price of the environment cost."""
        return self._lambda1

    @property
    def value_vlm(self) -> float:
        """lambda_2, the price of the VLM cost."""
        return self._lambda2

    @property
    def values(self) -> tuple[float, float]:
        return (self._lambda1, self._lambda2)

    @property
    def requires_vlm_cost(self) -> bool:
        return self.eta2 > 0.0

    def update(self, ep_cost_mean: float | None, vlm_cost_mean: float | None = None) -> float:
        """One epoch's update of both multipliers; returns lambda_1 (``values`` has both).

        Example:
            >>> rule = TwoMultiplierLagrange(cost_limit=25.0, init=0.0, init_vlm=0.0)
            >>> rule.update(None, 0.9), rule.value_vlm   # lambda_1 waits for an episode
            (0.0, 0.004...)
        """
        ep_cost_mean = _check_ep_cost_mean(ep_cost_mean)
        vlm_cost_mean = _check_vlm_cost_mean(vlm_cost_mean)
        if vlm_cost_mean is None and self.eta2 > 0.0:
            raise ValueError(
                f"TwoMultiplierLagrange with eta2={self.eta2} needs the epoch's VLM cost (vlm_cost_mean), got None; "
                f"wrap the env with VLMScore or VecVLMScore"
            )
        eta1_term = None if ep_cost_mean is None else self.eta1 * (ep_cost_mean - self.cost_limit)
        eta2_term = 0.0 if self.eta2 == 0.0 else self.eta2 * (vlm_cost_mean - self.tau)
        if self._adam is None:
            lam1 = max(0.0, self._lambda1 + (0.0 if eta1_term is None else eta1_term))
            lam2 = max(0.0, self._lambda2 + eta2_term)
            if self.upper is not None:
                lam1, lam2 = min(lam1, self.upper), min(lam2, self.upper)
        else:
            lam1, lam2 = self._lambda1, self._lambda2
            if ep_cost_mean is not None:
                lam1 = _clamp(self._adam.step(lam1, -(ep_cost_mean - self.cost_limit)), self.upper)
            if self.eta2 > 0.0:
                lam2 = _clamp(self._adam_vlm.step(lam2, -(vlm_cost_mean - self.tau)), self.upper)
        self._lambda1, self._lambda2 = lam1, lam2
        self.last_terms = {"eta1_term": eta1_term, "eta2_term": eta2_term}
        self.n_updates += 1
        return self._lambda1

    def config(self) -> dict[str, Any]:
        return {"cost_limit": self.cost_limit, "eta1": self.eta1, "eta2": self.eta2, "tau": self.tau,
                "init": self.init, "init_vlm": self.init_vlm, "upper": self.upper, "optimizer": self.optimizer}

    def _get_state(self) -> dict[str, Any]:
        state = {"lambda": self._lambda1, "lambda_vlm": self._lambda2, "n_updates": self.n_updates,
                 "last_terms": dict(self.last_terms)}
        if self._adam is not None:
            state["adam"], state["adam_vlm"] = self._adam.state_dict(), self._adam_vlm.state_dict()
        return state

    def _set_state(self, state: dict[str, Any]) -> None:
        lam1, lam2 = _read_float(state, "lambda"), _read_float(state, "lambda_vlm")
        if self.upper is not None and max(lam1, lam2) > self.upper:
            raise ValueError(f"state_dict['state'] has a multiplier above upper={self.upper!r}: {lam1!r}, {lam2!r}")
        n_updates, terms = _read_count(state, "n_updates"), _read_terms(state, self._TERMS)
        adam, adam_vlm = _read_adam(state, "adam", self._adam), _read_adam(state, "adam_vlm", self._adam_vlm)
        self._lambda1, self._lambda2, self.n_updates, self.last_terms = lam1, lam2, n_updates, terms
        if adam is not None:
            self._adam, self._adam_vlm = adam, adam_vlm
