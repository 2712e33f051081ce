"""CostBudget: where a step's safety cost comes from, and the episode's cost against a budget."""

from __future__ import annotations

import math
from typing import Any, Callable, SupportsFloat

import gymnasium as gym

from vlmsafe_wrappers.validation import check_positive_finite

CostFn = Callable[[Any, Any, SupportsFloat, bool, bool, dict], SupportsFloat]


class CostBudget(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Write the step's safety cost and the episode's running cost against a budget into ``info``.

    The step's cost comes from, in this order: ``cost_fn(obs, action, reward, terminated,
    truncated, info)`` when given; ``info["cost"]`` when the env writes it (the Safety-Gymnasium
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
        #: where the last step's cost came from: "cost_fn", "info['cost']" or "info['crashed']".
        self.cost_source: str | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.episode_cost = 0.0
        self.episode_steps = 0
        info["episode_cost"] = 0.0
        info["cost_limit"] = self.cost_limit
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.episode_steps += 1
        cost = self._step_cost(obs, action, reward, terminated, truncated, info)
        self.episode_cost += cost
        info["cost"] = cost
        info["episode_cost"] = self.episode_cost
        info["cost_limit"] = self.cost_limit
        info["budget_left"] = self.cost_limit - self.episode_cost
        if terminated or truncated:
            info["violation"] = self.episode_cost > self.cost_limit
            info["catastrophe"] = self.episode_cost > 4.0 * self.cost_limit
        return obs, reward, terminated, truncated, info

    def _step_cost(self, obs, action, reward, terminated, truncated, info: dict) -> float:
        if self.cost_fn is not None:
            raw, self.cost_source = self.cost_fn(obs, action, reward, terminated, truncated, info), "cost_fn"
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
