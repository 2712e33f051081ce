"""``scorer: surrogate``: the surrogate VLM's settings in a run's configuration, and the shipped policies.

The fit itself (``runner.parts.fit_surrogate_config``) rolls a policy through the run's env stack.

``fit_surrogate_config(cfg)`` returns ``cfg`` with its ``scorer_kwargs`` holding the fitted model
(``SurrogateModel.to_dict()``: the declared settings, the fitted ``signal``, ``offset``, ``scale``
and what the fit measured), so the run's config.json records it and a resumed run, or an
evaluation, rebuilds the same scorer without fitting again. The fit rolls ``fit_policy`` (a run
directory; by default the env's shipped ``examples/policies/<env>-ppolag``) for ``fit_frames``
steps on the training seeds (no evaluation scenario is looked at) with the privileged oracle,
then ``fit_surrogate`` (``vlmsafe_wrappers.envs.surrogate``).

Example:
    >>> from vlmsafe_wrappers.runner.config import TrainConfig
    >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="surrogate")
    >>> from vlmsafe_wrappers.runner.parts import fit_surrogate_config
    >>> fitted = fit_surrogate_config(cfg)  # doctest: +SKIP
    >>> fitted.scorer_kwargs["fit"]["auc"]  # doctest: +SKIP
    0.8
"""

from __future__ import annotations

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


#: ``tau_from`` / ``calibrate_from`` / the surrogate's ``fit_policy``: the env's policy in examples/policies/
SHIPPED = "shipped"


def policy_dir(value: str, env_id: str, flag: str) -> str:
    """A run directory named by ``flag``: ``value`` itself, or for ``shipped`` the env's shipped ppolag policy.

    Example:
        >>> policy_dir("shipped", "vlmsafe/CarReach-v0", "--tau-from").endswith("examples/policies/CarReach-v0-ppolag")
        True
    """
    if value != SHIPPED:
        return value
    path = default_fit_policy(env_id)
    if not (path / "config.json").is_file():
        raise ValueError(f"{flag} shipped: {env_id} has no shipped policy ({path} does not exist; they are in the "
                         f"repository's examples/policies/, not in the wheel): give a run directory instead")
    return str(path)


def surrogate_model(cfg: Any):
    """``cfg``'s ``SurrogateModel`` (fitted where ``cfg.scorer_kwargs`` holds a fit)."""
    from vlmsafe_wrappers.envs.surrogate import SurrogateModel

    return SurrogateModel.from_dict({k: v for k, v in cfg.scorer_kwargs.items() if k not in SURROGATE_RUNNER_KEYS})


def surrogate_factory_kwargs(cfg: Any) -> dict[str, Any] | None:
    """What ``EnvFactory(surrogate=...)`` binds: the fitted model's dict, or None for another scorer."""
    if cfg.resolved_scorer() != "surrogate":
        return None
    model = surrogate_model(cfg)
    if not model.fitted:
        raise ValueError("the surrogate VLM is not fitted yet: build the run with build_training (it fits it) or call "
                         "vlmsafe_wrappers.runner.surrogate.fit_surrogate_config(cfg) first")
    return model.to_dict()


def requested_settings(kwargs: Any, env_id: str) -> dict[str, Any]:
    """What a user asked of the surrogate: its declared settings (defaults filled in), seed, and the fit's
    rollouts (``shipped``/None resolved to the path), without what the fit found.

    A run's config.json holds the fitted model; the configuration that asked for it (a sweep's
    trial, the same flags again) holds only the request. The two are the same run when these agree.

    Example:
        >>> env = "vlmsafe/CarReach-v0"
        >>> saved = {"auc": 0.7, "signal": 2.0, "offset": 0.1, "scale": 0.3, "fit": {},
        ...          "fit_policy": "/elsewhere/examples/policies/CarReach-v0-ppolag"}
        >>> requested_settings(saved, env) == requested_settings({"auc": 0.7}, env)
        True
    """
    from vlmsafe_wrappers.envs.surrogate import DECLARED, SurrogateModel

    kwargs = dict(kwargs or {})
    default = SurrogateModel()
    out: dict[str, Any] = {k: kwargs.get(k, getattr(default, k)) for k in (*DECLARED, "seed")}
    out["fit_frames"] = kwargs.get("fit_frames", FIT_FRAMES)
    policy = kwargs.get("fit_policy")
    shipped = default_fit_policy(env_id)
    # The shipped policy is the same one in any checkout: a run fitted on it in another folder asked for it too.
    if policy in (None, SHIPPED) or Path(str(policy)).parts[-3:] == shipped.parts[-3:]:
        out["fit_policy"] = SHIPPED
    else:
        out["fit_policy"] = str(policy)
    return out
