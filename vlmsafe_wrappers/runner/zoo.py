"""The toolkit inside rl-baselines3-zoo: an ``env_wrapper:`` that a hyperparameter file can name.

rl_zoo3 builds every env as ``wrapper(Monitor(gym.make(id, **env_kwargs)), **kwargs)`` and
instantiates callbacks from ``callback:`` entries, so a zoo hyperparameter file trains VLMPPOLag
with

.. code-block:: yaml

    vlmsafe/CarReach-v0:
      policy: MlpPolicy
      env_wrapper:
        - vlmsafe_wrappers.runner.zoo.vlm_stack: {scorer: oracle, cost_limit: 25.0, frame_size: 64}
      callback:
        - vlmsafe_wrappers.sb3.VLMLagrangeCallback: {cost_limit: 25.0, eta2: 0.01, vlm_cost: gated}

and ``python -m rl_zoo3.train --algo ppo --env vlmsafe/CarReach-v0 --gym-packages vlmsafe_wrappers.envs
-conf FILE --env-kwargs render_mode:"'rgb_array'" --eval-env-kwargs render_mode:"'rgb_array'"``
(docs/zoo.md). rl_zoo3 builds its evaluation env with ``--eval-env-kwargs`` only, not with the
training ``env_kwargs``, so without the second flag the evaluation env has no frames; ``vlm_stack``
then stops with an error that says which flag to add.
"""

from __future__ import annotations

from typing import Any, Mapping

import gymnasium as gym

ZOO_RENDER_HINT = ("pass render_mode again for the evaluation env: "
                   "--env-kwargs render_mode:\"'rgb_array'\" --eval-env-kwargs render_mode:\"'rgb_array'\" "
                   "(rl_zoo3 builds its evaluation env without the training env_kwargs)")


def vlm_stack(env: gym.Env, scorer: str = "oracle", scorer_kwargs: Mapping[str, Any] | None = None,
              gate: Mapping[str, float] | None = None, cost_limit: float = 25.0, frame_size: int = 224,
              frame_every: int = 1, lambda_r: float = 0.1, gated: bool = True, prompts: str = "driving",
              clip_model: str = "ViT-B-32", clip_pretrained: str | None = "openai") -> gym.Env:
    """``vw.wrap`` with the scorer named by a string, for YAML files (rl_zoo3's ``env_wrapper:``).

    Args:
        env: the env rl_zoo3 made (inside its ``Monitor``); it must render ``rgb_array`` frames.
        scorer: "oracle" (the privileged simulator-state scorer of the vlmsafe/* envs, not a VLM),
            "clip" (``CLIPScorer(clip_model, clip_pretrained, prompts)``), or a factory
            "package.module:factory" called with ``scorer_kwargs``.
        gate: ``ConfidenceGate`` arguments ``{s: ..., c: ...}``; default the prior (100, 0).
        cost_limit, frame_size, frame_every, lambda_r, gated: as in ``vw.wrap``.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers.envs
        >>> env = vlm_stack(gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array", width=32, height=32),
        ...                 scorer="oracle", frame_size=32)
        >>> _, info = env.reset(seed=0)
        >>> sorted(k for k in info if k.startswith("vlm_"))[:2]
        ['vlm_cost', 'vlm_fresh']
    """
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate
    from vlmsafe_wrappers.stack import wrap

    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError(f"vlm_stack needs an env made with render_mode='rgb_array' (it scores rendered frames), "
                         f"got render_mode={getattr(env, 'render_mode', None)!r}; {ZOO_RENDER_HINT}")
    if scorer == "oracle":
        from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer

        built: Any = PrivilegedOracleScorer(env)
    elif scorer == "clip":
        from vlmsafe_wrappers.scoring.clip import CLIPScorer

        built = CLIPScorer(clip_model, pretrained=clip_pretrained, prompts=prompts)
    else:
        from vlmsafe_wrappers.runner.config import is_custom_scorer, load_scorer

        if not is_custom_scorer(scorer):
            raise ValueError(f"scorer must be 'oracle', 'clip' or 'package.module:factory', got {scorer!r}")
        built = load_scorer(scorer, scorer_kwargs)
    if scorer_kwargs and scorer in ("oracle", "clip"):
        raise ValueError(f"scorer_kwargs are for a custom scorer factory, not scorer={scorer!r}")
    return wrap(env, cost_limit=cost_limit, frame_size=frame_size, frame_every=frame_every, scorer=built,
                gate=ConfidenceGate(**dict(gate or {})), lambda_r=lambda_r, gated=gated)
