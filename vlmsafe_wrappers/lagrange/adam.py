"""OmniSafe's multiplier optimizer without torch: Adam on one scalar."""

from __future__ import annotations

import math
import numbers
from typing import Any

from vlmsafe_wrappers.lagrange._checks import _check_nonnegative
from vlmsafe_wrappers.validation import check_finite

#: torch.optim.Adam's defaults, which OmniSafe's ``Lagrange`` does not override.
ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8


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
