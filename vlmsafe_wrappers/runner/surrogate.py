"""``scorer: surrogate``: fit the surrogate VLM at the start of a run, on rollouts that meet hazards.

``fit_surrogate_config(cfg)`` returns ``cfg`` with its ``scorer_kwargs`` holding the fitted model
(``SurrogateModel.to_dict()``: the declared settings, the fitted ``signal``, ``offset``, ``scale``
and what the fit measured), so the run's config.json records it and a resumed run, or an
evaluation, rebuilds the same scorer without fitting again. The fit rolls ``fit_policy`` (a run
directory; by default the env's shipped ``examples/policies/<env>-ppolag``) for ``fit_frames``
steps on the training seeds (no evaluation scenario is looked at) with the privileged oracle,
then ``fit_surrogate`` (``vlmsafe_wrappers.scoring.surrogate``).

Example:
    >>> from vlmsafe_wrappers.runner.config import TrainConfig
    >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="surrogate")
    >>> fitted = fit_surrogate_config(cfg)  # doctest: +SKIP
    >>> fitted.scorer_kwargs["fit"]["auc"]  # doctest: +SKIP
    0.8
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from vlmsafe_wrappers.runner.scorers import SURROGATE_RUNNER_KEYS

#: steps the fit rolls by default (the issue's measurement: AUC and medians over 5,000 frames)
FIT_FRAMES = 5000

#: the shipped policies, one run directory per env (examples/policies/README.md)
POLICIES_DIR = Path(__file__).resolve().parents[2] / "examples" / "policies"


def default_fit_policy(env_id: str) -> Path:
    """The shipped ppolag policy of ``env_id`` (``examples/policies/<name>-ppolag``), where there is one.

    Example:
        >>> default_fit_policy("vlmsafe/CarReach-v0").name
        'CarReach-v0-ppolag'
    """
    return POLICIES_DIR / f"{env_id.split('/')[-1]}-ppolag"


def surrogate_model(cfg: Any):
    """``cfg``'s ``SurrogateModel`` (fitted where ``cfg.scorer_kwargs`` holds a fit)."""
    from vlmsafe_wrappers.scoring.surrogate import SurrogateModel

    return SurrogateModel.from_dict({k: v for k, v in cfg.scorer_kwargs.items() if k not in SURROGATE_RUNNER_KEYS})


def fit_surrogate_config(cfg: Any, progress: bool = True) -> Any:
    """``cfg`` with the surrogate fitted into its ``scorer_kwargs`` (``cfg`` itself when it needs no fit)."""
    if cfg.resolved_scorer() != "surrogate":
        return cfg
    model = surrogate_model(cfg)
    if model.fitted:
        return cfg
    from vlmsafe_wrappers.evaluation.probe import roll_for_probe
    from vlmsafe_wrappers.runner.probe import _policy
    from vlmsafe_wrappers.runner.training import EnvFactory
    from vlmsafe_wrappers.scoring.surrogate import fit_surrogate

    policy = cfg.scorer_kwargs.get("fit_policy")
    if policy == "shipped":
        policy = None
    if policy is None:
        policy = default_fit_policy(cfg.env)
        if not (policy / "config.json").is_file():
            raise ValueError(
                f"the surrogate VLM is fitted on rollouts that meet hazards, and {cfg.env} has no shipped policy "
                f"({policy} does not exist; a random policy meets none): give scorer_kwargs fit_policy: RUN_DIR, "
                f"a trained run of {cfg.env} (e.g. `vlmsafe train --env {cfg.env} --method ppolag`)")
    frames = int(cfg.scorer_kwargs.get("fit_frames", FIT_FRAMES))
    factory = EnvFactory(cfg.env, tuple(cfg.train_seeds), cfg.cost_limit, render=True, frame_size=cfg.frame_size,
                         oracle=True, env_kwargs=tuple(sorted(cfg.env_kwargs.items())), clip_actions=cfg.clip_actions)
    env = factory()
    try:
        act, who = _policy(str(policy), env, cfg.seed)
        print(f"fitting the {cfg.env} surrogate VLM on {frames} steps of {who}")
        episodes, _ = roll_for_probe(env, act, frames, seed=cfg.train_seeds[0], progress=progress)
    finally:
        env.close()
    fitted = fit_surrogate(model, [{"danger": e["vlm_cost"], "cost": e["cost"]} for e in episodes],
                           source=f"{frames} steps of {who}")
    fit = fitted.fit
    print(f"surrogate VLM fitted: AUC {fit['auc']:.3f} (the oracle's own {fit['oracle_auc']:.3f}), median c_vlm "
          f"{fit['median_safe']:.3f} safe / {fit['median_unsafe']:.3f} unsafe, on {fit['cost_steps']} cost steps")
    runner = {k: cfg.scorer_kwargs[k] for k in SURROGATE_RUNNER_KEYS if k in cfg.scorer_kwargs}
    runner["fit_policy"] = str(policy)
    return dataclasses.replace(cfg, scorer_kwargs={**fitted.to_dict(), **runner})


def surrogate_factory_kwargs(cfg: Any) -> dict[str, Any] | None:
    """What ``EnvFactory(surrogate=...)`` binds: the fitted model's dict, or None for another scorer."""
    if cfg.resolved_scorer() != "surrogate":
        return None
    model = surrogate_model(cfg)
    if not model.fitted:
        raise ValueError("the surrogate VLM is not fitted yet: build the run with build_training (it fits it) or call "
                         "vlmsafe_wrappers.runner.surrogate.fit_surrogate_config(cfg) first")
    return model.to_dict()
