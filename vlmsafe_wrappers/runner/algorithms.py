"""Which SB3 class a run trains, and the constructor arguments it may take.

``algo_class`` / ``model_class`` name the class (PPO, A2C, SAC, TD3, CPO, FOCOPS, CUP, P3O, and
``PPOLag`` for a separate cost critic on PPO); ``resolve_algorithm_args`` checks a config's ``algo_kwargs`` and
``policy_kwargs`` against that class's signature and fills SB3's defaults in, so a run's
``config.json`` records every value it ran with.
"""

from __future__ import annotations

import inspect
import math
import numbers
from typing import Any, Callable, Mapping

from vlmsafe_wrappers.runner.methods import METHODS, Method, get_method  # noqa: F401  (get_method: doctests)


ALGOS = ("ppo", "a2c", "sac", "td3", "cpo", "focops", "cup", "p3o")

#: PPOLag's subclasses with an update of their own (``vlmsafe_wrappers.algos.focops``, ``cup``, ``p3o``):
#: PPO's machinery with a cost critic, each the algorithm of its method.
PPOLAG_ALGOS = ("focops", "cup", "p3o")

#: The constructor arguments of those algorithms that are their methods' hyperparameters
#: (``Method.hyper``, ``--hyper``), handed over by ``method_algorithm_kwargs``.
_METHOD_HYPER_ARGS = {"focops": ("focops_lam", "focops_eta"), "cup": (), "p3o": ("p3o_kappa", "cost_limit")}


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
    if name in PPOLAG_ALGOS:
        from vlmsafe_wrappers.algos.cup import CUP
        from vlmsafe_wrappers.algos.focops import FOCOPS
        from vlmsafe_wrappers.algos.p3o import P3O

        return {"focops": FOCOPS, "cup": CUP, "p3o": P3O}[name]
    return {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3}[name]


def method_algorithm_kwargs(method: Method, algo: str) -> dict[str, Any]:
    """The constructor keywords that ``method``'s hyperparameters give ``algo`` (FOCOPS's focops_lam, ...).

    Example:
        >>> method_algorithm_kwargs(get_method("focops"), "focops")
        {'focops_lam': 1.5, 'focops_eta': 0.02}
        >>> method_algorithm_kwargs(get_method("ppolag"), "ppo")
        {}
    """
    return {key: method.hyper[key] for key in _METHOD_HYPER_ARGS.get(algo, ())}


def method_algorithm(method: Method) -> str:
    """The algorithm a method runs on when no ``algo`` is given: its own (``cpo``), else PPO.

    Example:
        >>> method_algorithm(get_method("cpo")), method_algorithm(get_method("ppolag"))
        ('cpo', 'ppo')
    """
    return method.algorithm or "ppo"


def check_method_algorithm(method: Method, algo: str) -> None:
    """Refuse an ``algo`` that the method cannot run on.

    A method defined on its own algorithm (``cpo``: ``Method.algorithm``) runs on that one only, and
    such an algorithm runs only the methods defined on it; the other methods run on any SB3
    algorithm in ``ALGOS`` (``ppolag`` on ``a2c``, say).

    Example:
        >>> check_method_algorithm(get_method("ppolag"), "a2c")
        >>> check_method_algorithm(get_method("cpo"), "ppo")
        Traceback (most recent call last):
        ...
        ValueError: method 'cpo' runs on CPO, not algo='ppo' (--algo); drop --algo, the method picks its algorithm
    """
    if method.algorithm is not None and algo != method.algorithm:
        raise ValueError(f"method {method.name!r} runs on {method.algorithm.upper()}, not algo={algo!r} (--algo); "
                         f"drop --algo, the method picks its algorithm")
    own = sorted({m.algorithm for m in METHODS.values() if m.algorithm is not None})
    if method.algorithm is None and algo in own:
        names = [m.name for m in METHODS.values() if m.algorithm == algo]
        raise ValueError(f"algo={algo!r} (--algo) is the algorithm of the methods {names}, not of {method.name!r}; "
                         f"pick one of those methods, or another algo")


CRITICS = ("penalized", "separate")


def resolve_critic(critic: str | None, method: Method, algo: str) -> str:
    """The cost-critic choice of a run: ``critic`` checked, or the default for ``method`` on ``algo``.

    Example:
        >>> resolve_critic(None, get_method("ppolag"), "ppo"), resolve_critic(None, get_method("ppo"), "ppo")
        ('separate', 'penalized')
    """
    if critic is not None and critic not in CRITICS:
        raise ValueError(f"critic must be one of {CRITICS} (or None for the method's default), got {critic!r}")
    if algo == "cpo" or algo in PPOLAG_ALGOS:  # CPO, FOCOPS, CUP, P3O always train their own cost critic
        if critic == "penalized":
            raise ValueError(f"algo={algo!r} always has a separate cost critic; drop critic='penalized'")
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


#: Flags of ``vlmsafe train`` for the algorithm's arguments, with their types and help (dest = the config key).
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

#: TrainConfig fields that ``vlmsafe train`` has no flag of its own for (set them in a --config file),
#: and the fields whose flag is not ``--`` plus the name with dashes.
_FIELDS_WITHOUT_FLAG = frozenset({"eval_seeds", "device", "clip_device", "policy_kwargs"})
_FIELD_FLAG_NAMES = {"vec_env": "--subproc"}


def option_place(key: str, kind: str = "field") -> str:
    """Where a user sets a config key: its ``vlmsafe train`` flag, or the flag or file it goes in.

    ``kind`` says what the key is: a TrainConfig ``"field"``, an ``"algo"`` argument (its own
    flag, or ``--algo-kwargs``), a ``"policy"`` argument, or a method's ``"hyper"`` parameter.

    Example:
        >>> option_place("n_envs"), option_place("target_kl", "algo"), option_place("vec_env")
        ('--n-envs', 'in --algo-kwargs', '--subproc')
    """
    if kind == "algo" or key in ALGO_FLAGS:
        return f"--{key.replace('_', '-')}" if key in ALGO_FLAGS else "in --algo-kwargs"
    if kind == "hyper":
        return "in --hyper"
    if kind == "policy":
        return f"--{key.replace('_', '-')}" if key in ("net_arch", "activation") else "in policy_kwargs, a config-file key"
    if key in _FIELDS_WITHOUT_FLAG:
        return "a config-file key"
    return _FIELD_FLAG_NAMES.get(key, "--" + key.replace("_", "-"))


def option_label(key: str, kind: str = "field") -> str:
    """A config key with the place a user sets it (``option_place``), for error messages: ``gamma (--gamma)``.

    Example:
        >>> option_label("frame_size"), option_label("gamma", "algo"), option_label("target_kl", "algo")
        ('frame_size (--frame-size)', 'gamma (--gamma)', 'target_kl (in --algo-kwargs)')
        >>> option_label("eval_seeds"), option_label("kappa_star", "hyper")
        ('eval_seeds (a config-file key)', 'kappa_star (in --hyper)')
    """
    return f"{key} ({option_place(key, kind)})"


#: Activation functions a config may name (torch.nn classes by their lower-case names).
ACTIVATIONS = ("tanh", "relu", "elu", "leaky_relu", "gelu", "silu", "sigmoid")


_ACTIVATION_CLASSES = {"tanh": "Tanh", "relu": "ReLU", "elu": "ELU", "leaky_relu": "LeakyReLU", "gelu": "GELU",
                       "silu": "SiLU", "sigmoid": "Sigmoid"}


#: SB3's own default policy networks (its docs; ``net_arch=None`` in the policy means these).
_SB3_NET_ARCH = {"ppo": [64, 64], "a2c": [64, 64], "sac": [256, 256], "td3": [400, 300], "cpo": [64, 64],
                 # OmniSafe's hidden sizes for FOCOPS, CUP and P3O (model_cfgs), SB3's PPO's too.
                 "focops": [64, 64], "cup": [64, 64], "p3o": [64, 64]}


# Constructor arguments that the toolkit sets itself (from TrainConfig fields or the built env).
_MANAGED_ALGO_ARGS = {"self", "policy", "env", "n_steps", "seed", "device", "verbose", "tensorboard_log",
                      "policy_kwargs", "_init_setup_model",
                      "cost_key", "vlm_cost",  # PPOLag's, set from the method
                      "cost_limit",  # CPO's and P3O's: the TrainConfig field / the method's cost_limit
                      "cost_window",  # CPO's: the TrainConfig field (the callback's too)
                      "focops_lam", "focops_eta", "p3o_kappa"}  # the methods' hyperparameters (--hyper)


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
                             + (f"; use the TrainConfig field {key!r} ({option_place(key)}) instead"
                                if key in ("n_steps", "seed", "device", "cost_window")
                                else f"; it is a hyperparameter of the method: set {option_label(key, 'hyper')}"
                                if any(key in keys for keys in _METHOD_HYPER_ARGS.values()) and key != "cost_limit"
                                else " and cannot be overridden"))
        if key not in allowed:
            raise ValueError(f"algo_kwargs: {key!r} is not an argument of SB3's {model}; "
                             f"its arguments are {sorted(allowed)}")
    for key, param in allowed.items():
        if key in kwargs or param.default is inspect.Parameter.empty:
            continue
        if key == "batch_size" and algo in _MINIBATCH_ALGOS:  # CPO: the critics' minibatch
            kwargs[key] = max(d for d in range(1, 65) if cfg.steps_per_epoch % d == 0)
        elif _jsonable(param.default):
            kwargs[key] = list(param.default) if isinstance(param.default, tuple) else param.default
    for key, value in kwargs.items():
        if not _jsonable(value):
            raise ValueError(f"algo_kwargs: {key!r} = {value!r} cannot be saved in config.json; "
                             f"pass numbers, strings, lists or mappings")
    check_algorithm_arguments(cfg, kwargs, _model_classes(algo, critic))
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
        if algo not in ("ppo", "a2c", *PPOLAG_ALGOS):
            raise ValueError(f"critic_lr is for the on-policy actor-critics (ppo, a2c, focops, cup, p3o), whose actor and critic share "
                             f"one optimizer; {algo} has its own critic optimizer: set learning_rate instead")
        if not _positive(cfg.critic_lr):
            raise ValueError(f"{option_label('critic_lr')} must be a number > 0, got {cfg.critic_lr!r}")


# --------------------------------------------------------------------------- argument ranges


def _number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


def _integer(v: Any) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _positive(v: Any) -> bool:
    return _number(v) and v > 0


def _nonnegative(v: Any) -> bool:
    return _number(v) and v >= 0


def _unit(v: Any) -> bool:
    return _number(v) and 0 <= v <= 1


def _at_least(n: int) -> Callable[[Any], bool]:
    return lambda v: _integer(v) and v >= n


def _optional(check: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda v: v is None or check(v)


def _boolean(v: Any) -> bool:
    return isinstance(v, bool)


def _train_freq(v: Any) -> bool:
    if isinstance(v, (list, tuple)):
        return len(v) == 2 and _at_least(1)(v[0]) and v[1] in ("step", "episode")
    return _at_least(1)(v)


def _sac_ent_coef(v: Any) -> bool:
    if isinstance(v, str):
        if v == "auto":
            return True
        head, _, init = v.partition("_")
        try:
            return head == "auto" and math.isfinite(float(init)) and float(init) > 0
        except ValueError:
            return False
    return _positive(v)


#: The valid range of each SB3 constructor argument, as SB3 reads it (its docs and asserts):
#: (check, the range in words). Arguments an algorithm class checks itself (``check_arguments``
#: of ``PPOLag`` and ``CPO``) are left to it.
ARGUMENT_RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "learning_rate": (_positive, "a number > 0"),
    "gamma": (_unit, "in [0, 1]"),
    "gae_lambda": (_unit, "in [0, 1]"),
    "clip_range": (_positive, "a number > 0"),
    "clip_range_vf": (_optional(_positive), "a number > 0, or None (no value-function clipping)"),
    "ent_coef": (_nonnegative, "a number >= 0"),
    "vf_coef": (_nonnegative, "a number >= 0"),
    "max_grad_norm": (_positive, "a number > 0"),
    "n_epochs": (_at_least(1), "an integer >= 1"),
    "batch_size": (_at_least(1), "an integer >= 1"),
    "target_kl": (_optional(_positive), "a number > 0, or None (no early stop)"),
    "rms_prop_eps": (_positive, "a number > 0"),
    "stats_window_size": (_at_least(1), "an integer >= 1"),
    "sde_sample_freq": (lambda v: _integer(v) and (v == -1 or v >= 1),
                        "-1 (a new noise matrix only at the start of each rollout) or an integer >= 1"),
    "normalize_advantage": (_boolean, "true or false"),
    "use_sde": (_boolean, "true or false"),
    "use_rms_prop": (_boolean, "true or false"),
    "optimize_memory_usage": (_boolean, "true or false"),
    "use_sde_at_warmup": (_boolean, "true or false"),
    "buffer_size": (_at_least(1), "an integer >= 1"),
    "learning_starts": (_at_least(0), "an integer >= 0"),
    "tau": (lambda v: _number(v) and 0 < v <= 1, "in (0, 1] (1: copy the critic into its target each update)"),
    "train_freq": (_train_freq, "an integer >= 1, or [n, 'step'] / [n, 'episode'] with n >= 1"),
    "gradient_steps": (lambda v: _integer(v) and (v == -1 or v >= 1),
                       "an integer >= 1, or -1 (as many gradient steps as env steps collected)"),
    "target_update_interval": (_at_least(1), "an integer >= 1"),
    "policy_delay": (_at_least(1), "an integer >= 1"),
    "target_policy_noise": (_nonnegative, "a number >= 0"),
    "target_noise_clip": (_nonnegative, "a number >= 0"),
}

#: Where an algorithm reads an argument differently from ``ARGUMENT_RANGES``.
_ALGO_ARGUMENT_RANGES: dict[str, dict[str, tuple[Callable[[Any], bool], str]]] = {
    "sac": {"ent_coef": (_sac_ent_coef, "a number > 0, 'auto', or 'auto_<initial value>' such as 'auto_0.1'"),
            "target_entropy": (lambda v: v == "auto" or _number(v), "'auto' or a number")},
}

#: The algorithms that train on minibatches of the rollout (``batch_size``): PPO's policy and
#: critic, CPO's critics.
_MINIBATCH_ALGOS = ("ppo", "cpo", *PPOLAG_ALGOS)


def check_algorithm_arguments(cfg: Any, kwargs: Mapping[str, Any], classes: list[type]) -> None:
    """Refuse an algorithm argument outside the range SB3 (or the class) reads it in, naming its flag.

    Each value is checked by the model class's own ``check_arguments`` where it has one
    (``PPOLag``, ``CPO``), else against ``ARGUMENT_RANGES``; then what depends on the rollout
    size ``cfg.steps_per_epoch`` (= ``n_steps`` x ``n_envs``): a minibatch no larger than the
    rollout, and more than one sample wherever advantages are normalized.

    Example:
        >>> cfg = TrainConfig(env="CartPole-v1", method="ppo", gamma=1.5)  # doctest: +SKIP
        Traceback (most recent call last):
        ...
        ValueError: gamma (--gamma) must be in [0, 1], got 1.5
    """
    label = lambda key: option_label(key, "algo")  # noqa: E731
    checked: set[str] = set()
    for cls in classes:
        own = getattr(cls, "check_arguments", None)
        if own is not None:
            checked |= set(own(kwargs, label=label))
    ranges = {**ARGUMENT_RANGES, **_ALGO_ARGUMENT_RANGES.get(cfg.algo, {})}
    for key, value in kwargs.items():
        if key in checked or key not in ranges:
            continue
        check, valid = ranges[key]
        if not check(value):
            raise ValueError(f"{label(key)} must be {valid}, got {value!r}")
    rollout = f"steps_per_epoch (--steps-per-epoch) = n_steps {cfg.n_steps} x n_envs {cfg.n_envs} = {cfg.steps_per_epoch}"
    batch = kwargs.get("batch_size")
    if cfg.algo in _MINIBATCH_ALGOS and isinstance(batch, int) and batch > cfg.steps_per_epoch:
        raise ValueError(f"{label('batch_size')} must be at most the rollout, {rollout}, got {batch} (SB3 would "
                         f"train on one truncated minibatch); lower --batch-size or raise --n-steps")
    if kwargs.get("normalize_advantage") is True:
        if cfg.algo == "ppo" and batch == 1:
            raise ValueError(f"{label('batch_size')} must be > 1 while normalize_advantage is true (one sample has no "
                             f"spread to normalize by), got 1; raise --batch-size or set normalize_advantage: false")
        if cfg.steps_per_epoch < 2:
            raise ValueError(f"normalize_advantage needs a rollout of 2 steps or more (one sample has no spread to "
                             f"normalize by), but {rollout}; raise --n-steps or set normalize_advantage: false")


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
