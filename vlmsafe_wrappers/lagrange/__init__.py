"""Lagrange-multiplier update rules for the cost constraint J_C <= d (pure Python + numpy).

Three rules behind one interface (:class:`LagrangeRule`):

- :class:`AnticipatoryLagrange`: the paper's rule (its Eq. 3),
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

from typing import Any

from vlmsafe_wrappers.lagrange.adam import ADAM_BETAS, ADAM_EPS, ScalarAdam
from vlmsafe_wrappers.lagrange.anticipatory import AnticipatoryLagrange
from vlmsafe_wrappers.lagrange.base import OPTIMIZERS, STATE_VERSION, LagrangeRule, term_shares
from vlmsafe_wrappers.lagrange.pid import PIDLagrange
from vlmsafe_wrappers.lagrange.two_multiplier import TwoMultiplierLagrange
from vlmsafe_wrappers.lagrange.vlg import VLG_GAINS, VLGFactorUnderAdamWarning, VLGLagrange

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
    "VLGFactorUnderAdamWarning",
    "VLGLagrange",
    "VLG_GAINS",
    "rule_from_state_dict",
    "term_shares",
]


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
    rule = cls(**{**cls._LEGACY_CONFIG, **config})
    rule.load_state_dict(state_dict)
    return rule
