"""The interface every multiplier rule implements (``LagrangeRule``), and the state readers they share."""

from __future__ import annotations

import abc
import numbers
from typing import Any

import numpy as np

from vlmsafe_wrappers.lagrange._checks import OPTIMIZERS, _as_finite_array, _check_bool  # noqa: F401  (OPTIMIZERS re-exported)
from vlmsafe_wrappers.lagrange.adam import ScalarAdam
from vlmsafe_wrappers.validation import check_finite

#: Version of the ``state_dict()`` layout; ``load_state_dict`` refuses any other.
#: 2: rules record their ``optimizer`` (and Adam's moments); the callback keeps gated and ungated VLM sums.
STATE_VERSION = 2



# ----------------------------------------------------------------------------- the interface


def term_shares(terms: dict[str, float | None]) -> dict[str, float]:
    """Each term's share of a multiplier step: ``|term| / sum |terms|`` (a skipped term counts 0).

    For the anticipatory rule, ``eta2_share = |eta2 (mean c_vlm - tau)| / (|eta1 (J_C - d)| +
    |eta2 (mean c_vlm - tau)|)``. Under Adam the same shares hold for the gradient Adam sees
    (``(J_C - d) + (eta2 / eta1) (mean c_vlm - tau)``: each term divided by eta1). Empty when every
    term is 0 or skipped (nothing moved the step).

    Example:
        >>> shares = term_shares({"eta1_term": 0.35, "eta2_term": -0.0013})   # the paper's numbers at J_C = 35
        >>> round(shares["eta1_share"], 4), round(shares["eta2_share"], 4)
        (0.9963, 0.0037)
        >>> term_shares({"eta1_term": None, "eta2_term": 0.0})
        {}
    """
    sizes = {name: abs(value) if value is not None else 0.0 for name, value in terms.items()}
    total = sum(sizes.values())
    if not total > 0.0:
        return {}
    return {name.replace("_term", "_share"): size / total for name, size in sizes.items()}



class LagrangeRule(abc.ABC):
    """What every multiplier rule offers: ``value``, ``update``, ``penalize`` and its state.

    Subclasses implement ``value``, ``update``, ``config`` and the two state hooks. The state
    dict is ``{"type": class name, "version": STATE_VERSION, "config": constructor args,
    "state": the evolving numbers}``, all plain JSON types.

    Example:
        >>> from vlmsafe_wrappers.lagrange import PIDLagrange
        >>> rule: LagrangeRule = PIDLagrange(cost_limit=25.0)
        >>> round(rule.update(30.0), 6)   # no VLM cost needed: .1*.25 + (.001 + .05) + .01*1.5
        0.091
        >>> isinstance(rule, LagrangeRule)
        True
    """

    #: Whether ``penalize`` needs the per-step VLM cost (only the two-multiplier rule does).
    penalizes_vlm_cost: bool = False
    #: Constructor arguments added after a rule's first release, with the value a state file that
    #: lacks them was saved under (so an older lagrange.json restores as it ran).
    _LEGACY_CONFIG: dict[str, Any] = {}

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
            >>> from vlmsafe_wrappers.lagrange import AnticipatoryLagrange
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
            >>> from vlmsafe_wrappers.lagrange import AnticipatoryLagrange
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
        saved, mine = {**self._LEGACY_CONFIG, **state_dict["config"]}, self.config()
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
            >>> from vlmsafe_wrappers.lagrange import AnticipatoryLagrange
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




