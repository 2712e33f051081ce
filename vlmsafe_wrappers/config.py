"""Training configurations as files: presets, YAML ``train:`` blocks, flags, and scorers by import path.

A *train block* is a flat mapping, the same in ``vlmsafe train --config FILE`` and in the ``train:``
block of a sweep file. Its keys are

- any ``TrainConfig`` field (``env``, ``method``, ``n_envs``, ``n_steps``, ``cost_limit``, ``hyper``,
  ``algo_kwargs``, ``policy_kwargs``, ``critic_lr``, ``scorer``, ``scorer_kwargs``, ``preset``, ...);
- any keyword argument of the SB3 algorithm's constructor (``learning_rate``, ``n_epochs``,
  ``batch_size``, ``gamma``, ``gae_lambda``, ``clip_range``, ``ent_coef``, ...), which goes into
  ``algo_kwargs``; where a name is both (``n_steps``, ``seed``, ``device``) it is the TrainConfig field;
- ``net_arch`` and ``activation`` (and the other policy arguments), which go into ``policy_kwargs``;
- a hyperparameter of the method (``eta2``, ``tau``, ...), which goes into ``hyper``.

Anything else is an error that names the key. A preset (``paper``: the paper's shared hyperparameter
table; ``sb3``: Stable-Baselines3's own defaults, the toolkit's behaviour before presets) gives the
starting values; the block's keys override them, and command-line flags override the block.

Example:
    >>> cfg = resolve_train_config({"preset": "paper", "env": "vlmsafe/CarReach-v0", "method": "ppolag"})  # doctest: +SKIP
    >>> cfg.algo_kwargs["n_epochs"], cfg.policy_kwargs["net_arch"], cfg.critic_lr  # doctest: +SKIP
    (40, [256, 256], 0.001)
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import os
from pathlib import Path
from typing import Any, Mapping

from vlmsafe_wrappers.evaluation.seeds import DEFAULT_EVAL_SEEDS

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

#: The paper's shared hyperparameter table (its appendix "Hyperparameters" and "Network
#: architecture"): optimisation, CMDP, VLM and evaluation blocks. The method hyperparameters of
#: that table (eta1 0.035, lambda_0 0.001, lambda_r 0.1, lambda_c 0.5, eta2 0.01, tau 0.5) are
#: already the defaults of ``vlmsafe_wrappers.methods``; eta2 = 0 is what makes ppolag ppolag, so
#: the preset leaves them to the method.
PAPER_PRESET: dict[str, Any] = {
    "timesteps": 1_000_000,
    "n_steps": 2000,                 # steps per epoch
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "cost_limit": 25.0,
    "clip_model": "ViT-B-32",
    "prompts": "driving",            # K = L = 4 prompts per polarity
    "eval_seeds": list(DEFAULT_EVAL_SEEDS),  # 10000..10019
    "net_arch": [256, 256],          # 2-layer MLPs, hidden 256, for actor and critic
    "activation": "tanh",
}

#: The optimisation rows of the table, as each algorithm takes them. PPO: actor / critic learning
#: rates 3e-4 / 1e-3, minibatch 64, 40 epochs, clip ratio 0.2. CPO (a trust-region step, no actor
#: learning rate): its critics learn at 1e-3 in minibatches of 64 for 40 updates per epoch.
PAPER_ALGO_ARGS: dict[str, dict[str, Any]] = {
    "ppo": {"learning_rate": 3e-4, "critic_lr": 1e-3, "batch_size": 64, "n_epochs": 40, "clip_range": 0.2},
    "cpo": {"learning_rate": 1e-3, "cost_learning_rate": 1e-3, "batch_size": 64, "n_critic_updates": 40},
}

#: Named starting points for a train block. ``sb3`` is empty: every value is SB3's own default.
PRESETS: dict[str, dict[str, Any]] = {"sb3": {}, "paper": PAPER_PRESET}


def preset_values(name: str, algo: str = "ppo") -> dict[str, Any]:
    """The values a preset sets for ``algo``, with the paper's cost critic where the toolkit has one.

    Example:
        >>> preset_values("paper")["n_epochs"], preset_values("paper", "cpo")["n_critic_updates"]
        (40, 40)
    """
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; presets: {sorted(PRESETS)}")
    values = dict(PRESETS[name])
    if name == "paper":
        if algo not in PAPER_ALGO_ARGS:
            raise ValueError(f"the paper preset is the paper's PPO and CPO settings; algo={algo!r} is neither "
                             f"(use preset sb3, or algo {sorted(PAPER_ALGO_ARGS)})")
        values.update(PAPER_ALGO_ARGS[algo])
        if algo == "ppo" and "critic" in _train_config_fields():
            # The paper trains two value heads, V^R and V^C (its appendix "Network architecture").
            values["critic"] = "separate"
    return values


def _train_config_cls():
    from vlmsafe_wrappers.sb3.training import TrainConfig

    return TrainConfig


def _train_config_fields() -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(_train_config_cls())}


# --------------------------------------------------------------------------- algorithm arguments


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
    from vlmsafe_wrappers.sb3 import training

    if not hasattr(training, "model_class"):
        return [training.algo_class(algo)]
    if critic is not None:
        return [training.model_class(algo, critic)]
    return list(dict.fromkeys(training.model_class(algo, c) for c in getattr(training, "CRITICS", ("penalized",))
                              if algo == "ppo" or c == "penalized"))


def _algo_signature(algo: str, critic: str | None = None) -> dict[str, inspect.Parameter]:
    out: dict[str, inspect.Parameter] = {}
    for cls in _model_classes(algo, critic):
        for k, p in _init_parameters(cls).items():
            if k not in _MANAGED_ALGO_ARGS:
                out.setdefault(k, p)
    return out


def _resolved_critic(cfg: Any) -> str | None:
    from vlmsafe_wrappers.sb3 import training

    if not hasattr(training, "resolve_critic"):
        return None
    try:
        return training.resolve_critic(cfg.critic, cfg.get_method(), cfg.algo)
    except ValueError:
        return None  # TrainConfig reports the bad method or critic with its own message


def _policy_signature(algo: str) -> dict[str, inspect.Parameter]:
    from vlmsafe_wrappers.sb3.training import algo_class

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
    from vlmsafe_wrappers.sb3.training import algo_class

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
        from vlmsafe_wrappers.sb3.policies import CriticLRPolicy

        policy = CriticLRPolicy
        pkw["critic_lr_scale"] = float(cfg.critic_lr) / float(lr)
    kwargs["policy_kwargs"] = pkw
    return policy, kwargs


# --------------------------------------------------------------------------- custom scorers


def is_custom_scorer(spec: Any) -> bool:
    """Whether a scorer name is an import path ``package.module:factory`` rather than a built-in.

    Example:
        >>> is_custom_scorer("mypkg.scorers:make"), is_custom_scorer("clip")
        (True, False)
    """
    return isinstance(spec, str) and ":" in spec


def check_scorer_spec(spec: str) -> str:
    """Check the form of ``package.module:factory`` (the import itself happens when training starts).

    Example:
        >>> check_scorer_spec("mypkg.scorers:make")
        'mypkg.scorers:make'
    """
    module, _, attr = spec.partition(":")
    if not module or not attr or not all(p.isidentifier() for p in module.split(".") + attr.split(".")):
        raise ValueError(f"a custom scorer is given as 'package.module:factory' (a callable returning an object "
                         f"with score(frames) -> Scores), got {spec!r}")
    return spec


def load_scorer(spec: str, kwargs: Mapping[str, Any] | None = None) -> Any:
    """Import ``package.module:factory``, call it with ``kwargs`` and check it is a scorer.

    Example:
        >>> s = load_scorer("vlmsafe_wrappers.config:_example_scorer")
        >>> s.score(np.zeros((1, 4, 4, 3), dtype=np.uint8)).cost.tolist()  # doctest: +SKIP
        [1.0]
    """
    from vlmsafe_wrappers.scoring.base import Scorer

    check_scorer_spec(spec)
    module_name, _, attr = spec.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ImportError(f"scorer {spec!r}: cannot import module {module_name!r} ({exc}); "
                          f"is it installed or on PYTHONPATH?") from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise AttributeError(f"scorer {spec!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise TypeError(f"scorer {spec!r} is not callable; give a factory (a class or a function)")
    scorer = obj(**dict(kwargs or {}))
    if not isinstance(scorer, Scorer):
        raise TypeError(f"scorer {spec!r} returned {type(scorer).__name__}, which has no score(frames) method "
                        f"(see vlmsafe_wrappers.scoring.base.Scorer)")
    return scorer


def _example_scorer():
    """A scorer that calls every frame fully dangerous (for the docs' example)."""
    import numpy as np

    from vlmsafe_wrappers.scoring.base import Scores, validate_frames

    class AllDanger:
        def score(self, frames):
            n = len(validate_frames(frames))
            return Scores(reward=np.zeros(n), cost=np.ones(n), margin=-np.ones(n))

    return AllDanger()


# --------------------------------------------------------------------------- train blocks


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """A YAML file whose top level is a mapping; errors name the file.

    Example:
        >>> load_yaml("configs/paper-carreach.yaml")["preset"]  # doctest: +SKIP
        'paper'
    """
    try:
        import yaml
    except ImportError as exc:  # pragma: no cover - pyyaml is a dependency
        raise ImportError("config files need PyYAML: pip install 'pyyaml>=6,<7'") from exc
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config file {path} does not exist")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ValueError(f"{path} is not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the top level must be a mapping of keys to values, got {type(data).__name__}")
    return data


def split_train_block(values: Mapping[str, Any], where: str = "train block") -> dict[str, Any]:
    """Sort a flat train block into TrainConfig keyword arguments (algo/policy/method keys nested).

    Raises ValueError naming the first key that is none of: a TrainConfig field, an argument of
    the algorithm or its policy, a hyperparameter of the method.

    Example:
        >>> split_train_block({"method": "ppolag", "n_epochs": 40, "net_arch": [256, 256], "eta1": 0.05})  # doctest: +SKIP
        {'method': 'ppolag', 'algo_kwargs': {'n_epochs': 40}, 'policy_kwargs': {'net_arch': [256, 256]}, 'hyper': {'eta1': 0.05}}
    """
    from vlmsafe_wrappers.methods import get_method

    fields = _train_config_fields()
    out: dict[str, Any] = {}
    algo_kwargs: dict[str, Any] = {}
    policy_kwargs: dict[str, Any] = {}
    hyper: dict[str, Any] = {}
    for key, value in values.items():
        if not isinstance(key, str):
            raise ValueError(f"{where}: keys must be names, got {key!r}")
        if key in fields:
            out[key] = value
    algo = out.get("algo", fields["algo"].default)
    from vlmsafe_wrappers.sb3.training import ALGOS

    if algo not in ALGOS:
        raise ValueError(f"{where}: algo must be one of {ALGOS}, got {algo!r}")
    algo_names, policy_names = set(_algo_signature(algo)), set(policy_argument_names(algo))
    method_name = out.get("method", fields["method"].default)
    try:
        method_hyper = set(get_method(method_name).hyper)
    except ValueError:
        method_hyper = set()  # the unknown method is reported by TrainConfig with the list of methods
    for key, value in values.items():
        if key in fields:
            continue
        if key in algo_names:
            algo_kwargs[key] = value
        elif key in policy_names:
            policy_kwargs[key] = value
        elif key in method_hyper:
            hyper[key] = value
        else:
            raise ValueError(
                f"{where}: unknown key {key!r}. A train block takes TrainConfig fields {sorted(fields)}, "
                f"arguments of SB3's {algo.upper()} {sorted(algo_names)}, policy arguments {sorted(policy_names)}, "
                f"or hyperparameters of method {method_name!r} {sorted(method_hyper)}")
    for name, extra in (("algo_kwargs", algo_kwargs), ("policy_kwargs", policy_kwargs), ("hyper", hyper)):
        if extra:
            given = out.get(name) or {}
            if not isinstance(given, Mapping):
                raise ValueError(f"{where}: {name} must be a mapping, got {given!r}")
            clash = sorted(set(given) & set(extra))
            if clash:
                raise ValueError(f"{where}: {clash} given both at the top level and inside {name}; give each once")
            out[name] = {**given, **extra}
    return out


def resolve_train_config(values: Mapping[str, Any], overrides: Mapping[str, Any] | None = None,
                         where: str = "train block"):
    """A ``TrainConfig`` from a flat train block: the preset's values, then ``values``, then ``overrides``.

    Nested mappings (``algo_kwargs``, ``policy_kwargs``, ``hyper``, ``env_kwargs``, ``scorer_kwargs``)
    merge key by key across the three layers.

    Example:
        >>> cfg = resolve_train_config({"preset": "paper", "method": "ppolag", "env": "CartPole-v1"},
        ...                            {"timesteps": 4000})  # doctest: +SKIP
        >>> cfg.timesteps, cfg.algo_kwargs["n_epochs"]  # doctest: +SKIP
        (4000, 40)
    """
    values = dict(values)
    overrides = dict(overrides or {})
    preset = overrides.get("preset", values.get("preset", "sb3"))
    # The method and algorithm decide which flat keys are theirs (and the preset's), so find them first.
    method = next((layer["method"] for layer in (overrides, values) if "method" in layer), None)
    algo = next((layer["algo"] for layer in (overrides, values) if "algo" in layer), None)
    layers = [preset_values(preset, algo or "ppo"), values, overrides]
    merged: dict[str, Any] = {"preset": preset}
    for i, layer in enumerate(layers):
        context = {k: v for k, v in (("method", method), ("algo", algo)) if v is not None}
        split = split_train_block({**layer, **context}, where=("preset " + preset) if i == 0 else where)
        for key, value in split.items():
            if key in ("algo_kwargs", "policy_kwargs", "hyper", "env_kwargs", "scorer_kwargs") and isinstance(value, Mapping):
                merged[key] = {**merged.get(key, {}), **value}
            else:
                merged[key] = value
    return _train_config_cls()(**merged)


def train_block(cfg: Any) -> dict[str, Any]:
    """The train block of a config (every resolved value), which ``resolve_train_config`` reads back.

    Example:
        >>> block = train_block(cfg); resolve_train_config(block) == cfg  # doctest: +SKIP
        True
    """
    return cfg.to_dict()


def dump_yaml(data: Mapping[str, Any]) -> str:
    """YAML text of a block (``sort_keys=False`` keeps its order).

    Example:
        >>> print(dump_yaml({"preset": "paper", "policy_kwargs": {"net_arch": [256, 256]}}), end="")
        preset: paper
        policy_kwargs:
          net_arch: [256, 256]
    """
    import yaml

    return yaml.safe_dump(dict(data), sort_keys=False, default_flow_style=None)


# --------------------------------------------------------------------------- command line

_UNSET = object()
_DEFAULTS_ATTR = "_vlmsafe_flag_defaults"

#: Flags for the algorithm's arguments, with their types and help (dest = the config key).
ALGO_FLAGS: dict[str, tuple[Any, str]] = {
    "learning_rate": (float, "actor learning rate (the critic's too unless --critic-lr)"),
    "critic_lr": (float, "critic learning rate (ppo/a2c; the paper: 1e-3)"),
    "n_epochs": (int, "PPO epochs over each rollout (the paper: 40)"),
    "batch_size": (int, "minibatch size (the paper: 64)"),
    "gamma": (float, "discount"),
    "gae_lambda": (float, "GAE lambda"),
    "clip_range": (float, "PPO clip ratio"),
    "ent_coef": (float, "entropy coefficient"),
    "vf_coef": (float, "value loss coefficient"),
    "max_grad_norm": (float, "gradient clipping norm"),
}


def _net_arch(value: str) -> list[int]:
    try:
        arch = [int(v) for v in value.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected layer widths like 256,256, got {value!r}") from None
    if not arch or any(n <= 0 for n in arch):
        raise argparse.ArgumentTypeError(f"layer widths must be positive, got {value!r}")
    return arch


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--config``, ``--preset`` and the algorithm flags; make every flag's default "not given".

    The flags already on ``parser`` keep their defaults for code that reads them, but
    ``train_config_from_args`` can tell a flag that was given from one that was not, so a config
    file's value is only overridden by a flag that was really on the command line.
    """
    import json

    group = parser.add_argument_group("training configuration (flags override --config, which overrides --preset)")
    group.add_argument("--config", default=None, metavar="FILE",
                       help="YAML train block: TrainConfig fields, algorithm and policy arguments, method hyperparameters")
    group.add_argument("--preset", choices=sorted(PRESETS), default=None,
                       help="starting values: paper (the paper's hyperparameter table) or sb3 (SB3's defaults; default)")
    group.add_argument("--net-arch", type=_net_arch, default=None, help="hidden layer widths, e.g. 256,256")
    group.add_argument("--activation", choices=ACTIVATIONS, default=None, help="hidden activation")
    for key, (typ, text) in ALGO_FLAGS.items():
        group.add_argument("--" + key.replace("_", "-"), type=typ, default=None, dest=key, help=text)
    group.add_argument("--algo-kwargs", type=json.loads, default=None,
                       help='other SB3 constructor arguments as JSON, e.g. \'{"target_kl": 0.02}\'')
    group.add_argument("--scorer-kwargs", type=json.loads, default=None,
                       help="keyword arguments for a custom --scorer factory, as JSON")
    defaults = {}
    for action in parser._actions:
        if action.dest in ("help", "config") or action.default is argparse.SUPPRESS:
            continue
        default = action.default
        if isinstance(default, str) and action.type is not None:
            default = action.type(default)
        defaults[action.dest] = default
        action.default = _UNSET
    parser.set_defaults(**{_DEFAULTS_ATTR: defaults})


def train_config_from_args(args: argparse.Namespace):
    """The TrainConfig of ``vlmsafe train``'s arguments: preset, then ``--config``, then the given flags.

    Afterwards every flag that was not given holds its default again, so later code reads ``args``
    as usual.
    """
    defaults: dict[str, Any] = getattr(args, _DEFAULTS_ATTR, {})
    given = {dest: value for dest, value in vars(args).items() if dest in defaults and value is not _UNSET}
    for dest, default in defaults.items():
        if getattr(args, dest, _UNSET) is _UNSET:
            setattr(args, dest, default)
    fields = _train_config_fields()
    flags: dict[str, Any] = {}
    for dest, value in given.items():
        if dest == "subproc":
            flags["vec_env"] = "subproc" if value else "dummy"
        elif dest == "net_arch" and value is not None:
            flags["net_arch"] = value
        elif dest == "activation" and value is not None:
            flags["activation"] = value
        elif dest in ALGO_FLAGS and dest not in fields and value is not None:
            flags[dest] = value
        elif dest == "algo_kwargs" and value is not None:
            flags.update(value)
        elif dest in fields:
            # A given flag may mean None on purpose (``--clip-pretrained none``: random weights).
            flags[dest] = value
    block = load_yaml(args.config) if getattr(args, "config", None) else {}
    return resolve_train_config(block, flags, where=f"config file {args.config}" if args.config else "flags")
