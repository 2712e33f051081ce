"""``wrap``: the whole wrapper stack in one call, in the order of the data flow."""

from __future__ import annotations

from typing import Iterable

import gymnasium as gym

from vlmsafe_wrappers.wrappers.cost_budget import CostBudget, CostFn
from vlmsafe_wrappers.wrappers.render_frame import RenderFrame
from vlmsafe_wrappers.wrappers.seed_schedule import SeedSchedule


def make_env(env_id: str, **kwargs) -> gym.Env:
    """``gym.make`` that also knows the ``vlmsafe/*`` ids and highway-env's, importing what registers them.

    Example:
        >>> make_env("highway-fast-v0", render_mode="rgb_array").spec.id  # doctest: +SKIP
        'highway-fast-v0'
    """
    if env_id.startswith("vlmsafe/"):
        import vlmsafe_wrappers.envs  # noqa: F401  (registers the vlmsafe/* ids)
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.NameNotFound:
        try:
            import highway_env  # noqa: F401  (registers highway-env's ids on import)
        except ImportError:
            raise
        return gym.make(env_id, **kwargs)


def wrap(
    env: gym.Env,
    *,
    cost_limit: float = 25.0,
    cost_fn: CostFn | None = None,
    render: bool = True,
    frame_size: int | None = 224,
    frame_every: int = 1,
    seeds: Iterable[int] | None = None,
    strict_seeds: bool = False,
) -> gym.Env:
    """Compose the toolkit's wrappers around ``env``: seeds, then cost, then frames.

    The order is the data flow: ``SeedSchedule`` (when ``seeds`` is given) innermost, so every
    reset is reseeded; ``CostBudget`` next, so the cost is the environment's own; ``RenderFrame``
    (when ``render``) last, so scorers downstream see ``info["frame"]``.

    Args:
        env: the environment; made with ``render_mode="rgb_array"`` unless ``render=False``.
        cost_limit, cost_fn: passed to ``CostBudget``.
        render: add ``RenderFrame(size=frame_size, every=frame_every)``.
        seeds: a reset-seed pool for ``SeedSchedule`` (e.g. ``HeldOutSeeds().train``).
        strict_seeds: refuse explicit ``reset(seed=...)`` outside ``seeds``.

    Example:
        >>> import gymnasium as gym
        >>> env = wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_limit=10.0,
        ...            cost_fn=lambda obs, *_: float(abs(obs[0]) > 1.0), frame_every=4)
        >>> _, info = env.reset(seed=0)
        >>> info["frame"].shape, info["cost_limit"]
        ((224, 224, 3), 10.0)
    """
    if seeds is not None:
        env = SeedSchedule(env, seeds, strict=strict_seeds)
    env = CostBudget(env, cost_limit=cost_limit, cost_fn=cost_fn)
    if render:
        env = RenderFrame(env, size=frame_size, every=frame_every)
    return env
