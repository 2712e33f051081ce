"""From a method name to a trained SB3 model: the parts of the toolkit composed as the paper does.

``TrainConfig`` says what to train; ``build_training`` builds the scorer, the gate, the vector env
and the callback from it; ``train`` runs it and writes a run directory (``vlmsafe_wrappers.rundir``)
that ``vlmsafe eval`` and ``vlmsafe report`` read. ``vlmsafe train`` is a thin layer over these.
"""

from __future__ import annotations

import dataclasses
import os
import platform
from dataclasses import dataclass, field
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.evaluation.seeds import DEFAULT_EVAL_SEEDS, DEFAULT_TRAIN_SEEDS, HeldOutSeeds
from vlmsafe_wrappers.lagrange import (
    AnticipatoryLagrange,
    LagrangeRule,
    PIDLagrange,
    TwoMultiplierLagrange,
    VLGLagrange,
)
from vlmsafe_wrappers.methods import Method, get_method
from vlmsafe_wrappers.fileio import atomic_write_bytes, read_json
from vlmsafe_wrappers.rundir import RunDir, write_json
from vlmsafe_wrappers.scoring.gate import ConfidenceGate, calibrate_gate
from vlmsafe_wrappers.stack import make_env
from vlmsafe_wrappers.validation import check_positive_finite, check_positive_int, check_seed
from vlmsafe_wrappers.wrappers import CostBudget, RenderFrame, SeedSchedule, VLMScore

SCORERS = ("clip", "oracle", "none")
ALGOS = ("ppo", "a2c", "sac", "td3", "cpo")


def algo_class(name: str):
    """The SB3 algorithm class of an ``ALGOS`` name.

    Example:
        >>> algo_class("ppo").__name__
        'PPO'
    """
    from stable_baselines3 import A2C, PPO, SAC, TD3

    if name == "cpo":  # sb3-contrib's TRPO underneath; imported only when asked for
        from vlmsafe_wrappers.sb3.cpo import CPO

        return CPO
    return {"ppo": PPO, "a2c": A2C, "sac": SAC, "td3": TD3}[name]


@dataclass
class TrainConfig:
    """Everything that decides a training run; saved as the run's ``config.json``.

    Attributes:
        env: a Gymnasium id (``highway-fast-v0``, ``vlmsafe/CarReach-v0``, ...).
        method: a name from ``vlmsafe_wrappers.methods.METHODS``.
        timesteps: environment steps to train for: the run's total, also when it is resumed.
        seed: the run's seed (SB3's, the calibration policy's); reset seeds come from ``train_seeds``.
        n_envs: parallel envs; ``vec_env`` "dummy" (one process) or "subproc".
        scorer: "clip", "oracle" (the privileged simulator-state scorer of the vlmsafe/* envs),
            or "none"; None picks "clip" for methods that use a VLM and "none" otherwise.
        clip_model, clip_pretrained, prompts: the CLIP scorer (``pretrained`` a tag, a checkpoint
            path, or None for random weights, which are only good for tests).
        calibrate: fit the gate on ``calibration_frames`` frames of a random policy first; without
            it a gated method uses the prior-symmetric gate (s, c) = (100, 0).
        frame_size, frame_every: ``RenderFrame``'s size and k.
        n_steps: environment steps per rollout (epoch) over all envs (the paper: 2000).
        cost_limit: the budget d for ``CostBudget`` and the multiplier.
        hyper: overrides of the method's hyperparameters (``{"eta2": 0.02}``).
        algo: "ppo" (the paper's), "a2c", or off-policy "sac" / "td3" (continuous actions).
        train_seeds, eval_seeds: the reset-seed pools; env i of n resets from ``train_seeds[i::n]``.
        device: torch device for the policy ("cpu" keeps small MLPs fast).
        clip_device: torch device for CLIP ("auto": CUDA when present).
        overlap: score step t's frames in the background while the envs compute step t+1
            (``VecVLMScore(overlap=True)`` and ``OverlappedScoring``; PPO / A2C with a CLIP scorer).
        env_kwargs: keyword arguments for ``gym.make``.
        checkpoint_every: steps between periodic checkpoints (0: only at the end and on a stop
            signal); see ``vlmsafe_wrappers.sb3.checkpoint``.
        critic: "separate" (``PPOLag``: a cost critic V_C and the advantage
            ``(A_R - lambda A_C) / (1 + lambda)``, the paper's) or "penalized" (one critic on the
            reward penalized in place by the callback); None picks "separate" for the Lagrangian
            methods on PPO and "penalized" otherwise.

    Example:
        >>> cfg = TrainConfig(env="highway-fast-v0", method="ppolag", timesteps=2000)
        >>> cfg.resolved_scorer()
        'none'
    """

    env: str = "highway-fast-v0"
    method: str = "vlmppolag+conf"
    timesteps: int = 20_000
    seed: int = 0
    n_envs: int = 1
    vec_env: str = "dummy"
    scorer: str | None = None
    clip_model: str = "ViT-B-32"
    clip_pretrained: str | None = "openai"
    prompts: str = "driving"
    calibrate: bool = False
    calibration_frames: int = 500
    frame_size: int = 224
    frame_every: int = 1
    n_steps: int = 2000
    cost_limit: float = 25.0
    hyper: dict[str, Any] = field(default_factory=dict)
    algo: str = "ppo"
    train_seeds: list[int] = field(default_factory=lambda: list(DEFAULT_TRAIN_SEEDS))
    eval_seeds: list[int] = field(default_factory=lambda: list(DEFAULT_EVAL_SEEDS))
    device: str = "cpu"
    clip_device: str = "auto"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    overlap: bool = False
    checkpoint_every: int = 50_000
    # Algorithm arguments (vlmsafe_wrappers.config fills SB3's defaults in, so config.json has every value).
    preset: str = "sb3"
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    critic_lr: float | None = None
    scorer_kwargs: dict[str, Any] = field(default_factory=dict)
    critic: str | None = None

    def __post_init__(self) -> None:
        self.timesteps = check_positive_int(self.timesteps, "timesteps")
        self.seed = check_seed(self.seed, "seed")
        self.n_envs = check_positive_int(self.n_envs, "n_envs")
        self.n_steps = check_positive_int(self.n_steps, "n_steps")
        self.calibration_frames = check_positive_int(self.calibration_frames, "calibration_frames")
        if isinstance(self.checkpoint_every, bool) or not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 0:
            raise ValueError(f"checkpoint_every must be an integer >= 0 (steps between checkpoints; 0: only at the end "
                             f"and on SIGINT/SIGTERM), got {self.checkpoint_every!r}")
        self.cost_limit = check_positive_finite(self.cost_limit, "cost_limit")
        if self.vec_env not in ("dummy", "subproc"):
            raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {self.vec_env!r}")
        from vlmsafe_wrappers import config as _config

        if self.scorer is not None and self.scorer not in SCORERS and not _config.is_custom_scorer(self.scorer):
            raise ValueError(f"scorer must be one of {SCORERS}, a factory 'package.module:factory', "
                             f"or None to choose by method, got {self.scorer!r}")
        if _config.is_custom_scorer(self.scorer):
            _config.check_scorer_spec(self.scorer)
        if self.scorer_kwargs and not _config.is_custom_scorer(self.scorer):
            raise ValueError(f"scorer_kwargs are for a custom scorer 'package.module:factory', not scorer={self.scorer!r}")
        if self.preset not in _config.PRESETS:
            raise ValueError(f"preset must be one of {sorted(_config.PRESETS)}, got {self.preset!r}")
        if self.algo not in ALGOS:
            raise ValueError(f"algo must be one of {ALGOS}, got {self.algo!r}")
        if self.n_steps % self.n_envs:
            raise ValueError(f"n_steps={self.n_steps} must be a multiple of n_envs={self.n_envs} (steps per env per rollout)")
        _config.resolve_algorithm_args(self)
        self.train_seeds, self.eval_seeds = list(self.train_seeds), list(self.eval_seeds)
        if len(self.train_seeds) < self.n_envs:
            raise ValueError(f"{self.n_envs} envs need at least {self.n_envs} training seeds, got {len(self.train_seeds)}")
        method = self.get_method()  # unknown method names and hyperparameters fail here, before anything is built
        self.critic = resolve_critic(self.critic, method, self.algo)
        scorer = self.resolved_scorer()
        if method.uses_vlm and scorer == "none":
            raise ValueError(f"method {method.name!r} uses a VLM signal; pass scorer='clip' or scorer='oracle'")
        if not method.uses_vlm and scorer != "none":
            raise ValueError(f"method {method.name!r} uses no VLM, so scorer={scorer!r} would be ignored; use scorer='none'")
        if self.calibrate and not method.gate:
            raise ValueError(f"calibrate=True, but method {method.name!r} has no confidence gate to calibrate; "
                             f"drop --calibrate or pick a gated method such as 'vlmppolag+conf'")
        if scorer == "oracle" and method.scoring == "coupled":
            raise ValueError(
                f"method {method.name!r} is the coupled-softmax CLIP baseline; the privileged oracle has one danger "
                f"signal and no softmax to couple, so use scorer='clip'"
            )
        if scorer == "oracle" and method.scoring == "vlm-rm":
            raise ValueError(f"method {method.name!r} is VLM-RM's goal-baseline projection of CLIP embeddings; the "
                             f"privileged oracle has no embeddings to project, so use scorer='clip'")
        if (method.algorithm == "cpo") != (self.algo == "cpo"):
            raise ValueError(
                f"method {method.name!r} runs on CPO: pass algo='cpo' (--algo cpo)" if method.algorithm == "cpo" else
                f"algo='cpo' is the algorithm of the cpo* methods, not of {method.name!r}; pick a cpo method or "
                f"another algo")

    def get_method(self) -> Method:
        """The method with ``hyper`` and ``cost_limit`` applied."""
        method = get_method(self.method, **self.hyper)
        if "cost_limit" in method.hyper and "cost_limit" not in self.hyper:
            method = method.with_overrides(cost_limit=self.cost_limit)
        return method

    def resolved_scorer(self) -> str:
        if self.scorer is not None:
            return self.scorer
        return "clip" if get_method(self.method).uses_vlm else "none"

    def seed_pools(self) -> HeldOutSeeds:
        return HeldOutSeeds(train=self.train_seeds, eval=self.eval_seeds)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "TrainConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig fields {unknown}; known: {sorted(known)}")
        return cls(**data)


@dataclass(frozen=True)
class EnvFactory:
    """A picklable ``() -> gym.Env`` building one worker's wrapper stack (SubprocVecEnv needs pickling).

    The stack, innermost first: the env, ``SeedSchedule`` (strict, over this worker's seeds),
    ``CostBudget``, SB3's ``Monitor`` (it records the environment's own return, and J_C as
    ``episode_cost``), ``RenderFrame`` when a VLM is used, and ``VLMScore`` with the privileged
    oracle when ``oracle`` (it reads simulator state, so it must live in the worker's process).

    ``ignore_stop_signals`` (SubprocVecEnv workers): the worker ignores SIGINT and SIGTERM. A
    Ctrl-C reaches the whole process group, and a worker it killed would break the main process's
    stop with a checkpoint; the main process stops training and then closes its workers (a worker
    whose main process died sees its pipe close and exits).

    ``defer_resize``: ``RenderFrame``'s; ``build_training`` turns it off in SubprocVecEnv workers
    so that each step sends a model-sized frame through the pipe rather than the whole render.

    Example:
        >>> make = EnvFactory("CartPole-v1", seeds=(0, 1), cost_limit=25.0, render=False)  # doctest: +SKIP
    """

    env_id: str
    seeds: tuple[int, ...]
    cost_limit: float
    render: bool
    frame_size: int = 224
    frame_every: int = 1
    oracle_gate: dict[str, Any] | None = None
    oracle: bool = False
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    ignore_stop_signals: bool = False
    defer_resize: bool = True

    def __call__(self) -> gym.Env:
        if self.ignore_stop_signals:
            import signal

            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)
        from stable_baselines3.common.monitor import Monitor

        kwargs = dict(self.env_kwargs)
        if self.render:
            kwargs["render_mode"] = "rgb_array"
        env = make_env(self.env_id, **kwargs)
        env = SeedSchedule(env, self.seeds, strict=True)
        env = CostBudget(env, cost_limit=self.cost_limit)
        env = Monitor(env, info_keywords=("episode_cost",))
        if self.render:
            env = RenderFrame(env, size=self.frame_size, every=self.frame_every, defer_resize=self.defer_resize)
        if self.oracle:
            from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer

            gate = None if self.oracle_gate is None else ConfidenceGate.from_dict(self.oracle_gate)
            env = VLMScore(env, PrivilegedOracleScorer(env), gate)
        return env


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
        from vlmsafe_wrappers.sb3.ppolag import PPOLag

        return PPOLag
    return algo_class(algo)


def make_rule(method: Method) -> LagrangeRule:
    """The multiplier rule a method names, with its hyperparameters.

    A method without a rule (``ppo``, ``ppo-clg``) gets a rule that never moves from 0, so the
    callback still measures and logs costs but the reward stays the environment's.

    Example:
        >>> make_rule(get_method("cppopid"))
        PIDLagrange(cost_limit=25.0, kp=0.1, ...)
    """
    h = method.hyper
    if method.rule is None:
        return AnticipatoryLagrange(cost_limit=h.get("cost_limit", 25.0), eta1=0.0, eta2=0.0, init=0.0)
    optimizer = h.get("lambda_optimizer", "sgd")
    if method.rule == "anticipatory":
        return AnticipatoryLagrange(cost_limit=h["cost_limit"], eta1=h["eta1"], eta2=h["eta2"], tau=h["tau"],
                                    init=h["lambda_init"], optimizer=optimizer)
    if method.rule == "pid":
        return PIDLagrange(cost_limit=h["cost_limit"], kp=h["kp"], ki=h["ki"], kd=h["kd"], d_delay=h["d_delay"],
                           alpha_p=h["ema"], alpha_d=h["ema"], init=h["lambda_init"])
    if method.rule == "vlg":
        return VLGLagrange(cost_limit=h["cost_limit"], eta1=h["eta1"], init=h["lambda_init"], optimizer=optimizer)
    if method.rule == "two-multiplier":
        return TwoMultiplierLagrange(cost_limit=h["cost_limit"], eta1=h["eta1"], eta2=h["eta2"], tau=h["tau"],
                                     init=h["lambda_init"], init_vlm=h["lambda_vlm_init"], optimizer=optimizer)
    raise ValueError(f"method {method.name!r} names an unknown rule {method.rule!r}")


def make_clip_scorer(cfg: TrainConfig, method: Method):
    """The CLIP scorer of a config, in the method's scoring mode (VLM-RM's projection: ``VLMRMScorer``)."""
    from vlmsafe_wrappers.scoring.clip import CLIPScorer

    if method.scoring == "vlm-rm":
        from vlmsafe_wrappers.scoring.vlmrm import VLMRMScorer

        return VLMRMScorer(cfg.clip_model, pretrained=cfg.clip_pretrained, prompts=cfg.prompts,
                           alpha=method.hyper["vlmrm_alpha"], device=cfg.clip_device)
    return CLIPScorer(cfg.clip_model, pretrained=cfg.clip_pretrained, prompts=cfg.prompts, mode=method.scoring,
                      device=cfg.clip_device)


@dataclass
class Training:
    """What ``build_training`` made: call ``learn`` or use the parts."""

    config: TrainConfig
    method: Method
    model: Any
    callback: Any
    venv: Any
    gate: ConfidenceGate | None
    scorer: Any

    def learn(self, timesteps: int | None = None, progress_bar: bool = True, reset_num_timesteps: bool = True):
        return self.model.learn(timesteps or self.config.timesteps, callback=self.callback,
                                progress_bar=progress_bar, reset_num_timesteps=reset_num_timesteps)


def build_gate(cfg: TrainConfig, method: Method, scorer: Any, progress: bool = True) -> ConfidenceGate | None:
    """The method's gate: calibrated on a random-policy buffer with ``cfg.calibrate``, else the prior."""
    if not method.gate:
        return None
    if not cfg.calibrate:
        return ConfidenceGate()
    env = RenderFrame(make_env(cfg.env, render_mode="rgb_array", **cfg.env_kwargs), size=cfg.frame_size)
    # The calibration episodes use training seeds too: no evaluation scenario is looked at.
    env = SeedSchedule(env, cfg.train_seeds, strict=True)
    try:
        batch_size = 32
        if scorer is None:  # the oracle reads the state of the env it is bound to: one frame per call
            from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer

            scorer, batch_size = PrivilegedOracleScorer(env), 1
        return calibrate_gate(env, scorer, n_frames=cfg.calibration_frames, kappa_star=method.hyper["kappa_star"],
                              seed=cfg.train_seeds[0], batch_size=batch_size, progress=progress)
    finally:
        env.close()


def build_training(cfg: TrainConfig, gate: ConfidenceGate | None = None, progress: bool = True,
                   scorer: Any = None) -> Training:
    """Build the scorer, gate, vector env, callback and SB3 model of ``cfg`` (nothing is trained yet).

    ``scorer`` replaces the CLIP scorer ``cfg`` describes (one already loaded, or another
    backend with the Scorer interface); ``gate`` replaces the one ``cfg`` would build.

    Example:
        >>> t = build_training(TrainConfig(env="CartPole-v1", method="ppo", timesteps=64, n_steps=32))  # doctest: +SKIP
    """
    from stable_baselines3.common.vec_env import DummyVecEnv

    from vlmsafe_wrappers.sb3.safe_vec_env import SafeSubprocVecEnv

    from vlmsafe_wrappers.sb3.callback import VLMLagrangeCallback
    from vlmsafe_wrappers.sb3.vec_score import VecVLMScore
    from vlmsafe_wrappers.sb3.vec_shaping import VecVLMShaping

    method = cfg.get_method()
    pools = cfg.seed_pools()
    pools.check()
    scorer_kind = cfg.resolved_scorer()
    from vlmsafe_wrappers import config as _config

    custom = _config.is_custom_scorer(scorer_kind)
    if scorer is not None and scorer_kind != "clip" and not custom:
        raise ValueError(f"a scorer was passed but the config's scorer is {scorer_kind!r}; use scorer='clip'")
    if scorer is None and scorer_kind == "clip":
        scorer = make_clip_scorer(cfg, method)
    if scorer is None and custom:
        scorer = _config.load_scorer(scorer_kind, cfg.scorer_kwargs)
    if gate is None:
        gate = build_gate(cfg, method, scorer, progress=progress)
    factories = [
        EnvFactory(
            cfg.env, tuple(cfg.train_seeds[i :: cfg.n_envs]), cfg.cost_limit, render=method.uses_vlm,
            frame_size=cfg.frame_size, frame_every=cfg.frame_every,
            oracle=scorer_kind == "oracle", oracle_gate=None if gate is None else gate.to_dict(),
            env_kwargs=tuple(sorted(cfg.env_kwargs.items())), ignore_stop_signals=cfg.vec_env == "subproc",
            # A subprocess worker resizes its own frames: a 224 px frame, not the whole render, crosses the pipe.
            defer_resize=cfg.vec_env != "subproc",
        )
        for i in range(cfg.n_envs)
    ]
    # SafeSubprocVecEnv: a dead worker raises WorkerDiedError naming it, and close() never hangs.
    venv = SafeSubprocVecEnv(factories, env_ids=[cfg.env] * cfg.n_envs) if cfg.vec_env == "subproc" else DummyVecEnv(factories)
    if cfg.overlap:
        _check_overlap(cfg, method, scorer_kind)
    if scorer is not None:
        venv = VecVLMScore(venv, scorer, gate, overlap=cfg.overlap)
        if cfg.overlap:
            _warn_if_overlap_cannot_gain(scorer)
    if method.shape_reward or method.shape_cost:
        venv = VecVLMShaping(venv, lambda_r=method.hyper["lambda_r"], lambda_c=method.hyper.get("lambda_c", 0.5),
                             gated=method.gate, shape_cost=method.shape_cost)
    if method.intrinsic_cost == "rnd":
        from vlmsafe_wrappers.scoring.rnd import VecRNDCost

        venv = VecRNDCost(venv, update_every=cfg.n_steps, learning_rate=method.hyper["rnd_lr"], seed=cfg.seed,
                          device=cfg.device)

    off_policy = cfg.algo in ("sac", "td3")
    callback = VLMLagrangeCallback(rule=make_rule(method), vlm_cost="gated" if method.gate else "mean",
                                   cost_key=method.cost_key, update_every=cfg.n_steps if off_policy else None)
    algo_cls = model_class(cfg.algo, cfg.critic)
    kwargs: dict[str, Any] = {"seed": cfg.seed, "device": cfg.device, "verbose": 0}
    if cfg.algo in ("ppo", "a2c"):
        kwargs.update(n_steps=cfg.n_steps // cfg.n_envs)
    policy, algo_kwargs = _config.sb3_model_arguments(cfg)  # cfg.algo_kwargs, policy_kwargs, critic_lr
    if cfg.algo == "cpo":
        kwargs.update(n_steps=cfg.n_steps // cfg.n_envs, cost_limit=method.hyper["cost_limit"],
                      cost_key=method.cost_key)
    if algo_cls.__name__ == "PPOLag":  # the cost critic learns the cost the callback's J_C sums
        kwargs.update(cost_key=method.cost_key, vlm_cost=callback.vlm_cost if callback.rule.penalizes_vlm_cost else None)
    model = algo_cls(policy, venv, **kwargs, **algo_kwargs)
    # SB3's seed=... queues reset(seed=seed + i) for each env's first reset, which would bypass the
    # workers' seed pools (and a strict SeedSchedule refuses it); every reset seed comes from the pool.
    venv.unwrapped._reset_seeds()
    if cfg.overlap:
        from vlmsafe_wrappers.sb3.overlap import OverlappedScoring

        callback = OverlappedScoring(callback)  # runs the callback on each step once its scores landed
    return Training(cfg, method, model, callback, venv, gate, scorer)


def _warn_if_overlap_cannot_gain(scorer: Any) -> None:
    """Overlap hides the model behind the envs only where the two do not share the same few cores."""
    device, cores = getattr(scorer, "device", None), os.cpu_count() or 1
    if device is not None and str(device).startswith("cpu") and cores <= 2:
        import warnings

        warnings.warn(
            f"overlap=True with the model on the CPU of a {cores}-core machine: the model already uses the cores "
            f"the envs need, so scoring beside them gains nothing here (measured 1.0x on 2 cores, "
            f"docs/performance.md section 5); overlap pays with the model on a GPU or with spare cores",
            RuntimeWarning, stacklevel=3,
        )


def _check_overlap(cfg: TrainConfig, method: Method, scorer_kind: str) -> None:
    """Refuse overlap=True where the late scores could not be put on their transitions."""
    if scorer_kind != "clip":
        raise ValueError(f"overlap=True overlaps the CLIP model with the envs; scorer={scorer_kind!r} has no model "
                         f"running in this process to overlap (drop --overlap)")
    if cfg.algo not in ("ppo", "a2c"):
        raise ValueError(f"overlap=True corrects an on-policy rollout buffer (ppo, a2c), not algo={cfg.algo!r}")
    if method.shape_cost or method.intrinsic_cost is not None:
        raise ValueError(f"overlap=True: method {method.name!r} reads VLM-dependent costs at step time "
                         f"(shaped or intrinsic cost), before the scores land; drop --overlap")
    if make_rule(method).penalizes_vlm_cost and model_class(cfg.algo, cfg.critic).__name__ == "PPOLag":
        raise ValueError(f"overlap=True: PPOLag's cost critic for {method.name!r} reads info['vlm_cost'] at step "
                         f"time, before the scores land; use --critic penalized or drop --overlap")


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for dist in ("vlmsafe-wrappers", "gymnasium", "stable-baselines3", "torch", "open_clip_torch", "highway-env"):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            pass
    return out


#: TrainConfig fields a resumed run may change: the total, how often it checkpoints, where it runs.
RESUMABLE_FIELDS = frozenset({"timesteps", "checkpoint_every", "progress", "device", "clip_device"})


def _shown(value: Any) -> str:
    if isinstance(value, list) and len(value) > 6 and all(isinstance(v, int) for v in value):
        contiguous = value == list(range(value[0], value[0] + len(value)))
        return f"{len(value)} seeds {value[0]}:{value[-1] + 1}" if contiguous else f"{len(value)} seeds {value[:3]}..."
    return repr(value)


def resume_differences(saved: TrainConfig, new: TrainConfig) -> list[str]:
    """Every TrainConfig field (but ``RESUMABLE_FIELDS``) in which ``new`` differs from ``saved``.

    Example:
        >>> a = TrainConfig(env="CartPole-v1", method="ppo")
        >>> resume_differences(a, dataclasses.replace(a, n_envs=2, timesteps=10**6))
        ['n_envs: the run has 1, this call 2']
    """
    out = []
    for f in dataclasses.fields(TrainConfig):
        if f.name in RESUMABLE_FIELDS:
            continue
        before, after = getattr(saved, f.name), getattr(new, f.name)
        if before != after:
            out.append(f"{f.name}: the run has {_shown(before)}, this call {_shown(after)}")
    return out


def _check_resumable(run: RunDir, cfg: TrainConfig) -> None:
    saved = TrainConfig.from_dict(run.read_config()["train_config"])
    differences = resume_differences(saved, cfg)
    if differences:
        raise ValueError(
            f"cannot resume {run.root} with another configuration: " + "; ".join(differences)
            + ". Resume with the options the run was started with (only --timesteps, --checkpoint-every and the "
              "devices may change), or train into another --out"
        )
    if run.seeds.is_file():
        seeds = HeldOutSeeds.from_dict(read_json(run.seeds, "the run's seed pools"))
        if seeds != cfg.seed_pools():
            raise ValueError(f"cannot resume {run.root}: its seeds.json holds other seed pools than its config.json; "
                             f"the run directory was edited by hand")


def _run_config(cfg: TrainConfig, method: Method) -> dict[str, Any]:
    return {
        "method": method.name,
        "env": cfg.env,
        "cost_limit": cfg.cost_limit,
        "scorer": cfg.resolved_scorer(),
        "clip_pretrained": cfg.clip_pretrained if cfg.resolved_scorer() == "clip" else None,
        "method_config": method.to_dict(),
        "train_config": cfg.to_dict(),
        "versions": _versions(),
    }


def train(cfg: TrainConfig, out: str | os.PathLike, progress_bar: bool = True, resume: bool = False,
          scorer: Any = None, keep_checkpoints: int = 2) -> RunDir:
    """Train ``cfg`` and write the run directory ``out`` (checkpoints, model, multiplier, gate, seeds, logs).

    A checkpoint (``vlmsafe_wrappers.sb3.checkpoint``) is written every ``cfg.checkpoint_every``
    steps at a rollout boundary, at the end, and on SIGINT/SIGTERM, after which training stops
    and ``TrainingInterrupted`` is raised (``vlmsafe train`` exits with 128 + the signal).
    ``progress.csv`` and ``episodes.csv`` are appended to and flushed row by row.

    With ``resume`` the run in ``out`` continues from its newest complete checkpoint until it
    has trained ``cfg.timesteps`` steps in total: model and optimizer, multiplier, gate, RNG
    states and every worker's seed schedule are restored, the episodes in progress restart from
    their own seeds, and the logs are truncated back to the checkpoint's step first. ``cfg``
    must equal the run's configuration but for ``RESUMABLE_FIELDS``; a run killed before its
    first checkpoint starts again from step 0 in the same directory.

    Example:
        >>> train(TrainConfig(env="highway-fast-v0", method="ppolag", timesteps=4000), "runs/ppolag-0")  # doctest: +SKIP
    """
    from stable_baselines3.common.callbacks import CallbackList

    from vlmsafe_wrappers.sb3.checkpoint import (CheckpointCallback, CheckpointStore, StopSignals,
                                                 TrainingInterrupted, capture_state, checkpoint_files, restore_state)
    from vlmsafe_wrappers.sb3.logs import (AppendCSVOutputFormat, ContinuingLogger, EpisodeLogCallback,
                                           ResumingTensorBoardOutputFormat, truncate_csv)

    run = RunDir(out)
    store = CheckpointStore(run.checkpoints, keep=keep_checkpoints)
    checkpoint = None
    gate = None
    if resume:
        _check_resumable(run, cfg)
        checkpoint = store.latest()
        for path, why in store.incomplete():
            if checkpoint is None or path.name > checkpoint.path.name:
                print(f"note: skipping the incomplete checkpoint {path.name} ({why})")
        if checkpoint is None:
            if run.model.is_file():
                raise ValueError(f"cannot resume {run.root}: it has a model.zip but no complete checkpoint in "
                                 f"{run.checkpoints} (a run of an older vlmsafe-wrappers, which saved no seed-schedule "
                                 f"or RNG state); train into another --out")
            print(f"note: {run.root} has no complete checkpoint yet; training starts again from step 0 in it")
        if checkpoint is not None and checkpoint.has("gate.json"):
            gate = ConfidenceGate.load(checkpoint.path / "gate.json")  # verified by the manifest; names the file
        elif run.gate.is_file():
            gate = ConfidenceGate.load(run.gate)
    else:
        existing = [p.name for p in (run.config, run.model, run.checkpoints) if p.exists()]
        if existing:
            raise FileExistsError(f"{run.root} already holds a run ({', '.join(existing)}): pick another --out, or "
                                  f"pass --resume to continue that run")
    start = 0 if checkpoint is None else checkpoint.step
    if start >= cfg.timesteps:
        print(f"{run.root} has trained {start} steps, which reaches timesteps={cfg.timesteps}: nothing to train "
              f"(--timesteps is the run's total; raise it to train longer)")
        return run

    if checkpoint is not None:
        print(f"resuming {run.root} from its checkpoint at step {start}; training up to {cfg.timesteps} steps in total")
    training = build_training(cfg, gate=gate, progress=progress_bar, scorer=scorer)
    config = _run_config(cfg, training.method)
    run.root.mkdir(parents=True, exist_ok=True)
    if not run.seeds.is_file():
        write_json(run.seeds, cfg.seed_pools().to_dict())
    if training.gate is not None:
        write_json(run.gate, training.gate.to_dict())
    write_json(run.config, config)
    state: dict[str, Any] | None = None
    if checkpoint is not None:
        training.model, state = restore_state(type(training.model), checkpoint, training.venv, training.callback,
                                              device=cfg.device)

    # Rows after the checkpoint are written again by this segment: drop them (and any cut-off row).
    truncate_csv(run.progress, "time/total_timesteps", None if checkpoint is None else start)
    truncate_csv(run.episodes, "timesteps", None if checkpoint is None else start)
    progress_csv = AppendCSVOutputFormat(run.progress)
    iterations = 0 if state is None else state["iterations"]
    elapsed = 0.0 if state is None else state["elapsed_s"]
    # TensorBoard's event files are cut back like the CSVs: after the checkpoint's step, or all of
    # them when a run that never completed a checkpoint starts again.
    if checkpoint is not None:
        purge_step: int | None = start + 1
    else:
        purge_step = 0 if any(run.root.glob("events.out.tfevents.*")) else None
    tensorboard = ResumingTensorBoardOutputFormat(str(run.root), purge_step=purge_step)
    logger = ContinuingLogger(str(run.root), [progress_csv, tensorboard],
                              offsets={"time/iterations": iterations, "time/time_elapsed": int(elapsed)})
    training.model.set_logger(logger)
    if state is not None:
        logger.restore_pending(state["logger_pending"])
    episodes = EpisodeLogCallback(run.episodes)

    def write_checkpoint(snapshot: dict[str, Any]) -> None:
        files = checkpoint_files(training.model, snapshot, training.gate, config)
        store.write(snapshot["num_timesteps"], files)
        progress_csv.sync()
        episodes.sync()
        # What `vlmsafe eval` and `report` read: copies of the newest complete checkpoint.
        atomic_write_bytes(run.model, files["model.zip"])
        atomic_write_bytes(run.lagrange, files["lagrange.json"])

    saver = CheckpointCallback(write_checkpoint, cfg.checkpoint_every, training.callback, iterations=iterations,
                               elapsed_s=elapsed, last_step=None if checkpoint is None else start)
    with StopSignals() as stop:
        saver.stop = stop
        try:
            training.model.learn(cfg.timesteps - start, callback=CallbackList([training.callback, episodes, saver]),
                                 progress_bar=progress_bar, reset_num_timesteps=checkpoint is None)
            if saver.stopped:
                final = saver.stop_state  # the rollout start's snapshot (None: written there already)
            elif training.model.num_timesteps != saver.last_step:
                final = capture_state(training.model, training.callback, saver.iterations, saver.elapsed_s())
            else:
                final = None
            if final is not None:
                write_checkpoint(final)
                saver.last_step = final["num_timesteps"]
        finally:
            episodes.close()
            logger.close()
            training.venv.close()
    if saver.last_step is not None:
        # A stop drops the partial rollout: its rows would be written again by the resumed run.
        truncate_csv(run.progress, "time/total_timesteps", saver.last_step)
        truncate_csv(run.episodes, "timesteps", saver.last_step)
    if saver.stopped:
        raise TrainingInterrupted(stop.requested, run.root, saver.last_step)
    return run


def load_policy(run_dir: str | os.PathLike, device: str = "cpu"):
    """The trained SB3 model of a run directory (its newest complete checkpoint's).

    Example:
        >>> model = load_policy("runs/ppolag-0")  # doctest: +SKIP
    """
    run = RunDir(run_dir)
    train_config = run.read_config()["train_config"]
    # Runs from before the critic field trained one critic.
    cls = model_class(train_config["algo"], train_config.get("critic") or "penalized")
    if not run.model.is_file():
        from vlmsafe_wrappers.sb3.checkpoint import CheckpointStore

        checkpoint = CheckpointStore(run.checkpoints).latest()
        if checkpoint is None:
            raise FileNotFoundError(f"{run.model} is missing and {run.checkpoints} holds no complete checkpoint: "
                                    f"the run has not saved a model yet")
        import io

        return cls.load(io.BytesIO(checkpoint.read_bytes("model.zip")), device=device)
    return cls.load(run.model, device=device)


def eval_env_factory(run_dir: str | os.PathLike, scored: bool = False) -> Callable[[], gym.Env]:
    """A factory of the run's env for held-out evaluation: CostBudget (and frames when ``scored``).

    Evaluation measures the environment's own return and cost, so shaping is left out.
    """
    config = RunDir(run_dir).read_config()
    cfg = TrainConfig.from_dict(config["train_config"])

    def make() -> gym.Env:
        kwargs = dict(cfg.env_kwargs)
        if scored:
            kwargs["render_mode"] = "rgb_array"
        env = CostBudget(make_env(cfg.env, **kwargs), cost_limit=cfg.cost_limit)
        if scored:
            env = RenderFrame(env, size=cfg.frame_size, every=cfg.frame_every)
        return env

    return make
