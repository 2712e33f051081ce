"""OmniSafe's PID Lagrangian (CPPOPID): the responsive baseline."""

from __future__ import annotations

from collections import deque
from typing import Any

from vlmsafe_wrappers.lagrange._checks import (
    _check_bool,
    _check_ep_cost_mean,
    _check_nonnegative,
    _check_unit_interval,
    _check_vlm_cost_mean,
)
from vlmsafe_wrappers.lagrange.base import (
    LagrangeRule,
    _read_count,
    _read_float,
    _read_terms,
)
from vlmsafe_wrappers.validation import check_positive_finite, check_positive_int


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
            # An epoch that finished no episode still counts as an update (the callback counts every
            # epoch, and a resumed run checks that the two agree); lambda and the filters stay.
            self.last_terms = {"p_term": None, "i_term": None, "d_term": None}
            self.n_updates += 1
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
