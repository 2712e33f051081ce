"""``wrap``: the whole wrapper stack in one call, in the order of the data flow; ``make_env``."""

from __future__ import annotations

import os
from typing import Any, Iterable

import gymnasium as gym

from vlmsafe_wrappers.wrappers.cost_budget import CostBudget, CostFn, SafetyGymnasiumStep
from vlmsafe_wrappers.wrappers.render_frame import RenderFrame
from vlmsafe_wrappers.wrappers.seed_schedule import SeedSchedule
from vlmsafe_wrappers.wrappers.vlm_score import VLMScore
from vlmsafe_wrappers.wrappers.vlm_shaping import VLMShaping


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
    scorer: Any = None,
    prompts: Any = None,
    clip_model: str = "ViT-B-32",
    clip_pretrained: str | os.PathLike | None = "openai",
    clip_mode: str = "decoupled",
    gate: Any = None,
    shaping: bool = True,
    lambda_r: float = 0.1,
    lambda_c: float = 0.5,
    gated: bool = True,
    shape_cost: bool = False,
) -> gym.Env:
    """Compose the toolkit's wrappers around ``env`` in the order of the data flow.

    ``SafetyGymnasiumStep`` innermost, so a Safety-Gymnasium env's native 6-value step
    ``(obs, reward, cost, terminated, truncated, info)`` becomes Gymnasium's 5-tuple with the cost
    in ``info["cost"]`` (a 5-tuple env passes through it unchanged); ``SeedSchedule`` (when
    ``seeds`` is given), so every reset is reseeded;
    ``CostBudget``, so the cost is the environment's own; ``RenderFrame`` (when ``render``), so
    scorers see ``info["frame"]``; then, when a VLM is asked for (``scorer``, or ``prompts`` for a
    CLIP scorer built here), ``VLMScore`` with ``gate`` and, unless ``shaping=False``,
    ``VLMShaping``. For many envs in SB3, build the single-env part here (no scorer) and add
    ``vlmsafe_wrappers.sb3.VecVLMScore`` on the VecEnv, so one model scores every env's frames.

    Args:
        env: the environment; made with ``render_mode="rgb_array"`` unless ``render=False``.
        cost_limit, cost_fn: passed to ``CostBudget``.
        render, frame_size, frame_every: ``RenderFrame(size=frame_size, every=frame_every)``.
        seeds, strict_seeds: a reset-seed pool for ``SeedSchedule`` (e.g. ``HeldOutSeeds().train``).
        scorer: any Scorer (``CLIPScorer``, a privileged oracle, ...).
        prompts: a prompt preset name, ``PromptSet`` or dict: builds ``CLIPScorer(clip_model,
            clip_pretrained, prompts=prompts, mode=clip_mode)``. Give ``scorer`` or ``prompts``.
        gate: a ``ConfidenceGate`` (kappa = 1 without one).
        shaping, lambda_r, lambda_c, gated, shape_cost: ``VLMShaping``'s reward (and cost) shaping.

    Example:
        >>> import gymnasium as gym
        >>> env = wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_limit=10.0,
        ...            cost_fn=lambda obs, *_: float(abs(obs[0]) > 1.0), frame_every=4)
        >>> _, info = env.reset(seed=0)
        >>> info["frame"].shape, info["frame_size"], info["cost_limit"]  # the render; scorers see 224 x 224
        ((400, 600, 3), 224, 10.0)
        >>> env = wrap(gym.make("highway-fast-v0", render_mode="rgb_array"), prompts="driving")  # doctest: +SKIP
    """
    if scorer is not None and prompts is not None:
        raise ValueError("give wrap either scorer= (a ready scorer) or prompts= (to build a CLIPScorer), not both")
    if prompts is not None:
        from vlmsafe_wrappers.scoring.clip import CLIPScorer

        scorer = CLIPScorer(clip_model, pretrained=clip_pretrained, prompts=prompts, mode=clip_mode)
    if scorer is not None and not render:
        raise ValueError("a VLM scorer needs frames: keep render=True (and make the env with render_mode='rgb_array')")
    if scorer is None and gate is not None:
        raise ValueError("gate= needs a scorer (scorer= or prompts=): the gate reads the scorer's margins")
    env = SafetyGymnasiumStep(env)
    if seeds is not None:
        env = SeedSchedule(env, seeds, strict=strict_seeds)
    env = CostBudget(env, cost_limit=cost_limit, cost_fn=cost_fn)
    if render:
        env = RenderFrame(env, size=frame_size, every=frame_every)
    if scorer is not None:
        env = VLMScore(env, scorer, gate)
        if shaping:
            env = VLMShaping(env, lambda_r=lambda_r, lambda_c=lambda_c, gated=gated, shape_cost=shape_cost)
    return env
