"""The paper's anticipatory rule: ``lambda <- max(0, lambda + eta1 (J_C - d) + eta2 (mean_cvlm - tau))``."""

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


class AnticipatoryLagrange(LagrangeRule):
    """The anticipatory multiplier: ``lambda <- max(0, lambda + eta1 (J_C - d) + eta2 (mean_cvlm - tau))``.

    Once per epoch, with J_C the mean cost of the episodes finished in it and mean_cvlm the mean
    per-step VLM cost of its steps (gated variant: the mean of kappa * c_vlm). The VLM term
    raises lambda while the VLM sees danger above ``tau`` even before any episode has exceeded
    the budget, which is its point. With ``upper`` the result is also capped at ``upper``.

    - ``ep_cost_mean=None`` (no episode finished this epoch) skips the eta1 term; the eta2 term
      still acts.
    - ``eta2 = 0`` is exactly PPO-Lagrangian's update ``max(0, lambda + eta1 (J_C - d))``; then
      ``vlm_cost_mean`` may be None. With ``eta2 > 0`` a missing VLM cost is an error.

    ``last_terms`` (and the properties ``eta1_term``, ``eta2_term``) hold the last update's two
    terms ``eta1 (J_C - d)`` and ``eta2 (mean_cvlm - tau)`` (with ``"sgd"`` the increments);
    ``eta1_term`` is None when that update had no finished episode.

    ``optimizer="adam"`` is OmniSafe's ``Lagrange`` with the VLM term added to its loss: lambda is
    stepped by Adam (:class:`ScalarAdam`, lr = eta1) on

        loss = -lambda * ((J_C - d) + (eta2 / eta1) (mean_cvlm - tau)),

    i.e. with the gradient ``-g``, ``g = (eta1_term + eta2_term) / eta1``, and then clamped to
    ``[0, upper]``. Plain SGD with lr eta1 on this loss is the ``"sgd"`` formula, so the ratio of
    the two terms is the same under both optimizers; eta2 = 0 is exactly OmniSafe's PPOLag. Under
    Adam the step is ~eta1 in size whatever |g| is, so lambda moves far less on large violations.
    An epoch with no term at all (no finished episode and eta2 = 0) takes no Adam step (the
    moments and the step count stay). ``"adam"`` needs eta1 > 0 (it is the learning rate).

    Args:
        cost_limit: d, the per-episode cost budget; > 0.
        eta1: step size on the cost violation J_C - d (Adam's lr); >= 0 (> 0 with ``"adam"``).
        eta2: step size on the VLM danger mean_cvlm - tau; >= 0.
        tau: the VLM cost level that counts as danger; in [0, 1].
        init: lambda_0; >= 0.
        upper: optional cap on lambda; >= init.
        optimizer: ``"sgd"`` (the paper's formula) or ``"adam"`` (OmniSafe's).

    Example:
        >>> rule = AnticipatoryLagrange(cost_limit=25.0, eta1=0.035, eta2=0.01, tau=0.5, init=0.001)
        >>> rule.update(ep_cost_mean=None, vlm_cost_mean=0.9)     # no episode ended: 0.001 + 0.01 * 0.4
        0.005
        >>> rule.last_terms
        {'eta1_term': None, 'eta2_term': 0.004...}
    """

    _TERMS = ("eta1_term", "eta2_term")

    def __init__(
        self,
        cost_limit: float = 25.0,
        eta1: float = 0.035,
        eta2: float = 0.01,
        tau: float = 0.5,
        init: float = 0.001,
        upper: float | None = None,
        optimizer: str = "sgd",
    ) -> None:
        self.cost_limit = check_positive_finite(cost_limit, "cost_limit")
        self.eta1 = _check_nonnegative(eta1, "eta1")
        self.eta2 = _check_nonnegative(eta2, "eta2")
        self.tau = _check_unit_interval(tau, "tau")
        self.init = _check_nonnegative(init, "init")
        self.upper = _check_upper(upper, self.init)
        self.optimizer = _check_optimizer(optimizer)
        if self.optimizer == "adam" and self.eta1 == 0.0:
            raise ValueError(f"{type(self).__name__}(optimizer='adam') uses eta1 as Adam's learning rate, so eta1 "
                             f"must be > 0; got eta1=0.0")
        self._adam = ScalarAdam(self.eta1) if self.optimizer == "adam" else None
        self._lambda = self.init
        self.n_updates = 0
        self.last_terms = {name: None for name in self._TERMS}

    @property
    def value(self) -> float:
        """The current lambda."""
        return self._lambda

    @property
    def requires_vlm_cost(self) -> bool:
        return self.eta2 > 0.0

    @property
    def eta1_term(self) -> float | None:
        """``eta1 * (J_C - d)`` of the last update (None when no episode had finished)."""
        return self.last_terms["eta1_term"]

    @property
    def eta2_term(self) -> float | None:
        """``eta2 * (mean_cvlm - tau)`` of the last update (0.0 when eta2 = 0)."""
        return self.last_terms["eta2_term"]

    def update(self, ep_cost_mean: float | None, vlm_cost_mean: float | None = None) -> float:
        """One epoch's update; returns the new lambda.

        Example:
            >>> rule = AnticipatoryLagrange(cost_limit=25.0, eta2=0.0)   # PPO-Lagrangian
            >>> rule.update(15.0)                                        # max(0, 0.001 - 0.35)
            0.0
        """
        ep_cost_mean = _check_ep_cost_mean(ep_cost_mean)
        vlm_cost_mean = _check_vlm_cost_mean(vlm_cost_mean)
        if vlm_cost_mean is None and self.eta2 > 0.0:
            raise ValueError(
                f"AnticipatoryLagrange with eta2={self.eta2} needs the epoch's VLM cost (vlm_cost_mean, the mean "
                f"per-step info['vlm_cost']), got None; wrap the env with VLMScore or VecVLMScore, or pass eta2=0 "
                f"for plain PPO-Lagrangian"
            )
        eta1_term = None if ep_cost_mean is None else self.eta1 * (ep_cost_mean - self.cost_limit)
        # eta2 = 0 must be exactly PPO-Lagrangian, with or without a VLM cost at hand.
        eta2_term = 0.0 if self.eta2 == 0.0 else self.eta2 * (vlm_cost_mean - self.tau)
        if self._adam is None:
            new = max(0.0, self._lambda + (0.0 if eta1_term is None else eta1_term) + eta2_term)
            if self.upper is not None:
                new = min(new, self.upper)
            self._lambda = new
        elif eta1_term is not None or self.eta2 > 0.0:
            g = (0.0 if ep_cost_mean is None else ep_cost_mean - self.cost_limit)
            if self.eta2 > 0.0:
                g += (self.eta2 / self.eta1) * (vlm_cost_mean - self.tau)
            self._lambda = _clamp(self._adam.step(self._lambda, -g), self.upper)
        self.last_terms = {"eta1_term": eta1_term, "eta2_term": eta2_term}
        self.n_updates += 1
        return self._lambda

    def config(self) -> dict[str, Any]:
        return {"cost_limit": self.cost_limit, "eta1": self.eta1, "eta2": self.eta2, "tau": self.tau,
                "init": self.init, "upper": self.upper, "optimizer": self.optimizer}

    def _get_state(self) -> dict[str, Any]:
        state = {"lambda": self._lambda, "n_updates": self.n_updates, "last_terms": dict(self.last_terms)}
        if self._adam is not None:
            state["adam"] = self._adam.state_dict()
        return state

    def _set_state(self, state: dict[str, Any]) -> None:
        lam = _read_float(state, "lambda")
        if self.upper is not None and lam > self.upper:
            raise ValueError(f"state_dict['state']['lambda']={lam!r} is above upper={self.upper!r}")
        n_updates, terms = _read_count(state, "n_updates"), _read_terms(state, self._TERMS)
        adam = _read_adam(state, "adam", self._adam)
        self._lambda, self.n_updates, self.last_terms = lam, n_updates, terms
        if adam is not None:
            self._adam = adam
