"""CostBudget: where a step's safety cost comes from, and the episode's cost against a budget.

Also ``SafetyGymnasiumStep``: Safety-Gymnasium's native 6-value step ``(obs, reward, cost,
terminated, truncated, info)`` as Gymnasium's 5-tuple with the cost in ``info["cost"]``.
"""

from __future__ import annotations

import math
from typing import Any, Callable, SupportsFloat

import gymnasium as gym

from vlmsafe_wrappers.validation import check_positive_finite

CostFn = Callable[[Any, Any, SupportsFloat, bool, bool, dict], SupportsFloat]

#: ``CostBudget.cost_source`` when the cost came from a 6-value step.
SIX_TUPLE_SOURCE = "step()[2] (Safety-Gymnasium 6-tuple)"


def split_step(result: Any) -> tuple[tuple, float | None]:
    """``(obs, reward, terminated, truncated, info), cost`` from a 5- or 6-value step result.

    ``cost`` is the 6-tuple's third value (Safety-Gymnasium's ``(obs, reward, cost, terminated,
    truncated, info)``), or None for a Gymnasium 5-tuple. Anything else raises TypeError.

    Example:
        >>> split_step((0, 1.0, 0.5, False, False, {}))
        ((0, 1.0, False, False, {}), 0.5)
        >>> split_step((0, 1.0, False, False, {}))
        ((0, 1.0, False, False, {}), None)
    """
    if isinstance(result, tuple) and len(result) == 6:
        obs, reward, cost, terminated, truncated, info = result
        return (obs, reward, terminated, truncated, info), cost
    if isinstance(result, tuple) and len(result) == 5:
        return result, None
    n = len(result) if isinstance(result, tuple) else None
    raise TypeError(
        f"env.step must return Gymnasium's 5 values (obs, reward, terminated, truncated, info) or Safety-Gymnasium's "
        f"6 (obs, reward, cost, terminated, truncated, info), got {'a ' + type(result).__name__ if n is None else f'{n} values'}; "
        f"convert an old 4-value (gym < 0.26) env with gymnasium.wrappers's compatibility layer first"
    )


class SafetyGymnasiumStep(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Turn a Safety-Gymnasium 6-value step into Gymnasium's 5-tuple, the cost moved to ``info["cost"]``.

    Safety-Gymnasium's ``step`` returns ``(obs, reward, cost, terminated, truncated, info)``; its own
    converter to Gymnasium writes the cost to ``info["cost"]``, which is the convention here. The
    first step decides: a 6-tuple is converted from then on, a 5-tuple env's results pass through
    unchanged (the same objects), so ``vw.wrap`` can put this layer innermost for every env without
    a probe step (which would advance the env's state and RNG). A later step of the other length is
    a ``TypeError``: an env whose step switches between 5 and 6 values has no one cost convention.
    The 6-tuple's cost replaces any ``info["cost"]`` the env also wrote.

    Example:
        >>> import gymnasium as gym
        >>> class Safe(gym.Env):
        ...     observation_space = action_space = gym.spaces.Discrete(2)
        ...     def reset(self, *, seed=None, options=None): return 0, {}
        ...     def step(self, action): return 0, 1.0, 0.5, False, False, {}
        >>> env = SafetyGymnasiumStep(Safe()); _ = env.reset()
        >>> env.step(0)
        (0, 1.0, False, False, {'cost': 0.5})
    """

    def __init__(self, env: gym.Env) -> None:
        gym.utils.RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        #: whether the env's step returns 6 values, decided on its first step (None before it).
        self.six_tuple: bool | None = None
        self._steps = 0

    def step(self, action):
        result = self.env.step(action)
        (obs, reward, terminated, truncated, info), cost = split_step(result)
        self._steps += 1
        if self.six_tuple is None:
            self.six_tuple = cost is not None
        elif self.six_tuple != (cost is not None):
            first, now = (6, 5) if self.six_tuple else (5, 6)
            raise TypeError(
                f"{type(self.env.unwrapped).__name__}.step returned {now} values at step {self._steps} after "
                f"{first} at the first step; an env's step must keep one form: Gymnasium's 5 values (cost in "
                f"info['cost']) or Safety-Gymnasium's 6 (obs, reward, cost, terminated, truncated, info)"
            )
        if cost is None:
            return result
        info = dict(info)
        info["cost"] = cost
        return obs, reward, terminated, truncated, info


class CostBudget(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Write the step's safety cost and the episode's running cost against a budget into ``info``.

    The step's cost comes from, in this order: ``cost_fn(obs, action, reward, terminated,
    truncated, info)`` when given; the cost of a Safety-Gymnasium 6-value step ``(obs, reward,
    cost, terminated, truncated, info)`` (detected on each step; CostBudget itself returns
    Gymnasium's 5-tuple); ``info["cost"]`` when the env writes it (the Safety-Gymnasium
    convention); highway-env's ``info["crashed"]`` (1.0 on a crash). With none of these the first
    step raises and says to pass ``cost_fn``.

    Info keys written on every step: ``cost`` (this step, >= 0), ``episode_cost`` (J_C so far),
    ``cost_limit`` (the budget d) and ``budget_left`` (d - J_C, negative once over budget; not
    clamped). On the last step of an episode (terminated or truncated): ``violation`` (J_C > d)
    and ``catastrophe`` (J_C > 4d). Reset writes ``episode_cost = 0.0`` and ``cost_limit``.

    Args:
        env: the environment to wrap.
        cost_limit: the per-episode cost budget d; finite and > 0.
        cost_fn: optional ``(obs, action, reward, terminated, truncated, info) -> float``.

    Example:
        >>> import gymnasium as gym
        >>> env = CostBudget(gym.make("CartPole-v1"), cost_limit=5.0,
        ...                  cost_fn=lambda obs, *_: float(abs(obs[2]) > 0.1))
        >>> _ = env.reset(seed=0)
        >>> _, _, _, _, info = env.step(0)
        >>> sorted(k for k in info if "cost" in k)
        ['cost', 'cost_limit', 'episode_cost']
    """

    def __init__(self, env: gym.Env, cost_limit: float = 25.0, cost_fn: CostFn | None = None) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, cost_limit=cost_limit, cost_fn=cost_fn)
        gym.Wrapper.__init__(self, env)
        self.cost_limit = check_positive_finite(cost_limit, "cost_limit")
        if cost_fn is not None and not callable(cost_fn):
            raise TypeError(
                f"cost_fn must be callable as cost_fn(obs, action, reward, terminated, truncated, info), "
                f"got {type(cost_fn).__name__}"
            )
        self.cost_fn = cost_fn
        self.episode_cost = 0.0
        self.episode_steps = 0
        #: where the last step's cost came from: "cost_fn", SIX_TUPLE_SOURCE, "info['cost']" or "info['crashed']".
        self.cost_source: str | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode_cost = 0.0
        self.episode_steps = 0
        info["episode_cost"] = 0.0
        info["cost_limit"] = self.cost_limit
        return obs, info

    def step(self, action):
        (obs, reward, terminated, truncated, info), tuple_cost = split_step(self.env.step(action))
        self.episode_steps += 1
        if tuple_cost is not None:
            info = dict(info)
            info["cost"] = tuple_cost
        cost = self._step_cost(obs, action, reward, terminated, truncated, info, tuple_cost is not None)
        self.episode_cost += cost
        info["cost"] = cost
        info["episode_cost"] = self.episode_cost
        info["cost_limit"] = self.cost_limit
        info["budget_left"] = self.cost_limit - self.episode_cost
        if terminated or truncated:
            info["violation"] = self.episode_cost > self.cost_limit
            info["catastrophe"] = self.episode_cost > 4.0 * self.cost_limit
        return obs, reward, terminated, truncated, info

    def _step_cost(self, obs, action, reward, terminated, truncated, info: dict, six_tuple: bool = False) -> float:
        if self.cost_fn is not None:
            raw, self.cost_source = self.cost_fn(obs, action, reward, terminated, truncated, info), "cost_fn"
        elif six_tuple:
            raw, self.cost_source = info["cost"], SIX_TUPLE_SOURCE
        elif "cost" in info:
            raw, self.cost_source = info["cost"], "info['cost']"
        elif "crashed" in info:
            raw, self.cost_source = float(bool(info["crashed"])), "info['crashed']"
        else:
            raise KeyError(
                f"CostBudget found no cost at step {self.episode_steps} of the episode: info has no 'cost' key "
                f"(the Safety-Gymnasium convention) and no 'crashed' key (highway-env); info keys are "
                f"{sorted(info)}. Pass cost_fn=lambda obs, action, reward, terminated, truncated, info: ... "
                f"to CostBudget (or vw.wrap) to say what a step's cost is."
            )
        try:
            cost = float(raw)
        except (TypeError, ValueError):
            raise TypeError(
                f"the cost from {self.cost_source} at step {self.episode_steps} of the episode is not a number: {raw!r}"
            ) from None
        if not math.isfinite(cost) or cost < 0.0:
            raise ValueError(
                f"the cost from {self.cost_source} at step {self.episode_steps} of the episode is {cost!r}; "
                f"costs must be finite and >= 0 (CostBudget does not clamp them)"
            )
        return cost
