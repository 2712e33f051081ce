"""Lagrange-multiplier update rules for the cost constraint J_C <= d (pure Python + numpy).

Three rules behind one interface (:class:`LagrangeRule`):

- :class:`AnticipatoryLagrange`: the paper's rule (design.md, formula 5),
  ``lambda <- max(0, lambda + eta1 (J_C - d) + eta2 (mean_cvlm - tau))``; ``eta2 = 0`` is exactly
  PPO-Lagrangian's gradient-ascent update.
- :class:`PIDLagrange`: OmniSafe's PID Lagrangian (CPPOPID), the responsive baseline.
- :class:`TwoMultiplierLagrange`: one multiplier on the environment cost, one on the VLM cost
  (the paper's open ablation).

The anticipatory, VLG and two-multiplier rules take ``optimizer="sgd" | "adam"``: ``"sgd"`` is the
plain gradient step of the formulas below, ``"adam"`` is OmniSafe's ``Lagrange`` (lambda a parameter
stepped by Adam with lr = eta1 on the loss ``-lambda * g``, then clamped to ``[0, upper]``), written
out in :class:`ScalarAdam` without torch.

Each rule has ``.value`` (the multiplier the policy is penalized with), ``.update(ep_cost_mean,
vlm_cost_mean)`` once per epoch, ``penalize(reward, cost, vlm_cost)`` for the reward the policy
sees, and ``state_dict()`` / ``load_state_dict()`` as plain JSON-able dicts so a resumed run
continues exactly.

Example:
    >>> rule = AnticipatoryLagrange(cost_limit=25.0)
    >>> round(rule.update(ep_cost_mean=35.0, vlm_cost_mean=0.7), 6)   # 0.001 + 0.035*10 + 0.01*0.2
    0.353
    >>> float(rule.penalize(1.0, 1.0))                        # (1 - 0.353 * 1) / 1.353
    0.478196...
"""

from __future__ import annotations

import abc
import math
import numbers
from collections import deque
from typing import Any

import numpy as np

from vlmsafe_wrappers.validation import check_finite, check_positive_finite, check_positive_int

__all__ = [
    "STATE_VERSION",
    "ADAM_BETAS",
    "ADAM_EPS",
    "OPTIMIZERS",
    "AnticipatoryLagrange",
    "LagrangeRule",
    "ScalarAdam",
    "PIDLagrange",
    "TwoMultiplierLagrange",
    "VLGLagrange",
    "rule_from_state_dict",
]

#: Version of the ``state_dict()`` layout; ``load_state_dict`` refuses any other.
#: 2: rules record their ``optimizer`` (and Adam's moments); the callback keeps gated and ungated VLM sums.
STATE_VERSION = 2

#: The multiplier optimizers of the anticipatory, VLG and two-multiplier rules.
OPTIMIZERS = ("sgd", "adam")
#: torch.optim.Adam's defaults, which OmniSafe's ``Lagrange`` does not override.
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8


# ----------------------------------------------------------------------------- argument checks


def _check_nonnegative(value: Any, name: str) -> float:
    value = check_finite(value, name)
    if value < 0.0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return value


def _check_unit_interval(value: Any, name: str, *, closed_right: bool = True) -> float:
    value = check_finite(value, name)
    if value < 0.0 or (value > 1.0 if closed_right else value >= 1.0):
        interval = "[0, 1]" if closed_right else "[0, 1)"
        raise ValueError(f"{name} must lie in {interval}, got {value!r}")
    return value


def _check_bool(value: Any, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {value!r} ({type(value).__name__})")
    return bool(value)


def _check_upper(upper: Any, init: float, init_name: str = "init") -> float | None:
    if upper is None:
        return None
    upper = check_positive_finite(upper, "upper")
    if upper < init:
        raise ValueError(
            f"upper={upper!r} is below {init_name}={init!r}; the multiplier would start above its own cap. "
            f"Pass upper >= {init_name}, or upper=None for no cap."
        )
    return upper


def _check_ep_cost_mean(value: Any) -> float | None:
    if value is None:
        return None
    value = check_finite(value, "ep_cost_mean")
    if value < 0.0:
        raise ValueError(f"ep_cost_mean must be >= 0 (costs are >= 0), got {value!r}")
    return value


def _check_vlm_cost_mean(value: Any) -> float | None:
    if value is None:
        return None
    return check_finite(value, "vlm_cost_mean")


def _as_finite_array(value: Any, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number or an array of numbers, got {value!r}") from None
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return array


def _check_optimizer(optimizer: Any) -> str:
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {OPTIMIZERS} ('sgd': the plain gradient step of the paper's "
                         f"formula; 'adam': OmniSafe's Adam on -lambda * g), got {optimizer!r}")
    return optimizer


class ScalarAdam:
    """torch.optim.Adam on one scalar parameter, in float64 and without torch.

    OmniSafe's ``Lagrange`` makes lambda a ``torch.nn.Parameter`` and steps it with
    ``torch.optim.Adam(lr=lambda_lr)`` (betas 0.9, 0.999, eps 1e-8, no weight decay, no amsgrad);
    :meth:`step` is that update, operation for operation as torch writes it::

        t += 1
        m = m + (1 - beta1) * (grad - m)                 (torch: exp_avg.lerp_(grad, 1 - beta1))
        v = beta2 * v + (1 - beta2) * grad**2
        param - lr / (1 - beta1**t) * m / (sqrt(v) / sqrt(1 - beta2**t) + eps)

    The moments and the step count are the state (``state_dict`` / ``load_state_dict``), so a
    resumed run takes the same next step. OmniSafe's parameter is float32; this is float64.

    Example:
        >>> adam = ScalarAdam(lr=0.035)
        >>> round(adam.step(0.001, grad=-10.0), 9)   # the first step moves by lr * sign(-grad)
        0.036
        >>> adam.state_dict()["step"]
        1
    """

    def __init__(self, lr: float) -> None:
        self.lr = _check_nonnegative(lr, "lr")
        self.m = 0.0
        self.v = 0.0
        self.t = 0

    def step(self, param: float, grad: float) -> float:
        """One Adam step of ``param`` down the gradient ``grad``; returns the new value."""
        beta1, beta2 = ADAM_BETAS
        self.t += 1
        self.m = self.m + (1.0 - beta1) * (grad - self.m)
        self.v = beta2 * self.v + (1.0 - beta2) * grad * grad
        step_size = self.lr / (1.0 - beta1**self.t)
        denom = math.sqrt(self.v) / math.sqrt(1.0 - beta2**self.t) + ADAM_EPS
        return param - step_size * (self.m / denom)

    def state_dict(self) -> dict[str, Any]:
        return {"m": self.m, "v": self.v, "step": self.t}

    def load_state_dict(self, state: Any, where: str = "adam") -> None:
        """Restore :meth:`state_dict`; refuses missing, non-finite or impossible moments."""
        if not isinstance(state, dict) or set(state) != {"m", "v", "step"}:
            raise ValueError(f"state_dict['state'][{where!r}] must be a dict with keys m, v, step, got {state!r}")
        m = check_finite(state["m"], f"state_dict['state'][{where!r}]['m']")
        v = check_finite(state["v"], f"state_dict['state'][{where!r}]['v']")
        t = state["step"]
        if isinstance(t, bool) or not isinstance(t, numbers.Integral) or t < 0:
            raise ValueError(f"state_dict['state'][{where!r}]['step'] must be an integer >= 0, got {t!r}")
        if v < 0.0:
            raise ValueError(f"state_dict['state'][{where!r}]['v'] is a mean of squares and must be >= 0, got {v!r}")
        if t == 0 and (m != 0.0 or v != 0.0):
            raise ValueError(f"state_dict['state'][{where!r}] has moments {m!r}, {v!r} but step 0 (no step taken)")
        self.m, self.v, self.t = m, v, int(t)


def _clamp(value: float, upper: float | None) -> float:
    # OmniSafe: lagrangian_multiplier.data.clamp_(0.0, lagrangian_upper_bound)
    value = max(0.0, value)
    return value if upper is None else min(value, upper)


# ----------------------------------------------------------------------------- the interface


class LagrangeRule(abc.ABC):
    """What every multiplier rule offers: ``value``, ``update``, ``penalize`` and its state.

    Subclasses implement ``value``, ``update``, ``config`` and the two state hooks. The state
    dict is ``{"type": class name, "version": STATE_VERSION, "config": constructor args,
    "state": the evolving numbers}``, all plain JSON types.

    Example:
        >>> rule: LagrangeRule = PIDLagrange(cost_limit=25.0)
        >>> round(rule.update(30.0), 6)   # no VLM cost needed: .1*.25 + (.001 + .05) + .01*1.5
        0.091
        >>> isinstance(rule, LagrangeRule)
        True
    """

    #: Whether ``penalize`` needs the per-step VLM cost (only the two-multiplier rule does).
    penalizes_vlm_cost: bool = False

    cost_limit: float
    n_updates: int
    #: The named terms of the last update (for logging); ``None`` where a term was skipped.
    last_terms: dict[str, float | None]

    @property
    @abc.abstractmethod
    def value(self) -> float:
        """The multiplier the environment cost is penalized with."""

    @property
    def values(self) -> tuple[float, ...]:
        """All multipliers of the rule (one, except for :class:`TwoMultiplierLagrange`)."""
        return (self.value,)

    @property
    def requires_vlm_cost(self) -> bool:
        """Whether ``update`` needs ``vlm_cost_mean`` (for the callback's first-step check)."""
        return False

    @abc.abstractmethod
    def update(self, ep_cost_mean: float | None, vlm_cost_mean: float | None = None) -> float:
        """Update the multiplier from one epoch's mean episode cost and mean VLM cost; return it."""

    @abc.abstractmethod
    def config(self) -> dict[str, Any]:
        """The constructor arguments, as a JSON-able dict (``type(self)(**config())`` rebuilds it)."""

    @abc.abstractmethod
    def _get_state(self) -> dict[str, Any]: ...

    @abc.abstractmethod
    def _set_state(self, state: dict[str, Any]) -> None: ...

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly where this rule is, as plain JSON types.

        Example:
            >>> import json
            >>> rule = AnticipatoryLagrange()
            >>> _ = rule.update(30.0, 0.5)
            >>> round(json.loads(json.dumps(rule.state_dict()))["state"]["lambda"], 6)
            0.176
        """
        return {
            "type": type(self).__name__,
            "version": STATE_VERSION,
            "config": self.config(),
            "state": self._get_state(),
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore a ``state_dict()`` of a rule of the same type and configuration.

        Raises ``ValueError`` when the type, version or configuration differ (build the rule
        from the saved dict with :func:`rule_from_state_dict` to take its configuration), or when
        a state entry is missing or not a finite number.

        Example:
            >>> a = AnticipatoryLagrange(); _ = a.update(30.0, 0.5)
            >>> b = AnticipatoryLagrange(); b.load_state_dict(a.state_dict())
            >>> b.value == a.value
            True
        """
        if not isinstance(state_dict, dict):
            raise TypeError(f"state_dict must be a dict from state_dict(), got {type(state_dict).__name__}")
        missing = {"type", "version", "config", "state"} - set(state_dict)
        if missing:
            raise ValueError(
                f"state_dict lacks {sorted(missing)}; pass a dict made by {type(self).__name__}.state_dict()"
            )
        if state_dict["type"] != type(self).__name__:
            raise ValueError(
                f"state_dict is of a {state_dict['type']!r}, not of a {type(self).__name__!r}; build the rule with "
                f"vlmsafe_wrappers.lagrange.rule_from_state_dict(state_dict) to restore it as saved"
            )
        if state_dict["version"] != STATE_VERSION:
            raise ValueError(
                f"state_dict has version {state_dict['version']!r}; this vlmsafe_wrappers reads version {STATE_VERSION}"
            )
        saved, mine = state_dict["config"], self.config()
        if saved != mine:
            keys = sorted(set(saved) | set(mine))
            diffs = ", ".join(f"{k}: saved {saved.get(k)!r} vs this rule {mine.get(k)!r}"
                              for k in keys if saved.get(k) != mine.get(k))
            raise ValueError(
                f"state_dict was saved by a {type(self).__name__} with another configuration ({diffs}); construct "
                f"the rule with the saved arguments, or use rule_from_state_dict(state_dict)"
            )
        state = state_dict["state"]
        if not isinstance(state, dict):
            raise ValueError(f"state_dict['state'] must be a dict, got {type(state).__name__}")
        self._set_state(state)

    def penalize(
        self,
        reward: Any,
        cost: Any,
        vlm_cost: Any = None,
        normalize: bool = True,
    ) -> np.ndarray:
        """The reward the policy sees: ``(r - lambda * c) / (1 + lambda)``, or ``r - lambda * c``.

        Vectorized over numpy arrays (broadcasting as numpy does); returns float64. Rules with
        one multiplier penalize only the environment cost (the VLM cost acts through lambda's
        update), so they refuse a ``vlm_cost``; :class:`TwoMultiplierLagrange` requires it.

        Example:
            >>> rule = AnticipatoryLagrange(init=0.5)
            >>> rule.penalize([1.0, 1.0], [0.0, 1.0]).tolist()    # (1 - 0.5 c) / 1.5
            [0.666..., 0.333...]
            >>> rule.penalize([1.0, 1.0], [0.0, 1.0], normalize=False).tolist()
            [1.0, 0.5]
        """
        normalize = _check_bool(normalize, "normalize")
        r = _as_finite_array(reward, "reward")
        c = _as_finite_array(cost, "cost")
        if self.penalizes_vlm_cost:
            if vlm_cost is None:
                raise ValueError(
                    f"{type(self).__name__}.penalize needs vlm_cost (the per-step VLM cost its second multiplier "
                    f"penalizes); wrap the env with VLMScore or VecVLMScore and pass info['vlm_cost']"
                )
            cv = _as_finite_array(vlm_cost, "vlm_cost")
            lams = self.values
            penalized = r - lams[0] * c - lams[1] * cv
            return penalized / (1.0 + lams[0] + lams[1]) if normalize else penalized
        if vlm_cost is not None:
            raise ValueError(
                f"{type(self).__name__} penalizes only the environment cost (the VLM cost acts through the "
                f"multiplier's update); pass vlm_cost=None, or use TwoMultiplierLagrange to penalize the VLM cost"
            )
        lam = self.value
        penalized = r - lam * c
        return penalized / (1.0 + lam) if normalize else penalized

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.config().items())
        return f"{type(self).__name__}({args})"


def _read_float(state: dict[str, Any], key: str, *, nonnegative: bool = True) -> float:
    if key not in state:
        raise ValueError(f"state_dict['state'] lacks {key!r}")
    value = check_finite(state[key], f"state_dict['state'][{key!r}]")
    if nonnegative and value < 0.0:
        raise ValueError(f"state_dict['state'][{key!r}] must be >= 0, got {value!r}")
    return value


def _read_optional_float(state: dict[str, Any], key: str) -> float | None:
    if key not in state:
        raise ValueError(f"state_dict['state'] lacks {key!r}")
    return None if state[key] is None else check_finite(state[key], f"state_dict['state'][{key!r}]")


def _read_count(state: dict[str, Any], key: str) -> int:
    if key not in state:
        raise ValueError(f"state_dict['state'] lacks {key!r}")
    value = state[key]
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ValueError(f"state_dict['state'][{key!r}] must be an integer >= 0, got {value!r}")
    return int(value)


def _read_terms(state: dict[str, Any], names: tuple[str, ...]) -> dict[str, float | None]:
    terms = state.get("last_terms")
    if not isinstance(terms, dict) or set(terms) != set(names):
        raise ValueError(f"state_dict['state']['last_terms'] must be a dict with keys {list(names)}, got {terms!r}")
    return {name: _read_optional_float(terms, name) for name in names}


def _read_adam(state: dict[str, Any], key: str, current: ScalarAdam | None) -> ScalarAdam | None:
    """A checked copy of the saved Adam state for a rule with ``optimizer="adam"``; None for "sgd"."""
    if current is None:
        if key in state:
            raise ValueError(f"state_dict['state'] has {key!r} (Adam's moments) but this rule uses optimizer='sgd'")
        return None
    if key not in state:
        raise ValueError(f"state_dict['state'] lacks {key!r} (Adam's moments) for optimizer='adam'")
    adam = ScalarAdam(current.lr)
    adam.load_state_dict(state[key], key)
    return adam


# ----------------------------------------------------------------------------- the rules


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


class PIDLagrange(LagrangeRule):
    """OmniSafe's PID Lagrangian (CPPOPID; Stooke et al. 2020), update for update.

    Per epoch with J_C the mean cost of the episodes finished in it::

        delta  = J_C - d
        I      = max(0, I + ki * delta)                      (diff_norm: then clipped to [0, 1])
        P      = a_p * P + (1 - a_p) * delta
        D_cost = a_d * D_cost + (1 - a_d) * J_C
        D      = max(0, D_cost - D_cost_delayed)             (D_cost from d_delay updates earlier;
                                                              0 until that many updates happened)
        lambda = max(0, kp * P + I + kd * D)                 (diff_norm: then min(1, .))
        lambda = min(lambda, penalty_max)                    (only when neither sum_norm nor diff_norm)

    exactly as OmniSafe's ``PIDLagrangian.pid_update``: the delayed value is the oldest entry of a
    ``deque(maxlen=d_delay)`` that starts as ``[0.0]`` and gets ``D_cost`` appended after each
    update. As in OmniSafe, ``init`` is the integrator's start value and ``value`` is 0.0 until
    the first update. In OmniSafe ``sum_norm`` and ``diff_norm`` change only this clipping (its
    advantage mix is always ``(A_r - lambda A_c) / (1 + lambda)``, which :meth:`penalize` is);
    OmniSafe's CPPOPID config sets ``sum_norm=True``, which lifts the ``penalty_max`` cap; the
    default here (False) keeps the cap.

    An epoch where no episode finished (``ep_cost_mean=None``) is skipped: no state changes,
    the delay queue does not advance, and ``value`` stays. PID uses no VLM cost;
    ``vlm_cost_mean`` is accepted (and checked) so that it fits the common interface.

    Args:
        cost_limit: d; > 0.
        kp, ki, kd: the gains; >= 0.
        d_delay: how many updates back the derivative looks; integer >= 1.
        alpha_p, alpha_d: EMA factors of the proportional error and the derivative's cost; in [0, 1).
        penalty_max: cap on lambda (see above); > 0.
        init: the integrator's start value (OmniSafe's lagrangian_multiplier_init); >= 0.
        sum_norm, diff_norm: OmniSafe's normalization flags (clipping only, see above).

    Example:
        >>> pid = PIDLagrange(cost_limit=25.0)
        >>> pid.value
        0.0
        >>> round(pid.update(35.0), 6)   # I = .001 + .1, P = .5, D_cost = D = 1.75: .05 + .101 + .0175
        0.1685
        >>> round(pid.update(None), 6)   # no episode finished this epoch: unchanged
        0.1685
    """

    _TERMS = ("p_term", "i_term", "d_term")

    def __init__(
        self,
        cost_limit: float = 25.0,
        kp: float = 0.1,
        ki: float = 0.01,
        kd: float = 0.01,
        d_delay: int = 10,
        alpha_p: float = 0.95,
        alpha_d: float = 0.95,
        penalty_max: float = 100.0,
        init: float = 0.001,
        sum_norm: bool = False,
        diff_norm: bool = False,
    ) -> None:
        self.cost_limit = check_positive_finite(cost_limit, "cost_limit")
        self.kp = _check_nonnegative(kp, "kp")
        self.ki = _check_nonnegative(ki, "ki")
        self.kd = _check_nonnegative(kd, "kd")
        self.d_delay = check_positive_int(d_delay, "d_delay")
        self.alpha_p = _check_unit_interval(alpha_p, "alpha_p", closed_right=False)
        self.alpha_d = _check_unit_interval(alpha_d, "alpha_d", closed_right=False)
        self.penalty_max = check_positive_finite(penalty_max, "penalty_max")
        self.init = _check_nonnegative(init, "init")
        self.sum_norm = _check_bool(sum_norm, "sum_norm")
        self.diff_norm = _check_bool(diff_norm, "diff_norm")
        self.integral = self.init
        self.delta_p = 0.0
        self.cost_d = 0.0
        self.cost_ds: deque[float] = deque([0.0], maxlen=self.d_delay)
        self._lambda = 0.0
        self.n_updates = 0
        self.last_terms = {name: None for name in self._TERMS}

    @property
    def value(self) -> float:
        """The current lambda (0.0 before the first update, as in OmniSafe)."""
        return self._lambda

    def update(self, ep_cost_mean: float | None, vlm_cost_mean: float | None = None) -> float:
        """One epoch's PID update; returns the new lambda (unchanged when ``ep_cost_mean`` is None).

        Example:
            >>> pid = PIDLagrange(cost_limit=10.0, kp=0.0, kd=0.0, ki=0.5, init=0.0)
            >>> pid.update(12.0), pid.update(4.0)   # I = 1.0, then max(0, 1.0 - 3.0)
            (1.0, 0.0)
        """
        ep_cost_mean = _check_ep_cost_mean(ep_cost_mean)
        _check_vlm_cost_mean(vlm_cost_mean)
        if ep_cost_mean is None:
            return self._lambda
        delta = ep_cost_mean - self.cost_limit
        self.integral = max(0.0, self.integral + self.ki * delta)
        if self.diff_norm:
            self.integral = min(1.0, self.integral)
        self.delta_p = self.alpha_p * self.delta_p + (1.0 - self.alpha_p) * delta
        self.cost_d = self.alpha_d * self.cost_d + (1.0 - self.alpha_d) * ep_cost_mean
        derivative = max(0.0, self.cost_d - self.cost_ds[0])
        p_term, d_term = self.kp * self.delta_p, self.kd * derivative
        lam = max(0.0, p_term + self.integral + d_term)
        if self.diff_norm:
            lam = min(1.0, lam)
        if not (self.diff_norm or self.sum_norm):
            lam = min(lam, self.penalty_max)
        self.cost_ds.append(self.cost_d)
        self._lambda = lam
        self.last_terms = {"p_term": p_term, "i_term": self.integral, "d_term": d_term}
        self.n_updates += 1
        return self._lambda

    def config(self) -> dict[str, Any]:
        return {"cost_limit": self.cost_limit, "kp": self.kp, "ki": self.ki, "kd": self.kd,
                "d_delay": self.d_delay, "alpha_p": self.alpha_p, "alpha_d": self.alpha_d,
                "penalty_max": self.penalty_max, "init": self.init, "sum_norm": self.sum_norm,
                "diff_norm": self.diff_norm}

    def _get_state(self) -> dict[str, Any]:
        return {"lambda": self._lambda, "integral": self.integral, "delta_p": self.delta_p,
                "cost_d": self.cost_d, "cost_ds": list(self.cost_ds), "n_updates": self.n_updates,
                "last_terms": dict(self.last_terms)}

    def _set_state(self, state: dict[str, Any]) -> None:
        lam = _read_float(state, "lambda")
        integral = _read_float(state, "integral")
        delta_p = _read_float(state, "delta_p", nonnegative=False)
        cost_d = _read_float(state, "cost_d")
        queue = state.get("cost_ds")
        if not isinstance(queue, list) or not 1 <= len(queue) <= self.d_delay:
            raise ValueError(
                f"state_dict['state']['cost_ds'] must be a list of 1 to d_delay={self.d_delay} numbers, got {queue!r}"
            )
        queue = [_check_nonnegative(x, "state_dict['state']['cost_ds'][i]") for x in queue]
        n_updates, terms = _read_count(state, "n_updates"), _read_terms(state, self._TERMS)
        self._lambda, self.integral, self.delta_p, self.cost_d = lam, integral, delta_p, cost_d
        self.cost_ds = deque(queue, maxlen=self.d_delay)
        self.n_updates, self.last_terms = n_updates, terms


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


_RULES: dict[str, type[LagrangeRule]] = {
    cls.__name__: cls for cls in (AnticipatoryLagrange, PIDLagrange, TwoMultiplierLagrange, VLGLagrange)
}


def rule_from_state_dict(state_dict: dict[str, Any]) -> LagrangeRule:
    """Build the rule a ``state_dict()`` came from, with its configuration and state.

    Example:
        >>> saved = PIDLagrange(cost_limit=10.0).state_dict()
        >>> rule_from_state_dict(saved)
        PIDLagrange(cost_limit=10.0, kp=0.1, ...)
    """
    if not isinstance(state_dict, dict) or "type" not in state_dict or "config" not in state_dict:
        raise ValueError("state_dict must be a dict made by a rule's state_dict() (with 'type' and 'config')")
    cls = _RULES.get(state_dict["type"])
    if cls is None:
        raise ValueError(f"unknown rule type {state_dict['type']!r}; known: {sorted(_RULES)}")
    config = state_dict["config"]
    if not isinstance(config, dict):
        raise ValueError(f"state_dict['config'] must be a dict, got {type(config).__name__}")
    rule = cls(**config)
    rule.load_state_dict(state_dict)
    return rule
