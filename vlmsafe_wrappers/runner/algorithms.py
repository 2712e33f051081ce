"""Which SB3 class a run trains, and the constructor arguments it may take.

``algo_class`` / ``model_class`` name the class (PPO, A2C, SAC, TD3, CPO, and ``PPOLag`` for a
separate cost critic on PPO); ``resolve_algorithm_args`` checks a config's ``algo_kwargs`` and
``policy_kwargs`` against that class's signature and fills SB3's defaults in, so a run's
``config.json`` records every value it ran with.
"""

from __future__ import annotations

import inspect
from typing import Any

from vlmsafe_wrappers.runner.methods import Method, get_method  # noqa: F401  (get_method: doctests)


ALGOS = ("ppo", "a2c", "sac", "td3", "cpo")


def algo_class(name: str):
    """The SB3 algorithm class of an ``ALGOS`` name.

    Example:
        >>> algo_class("ppo").__name__
        'PPO'
    """
    from stable_baselines3 import A2C, PPO, SAC, TD3

    if name == "cpo":  # sb3-contrib's TRPO underneath; imported only when asked for
        from vlmsafe_wrappers.algos.cpo import CPO

        return CPO
    return {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3}[name]


CRITICS = ("penalized", "separate")


def resolve_critic(critic: str | None, method: Method, algo: str) -> str:
    """The cost-critic choice of a run: ``critic`` checked, or the default for ``method`` on ``algo``.

    Example:
        >>> resolve_critic(None, get_method("ppolag"), "ppo"), resolve_critic(None, get_method("ppo"), "ppo")
        ('separate', 'penalized')
    """
    if critic is not None and critic not in CRITICS:
        raise ValueError(f"critic must be one of {CRITICS} (or None for the method's default), got {critic!r}")
    if algo == "cpo":  # CPO always trains its own cost critic
        if critic == "penalized":
            raise ValueError("algo='cpo' always has a separate cost critic; drop critic='penalized'")
        return "separate"
    if critic is None:
        return "separate" if method.rule is not None and algo == "ppo" else "penalized"
    # A method without a multiplier may have one too: lambda stays 0, so PPOLag is PPO plus a cost
    # critic that is trained (and logged) but never enters the update.
    if critic == "separate" and algo != "ppo":
        raise ValueError(f"critic='separate' is PPOLag (PPO with a cost critic); algo={algo!r} has none, so use "
                         f"critic='penalized' (the reward penalized in place) or algo='ppo'")
    return critic


def model_class(algo: str, critic: str):
    """The SB3 model class of a run: ``PPOLag`` for a separate cost critic on PPO, else ``algo_class``.

    Example:
        >>> model_class("ppo", "separate").__name__, model_class("ppo", "penalized").__name__
        ('PPOLag', 'PPO')
    """
    if algo == "ppo" and critic == "separate":
        from vlmsafe_wrappers.algos.ppolag import PPOLag

        return PPOLag
    return algo_class(algo)


#: Activation functions a config may name (torch.nn classes by their lower-case names).
ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu", "gelu", "silu", "sigmoid")


_ACTIVATION_CLASSES = {"tanh": "Tanh", "relu": "ReLU", "elu": "ELU", "leaky_relu": "LeakyReLU", "gelu": "GELU",
                       "silu": "SiLU", "sigmoid": "Sigmoid"}


#: SB3's own default policy networks (its docs; ``net_arch=None`` in the policy means these).
_SB3_NET_ARCH = {"ppo": [64, 64], "a2c": [64, 64], "sac": [256, 256], "td3": [400, 300], "cpo": [64, 64]}


# Constructor arguments that the toolkit sets itself (from TrainConfig fields or the built env).
_MANAGED_ALGO_ARGS = {"self", "policy", "env", "n_steps", "seed", "device", "verbose", "tensorboard_log",
                      "policy_kwargs", "_init_setup_model",
                      "cost_key", "vlm_cost",  # PPOLag's, set from the method
                      "cost_limit"}  # CPO's: the TrainConfig field / the method's cost_limit


_MANAGED_POLICY_ARGS = {"self", "observation_space", "action_space", "lr_schedule", "activation_fn"}


def _init_parameters(cls: type) -> dict[str, inspect.Parameter]:
    # A subclass that passes **kwargs on (PPOLag(PPO)) takes its parents' arguments too.
    out: dict[str, inspect.Parameter] = {}
    for klass in cls.__mro__:
        if "__init__" not in vars(klass):
            continue
        params = inspect.signature(klass.__init__).parameters
        for k, p in params.items():
            if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY):
                out.setdefault(k, p)
        if not any(p.kind == p.VAR_KEYWORD for p in params.values()):
            break
    return out


def _model_classes(algo: str, critic: str | None = None) -> list[type]:
    """The SB3 classes ``build_training`` may build for ``algo`` (for ppo: PPO, and PPOLag with a cost critic)."""
    if critic is not None:
        return [model_class(algo, critic)]
    return list(dict.fromkeys(model_class(algo, c) for c in CRITICS if algo == "ppo" or c == "penalized"))


def _algo_signature(algo: str, critic: str | None = None) -> dict[str, inspect.Parameter]:
    out: dict[str, inspect.Parameter] = {}
    for cls in _model_classes(algo, critic):
        for k, p in _init_parameters(cls).items():
            if k not in _MANAGED_ALGO_ARGS:
                out.setdefault(k, p)
    return out


def _resolved_critic(cfg: Any) -> str | None:
    try:
        return resolve_critic(cfg.critic, cfg.get_method(), cfg.algo)
    except ValueError:
        return None  # TrainConfig reports the bad method or critic with its own message


def _policy_signature(algo: str) -> dict[str, inspect.Parameter]:
    cls = algo_class(algo).policy_aliases["MlpPolicy"]
    params = inspect.signature(cls.__init__).parameters
    return {k: p for k, p in params.items() if k not in _MANAGED_POLICY_ARGS and p.kind == p.POSITIONAL_OR_KEYWORD}


def algo_argument_names(algo: str) -> list[str]:
    """The SB3 constructor arguments a config may set for ``algo`` (n_steps, seed, device are TrainConfig's).

    Example:
        >>> "n_epochs" in algo_argument_names("ppo"), "n_epochs" in algo_argument_names("sac")  # doctest: +SKIP
        (True, False)
    """
    return sorted(_algo_signature(algo))


def policy_argument_names(algo: str) -> list[str]:
    """The policy arguments a config may set for ``algo``: ``net_arch``, ``activation`` (a name), ...

    Example:
        >>> {"net_arch", "activation"} <= set(policy_argument_names("ppo"))
        True
    """
    return sorted([*_policy_signature(algo), "activation"])


def _jsonable(value: Any) -> bool:
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, (list, tuple)):
        return all(_jsonable(v) for v in value)
    if isinstance(value, dict):
        return all(isinstance(k, str) and _jsonable(v) for k, v in value.items())
    return False


def _activation_name(cls: Any) -> str:
    for name, cls_name in _ACTIVATION_CLASSES.items():
        if getattr(cls, "__name__", None) == cls_name:
            return name
    raise ValueError(f"activation {cls!r} has no name in {ACTIVATIONS}")


def resolve_algorithm_args(cfg: Any) -> None:
    """Check ``cfg.algo_kwargs`` / ``cfg.policy_kwargs`` / ``cfg.critic_lr`` and fill SB3's defaults in.

    Called by ``TrainConfig.__post_init__``, so a run's ``config.json`` records every value its
    algorithm ran with, not only the ones that were set. The PPO minibatch default is the largest
    size <= 64 that divides the rollout (no truncated minibatch), as before presets existed.

    Example:
        >>> cfg = TrainConfig(env="CartPole-v1", method="ppo", n_steps=96)  # doctest: +SKIP
        >>> cfg.algo_kwargs["batch_size"], cfg.policy_kwargs  # doctest: +SKIP
        (48, {'activation': 'tanh', 'net_arch': [64, 64]})
    """
    algo = cfg.algo
    critic = _resolved_critic(cfg)
    allowed = _algo_signature(algo, critic)
    model = _model_classes(algo, critic)[0].__name__ if critic is not None else algo.upper()
    kwargs = dict(cfg.algo_kwargs or {})
    for key in sorted(kwargs):
        if key in _MANAGED_ALGO_ARGS:
            raise ValueError(f"algo_kwargs: {key!r} is set by the toolkit"
                             + (f"; use the TrainConfig field {key!r} instead" if key in ("n_steps", "seed", "device")
                                else " and cannot be overridden"))
        if key not in allowed:
            raise ValueError(f"algo_kwargs: {key!r} is not an argument of SB3's {model}; "
                             f"its arguments are {sorted(allowed)}")
    for key, param in allowed.items():
        if key in kwargs or param.default is inspect.Parameter.empty:
            continue
        if key == "batch_size" and algo in ("ppo", "cpo"):  # CPO: the critics' minibatch
            kwargs[key] = max(d for d in range(1, 65) if (cfg.n_steps // cfg.n_envs * cfg.n_envs) % d == 0)
        elif _jsonable(param.default):
            kwargs[key] = list(param.default) if isinstance(param.default, tuple) else param.default
    for key, value in kwargs.items():
        if not _jsonable(value):
            raise ValueError(f"algo_kwargs: {key!r} = {value!r} cannot be saved in config.json; "
                             f"pass numbers, strings, lists or mappings")
    cfg.algo_kwargs = dict(sorted(kwargs.items()))

    policy_allowed = _policy_signature(algo)
    pkw = dict(cfg.policy_kwargs or {})
    if "activation_fn" in pkw:
        raise ValueError(f"policy_kwargs: give the activation by name, e.g. activation: tanh (one of {ACTIVATIONS}), "
                         f"not activation_fn (a class cannot be written to a config file)")
    for key in sorted(pkw):
        if key != "activation" and key not in policy_allowed:
            raise ValueError(f"policy_kwargs: {key!r} is not an argument of {algo.upper()}'s MlpPolicy; "
                             f"its arguments are {sorted([*policy_allowed, 'activation'])}")
    if "critic_lr_scale" in pkw:
        raise ValueError("policy_kwargs: critic_lr_scale is set from critic_lr; set critic_lr instead")
    pkw.setdefault("net_arch", list(_SB3_NET_ARCH[algo]))
    pkw.setdefault("activation", _activation_name(inspect.signature(
        _policy_cls(algo).__init__).parameters["activation_fn"].default))
    if pkw["activation"] not in ACTIVATIONS:
        raise ValueError(f"policy_kwargs: activation must be one of {ACTIVATIONS}, got {pkw['activation']!r}")
    arch = pkw["net_arch"]
    if isinstance(arch, tuple):
        arch = pkw["net_arch"] = list(arch)
    ok = (isinstance(arch, list) and all(isinstance(n, int) and not isinstance(n, bool) and n > 0 for n in arch)) or (
        isinstance(arch, dict) and all(isinstance(v, (list, tuple)) and all(isinstance(n, int) and n > 0 for n in v)
                                       for v in arch.values()))
    if not ok:
        raise ValueError(f"policy_kwargs: net_arch must be a list of positive layer widths such as [256, 256] "
                         f"(or a mapping like {{pi: [64], vf: [64]}}), got {arch!r}")
    for key, value in pkw.items():
        if not _jsonable(value):
            raise ValueError(f"policy_kwargs: {key!r} = {value!r} cannot be saved in config.json")
    cfg.policy_kwargs = dict(sorted(pkw.items()))

    if cfg.critic_lr is not None:
        if algo not in ("ppo", "a2c"):
            raise ValueError(f"critic_lr is for the on-policy actor-critics (ppo, a2c), whose actor and critic share "
                             f"one optimizer; {algo} has its own critic optimizer: set learning_rate instead")
        lr = cfg.algo_kwargs.get("learning_rate")
        if not isinstance(lr, (int, float)) or isinstance(cfg.critic_lr, bool) or not cfg.critic_lr > 0:
            raise ValueError(f"critic_lr needs a positive number and a numeric learning_rate; "
                             f"got critic_lr={cfg.critic_lr!r}, learning_rate={lr!r}")


def _policy_cls(algo: str):
    return algo_class(algo).policy_aliases["MlpPolicy"]


def sb3_model_arguments(cfg: Any) -> tuple[Any, dict[str, Any]]:
    """The policy (class or "MlpPolicy") and the constructor keywords of ``cfg``'s SB3 algorithm.

    Used by ``build_training``; the activation name becomes its torch class, and a ``critic_lr``
    other than the actor's learning rate selects ``CriticLRPolicy`` (two optimizer groups).

    Example:
        >>> policy, kwargs = sb3_model_arguments(TrainConfig(method="ppo", env="CartPole-v1"))  # doctest: +SKIP
        >>> policy, kwargs["policy_kwargs"]["net_arch"]  # doctest: +SKIP
        ('MlpPolicy', [64, 64])
    """
    import torch.nn as nn

    kwargs = dict(cfg.algo_kwargs)
    pkw = dict(cfg.policy_kwargs)
    pkw["activation_fn"] = getattr(nn, _ACTIVATION_CLASSES[pkw.pop("activation")])
    policy: Any = "MlpPolicy"
    lr = kwargs.get("learning_rate")
    if cfg.critic_lr is not None and cfg.critic_lr != lr:
        from vlmsafe_wrappers.algos.policies import CriticLRPolicy

        policy = CriticLRPolicy
        pkw["critic_lr_scale"] = float(cfg.critic_lr) / float(lr)
    kwargs["policy_kwargs"] = pkw
    return policy, kwargs
