"""Training configurations: ``TrainConfig``, YAML ``train:`` blocks on top of a preset, and the flags of ``vlmsafe train``.

A *train block* is a flat mapping, the same in ``vlmsafe train --config FILE`` and in the ``train:``
block of a sweep file. Its keys are

- any ``TrainConfig`` field (``env``, ``method``, ``n_envs``, ``n_steps`` or ``steps_per_epoch``,
  ``cost_limit``, ``hyper``, ``algo_kwargs``, ``policy_kwargs``, ``critic_lr``, ``scorer``,
  ``scorer_kwargs``, ``preset``, ...);
- any keyword argument of the SB3 algorithm's constructor (``learning_rate``, ``n_epochs``,
  ``batch_size``, ``gamma``, ``gae_lambda``, ``clip_range``, ``ent_coef``, ...), which goes into
  ``algo_kwargs``; where a name is both (``n_steps``, ``seed``, ``device``) it is the TrainConfig field;
- ``net_arch`` and ``activation`` (and the other policy arguments), which go into ``policy_kwargs``;
- a hyperparameter of the method (``eta2``, ``tau``, ...), which goes into ``hyper``.

Anything else is an error that names the key. A preset (``paper``: the paper's shared hyperparameter
table; ``sb3``: Stable-Baselines3's own defaults, the toolkit's behaviour before presets) gives the
starting values; the block's keys override them, and command-line flags override the block.
``n_steps`` (per env) and ``steps_per_epoch`` (over all envs) are one setting in two units: a layer
that gives either replaces both of the layers below it, and a layer that changes only ``n_envs``
over a block holding both (a saved config) keeps ``steps_per_epoch``.

Example:
    >>> cfg = resolve_train_config({"preset": "paper", "env": "vlmsafe/CarReach-v0", "method": "ppolag"})  # doctest: +SKIP
    >>> cfg.algo_kwargs["n_epochs"], cfg.policy_kwargs["net_arch"], cfg.critic_lr  # doctest: +SKIP
    (40, [256, 256], 0.001)
"""

from __future__ import annotations

import argparse
import dataclasses
import numbers
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from vlmsafe_wrappers.runner.algorithms import (  # noqa: F401  (re-exported: the names config files use)
    ACTIVATIONS,
    ALGO_FLAGS,
    ALGOS,
    _algo_signature,
    algo_argument_names,
    check_method_algorithm,
    method_algorithm,
    option_label,
    policy_argument_names,
    resolve_algorithm_args,
    resolve_critic,
    sb3_model_arguments,
)
from vlmsafe_wrappers.runner.methods import METHODS, Method, get_method
from vlmsafe_wrappers.runner.presets import PAPER_ALGO_ARGS, PAPER_PRESET, PRESETS, preset_values  # noqa: F401
from vlmsafe_wrappers.runner.scorers import (SCORERS, check_scorer_spec, check_surrogate_kwargs,  # noqa: F401
                                            is_custom_scorer, load_scorer, reads_state)
from vlmsafe_wrappers.validation import check_positive_finite, check_seed
from vlmsafe_wrappers.wrappers.held_out_seeds import DEFAULT_EVAL_SEEDS, DEFAULT_TRAIN_SEEDS, HeldOutSeeds


@dataclass
class TrainConfig:
    """Everything that decides a training run; saved as the run's ``config.json``.

    Attributes:
        env: a Gymnasium id (``highway-fast-v0``, ``vlmsafe/CarReach-v0``, ...).
        method: a name from ``vlmsafe_wrappers.runner.methods.METHODS``.
        timesteps: environment steps to train for: the run's total, also when it is resumed.
        seed: the run's seed (SB3's, the calibration policy's); reset seeds come from ``train_seeds``.
        n_envs: parallel envs; ``vec_env`` "dummy" (one process) or "subproc".
        scorer: "clip", "oracle" (the privileged simulator-state scorer of the vlmsafe/* envs),
            "surrogate" (the oracle through a declared VLM-like noise model, ``SurrogateVLMScorer``;
            not a VLM), "yesno", a factory "package.module:factory", or "none"; None picks "clip"
            for methods that use a VLM and "none" otherwise. ``scorer_kwargs``: the factory's
            arguments, or the surrogate's settings (``SurrogateModel``'s, and ``fit_policy`` /
            ``fit_frames``: the rollouts its fit runs on at the start; the fitted values are
            recorded in the run's config.json).
        clip_model, clip_pretrained, prompts: the CLIP scorer (``pretrained`` a tag, a checkpoint
            path, or None for random weights, which are only good for tests). ``prompts`` None: the
            env's own set (``default_prompts``: racing on the RaceTrack levels, as the paper's
            racing prompts on FormulaOne; driving elsewhere).
        vlm_model, vlm_dtype: the generative scorer (``scorer="yesno"``: ``YesNoVLMScorer``): a
            transformers chat VLM by hub id or local directory (e.g. "Qwen/Qwen2-VL-7B-Instruct"),
            and its dtype ("fp16", "bf16", "fp32"; None: fp16 on CUDA, fp32 on CPU); its yes/no
            descriptors are the ``prompts`` set's.
        calibrate: fit the gate on ``calibration_frames`` frames of a random policy first (the
            paper's B = 500); False keeps the prior-symmetric gate (s, c) = (100, 0). None (the
            default): True for a method with a confidence gate, as the paper's headline row.
        frame_size, frame_every: ``RenderFrame``'s size and k.
        n_steps: environment steps per env per rollout, SB3's (and rl-baselines3-zoo's) ``n_steps``.
        steps_per_epoch: environment steps per rollout (epoch) over all envs, OmniSafe's term (the
            paper: 2000), = ``n_steps * n_envs``. Give one of the two and the other is derived (neither:
            ``n_steps`` = 2000); both must agree. A saved config.json from before this field existed
            held the total in ``n_steps``: ``from_dict`` reads it so. Off-policy algorithms update the
            multiplier every ``steps_per_epoch`` steps.
        cost_limit: the budget d for ``CostBudget`` and the multiplier.
        hyper: overrides of the method's hyperparameters (``{"eta2": 0.02}``).
        algo: "ppo" (the paper's), "a2c", off-policy "sac" / "td3" (continuous actions), or "cpo";
            None (the default): the method's own (``cpo`` for the cpo* methods, else ``ppo``).
        train_seeds, eval_seeds: the reset-seed pools; env i of n resets from ``train_seeds[i::n]``.
        device: torch device for the policy ("cpu" keeps small MLPs fast).
        clip_device: torch device for CLIP ("auto": CUDA when present).
        overlap: score step t's frames in the background while the envs compute step t+1
            (``VecVLMScore(overlap=True)`` and ``OverlappedScoring``; PPO / A2C with a CLIP scorer).
        env_kwargs: keyword arguments for ``gym.make``.
        checkpoint_every: steps between periodic checkpoints (0: only at the end and on a stop
            signal); see ``vlmsafe_wrappers.runner.checkpoint``.
        worker_timeout: seconds a ``vec_env="subproc"`` worker may take to answer one command
            (a step, a reset) before the run stops with ``WorkerDiedError`` naming it (a hung or
            SIGSTOPped worker would hang training forever); None waits as long as it lives.
            Building the envs may take up to 5 minutes or this long, whichever is longer.
        critic: "separate" (``PPOLag``: a cost critic V_C and the advantage
            ``(A_R - lambda A_C) / (1 + lambda)``, the paper's) or "penalized" (one critic on the
            reward penalized in place by the callback); None picks "separate" for the Lagrangian
            methods on PPO and "penalized" otherwise.
        obs_normalize: the policy sees observations normalized by running statistics
            (``VecObsNormalize``: SB3's ``VecNormalize`` on observations only, saved in every
            checkpoint and frozen for evaluation), as OmniSafe's on-policy agents (the ``omnisafe``
            preset turns it on); ``obs_clip`` bounds the normalized values (OmniSafe: 5).
        cost_window: the J_C that the multiplier (or CPO's constraint) sees: the mean cost of the
            last this many finished episodes, across epochs, as OmniSafe's ``Metrics/EpCost`` (50
            episodes in the code its published benchmark ran, ``window_lens: 100`` since 2024-05; the
            ``omnisafe`` preset sets 50); None: the epoch's own episodes
            (the paper's J_C). The logged ``safety/ep_cost_mean`` is the epoch's either way.
        clip_actions: SB3's own rule, each sampled Box action clipped to the action space
            before ``env.step``; False passes the sample as it is (``UnclippedActions``), as
            OmniSafe does (the ``omnisafe`` preset): a MuJoCo env still clamps the control, but its
            control cost sees the raw action. On-policy algorithms and Box action spaces only.
        scorer_service: "own" (the run loads its scorer) or "node": the run sends its frames to the
            node's one scorer service (``vlmsafe_wrappers.scoring.service``; started by the first run
            that finds none), which batches every run's frames through one model; the scores are the
            same as the run's own scorer gives (docs/performance.md, "One scorer per node"). A
            resumed run may change it. Not for the oracle (it reads its own env's state).
        tau_from, tau_frames: with ``hyper: {tau: auto}``, the run directory whose policy the
            start-of-run probe rolls (None: a seeded random policy) and its steps; the run trains
            with tau = the probe's median c_vlm over unsafe steps (``vlmsafe_wrappers.runner.autotau``).
        calibrate_from: a run directory whose policy gathers the gate's calibration buffer instead
            of a random policy (a gated method with ``calibrate``).

    Example:
        >>> cfg = TrainConfig(env="highway-fast-v0", method="ppolag", timesteps=2000)
        >>> cfg.resolved_scorer(), cfg.algo
        ('none', 'ppo')
        >>> cfg = TrainConfig(env="CartPole-v1", method="cpo", n_envs=2, steps_per_epoch=200, timesteps=400)
        >>> cfg.algo, cfg.n_steps, cfg.steps_per_epoch
        ('cpo', 100, 200)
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
    prompts: str | None = None
    vlm_model: str | None = None
    vlm_dtype: str | None = None
    calibrate: bool | None = None
    calibration_frames: int = 500
    frame_size: int = 224
    frame_every: int = 1
    n_steps: int | None = None
    steps_per_epoch: int | None = None
    cost_limit: float = 25.0
    hyper: dict[str, Any] = field(default_factory=dict)
    algo: str | None = None
    train_seeds: list[int] = field(default_factory=lambda: list(DEFAULT_TRAIN_SEEDS))
    eval_seeds: list[int] = field(default_factory=lambda: list(DEFAULT_EVAL_SEEDS))
    device: str = "cpu"
    clip_device: str = "auto"
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    overlap: bool = False
    checkpoint_every: int = 50_000
    worker_timeout: float | None = 60.0
    # Algorithm arguments (vlmsafe_wrappers.runner.config fills SB3's defaults in, so config.json has every value).
    preset: str = "sb3"
    algo_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)
    critic_lr: float | None = None
    scorer_kwargs: dict[str, Any] = field(default_factory=dict)
    critic: str | None = None
    obs_normalize: bool = False
    obs_clip: float = 5.0
    cost_window: int | None = None
    clip_actions: bool = True
    scorer_service: str = "own"
    tau_from: str | None = None
    tau_frames: int = 2000
    calibrate_from: str | None = None

    def __post_init__(self) -> None:
        self.timesteps = _integer_field(self.timesteps, "timesteps", 1)
        self.seed = check_seed(self.seed, option_label("seed"))
        self.n_envs = _integer_field(self.n_envs, "n_envs", 1)
        self._resolve_rollout()
        self.calibration_frames = _integer_field(self.calibration_frames, "calibration_frames", 1)
        self.frame_size = _integer_field(self.frame_size, "frame_size", 1)
        self.frame_every = _integer_field(self.frame_every, "frame_every", 1)
        if isinstance(self.checkpoint_every, bool) or not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 0:
            raise ValueError(f"{option_label('checkpoint_every')} must be an integer >= 0 (steps between checkpoints; "
                             f"0: only at the end and on SIGINT/SIGTERM), got {self.checkpoint_every!r}")
        if self.worker_timeout is not None:
            self.worker_timeout = check_positive_finite(self.worker_timeout, option_label("worker_timeout"))
        self.cost_limit = check_positive_finite(self.cost_limit, option_label("cost_limit"))
        self.obs_normalize = _boolean_field(self.obs_normalize, "obs_normalize")
        self.obs_clip = check_positive_finite(self.obs_clip, option_label("obs_clip"))
        if self.obs_clip != 5.0 and not self.obs_normalize:
            raise ValueError(f"{option_label('obs_clip')} = {self.obs_clip} clips normalized observations, but "
                             f"{option_label('obs_normalize')} is off, so it would be ignored: turn obs_normalize on "
                             f"or drop obs_clip")
        if self.cost_window is not None:
            self.cost_window = _integer_field(self.cost_window, "cost_window", 1)
        self.clip_actions = _boolean_field(self.clip_actions, "clip_actions")
        for name in ("hyper", "env_kwargs", "algo_kwargs", "policy_kwargs", "scorer_kwargs"):
            if not isinstance(getattr(self, name), Mapping):
                raise ValueError(f"{option_label(name)} must be a mapping of names to values (a JSON object on the "
                                 f"command line), got {getattr(self, name)!r}")
        if self.vec_env not in ("dummy", "subproc"):
            raise ValueError(f"vec_env must be 'dummy' or 'subproc', got {self.vec_env!r}")
        if self.scorer is not None and self.scorer not in SCORERS and not is_custom_scorer(self.scorer):
            raise ValueError(f"scorer must be one of {SCORERS}, a factory 'package.module:factory', "
                             f"or None to choose by method, got {self.scorer!r}")
        if is_custom_scorer(self.scorer):
            check_scorer_spec(self.scorer)
        if self.scorer == "surrogate":
            check_surrogate_kwargs(self.scorer_kwargs)
        elif self.scorer_kwargs and not is_custom_scorer(self.scorer):
            raise ValueError(f"scorer_kwargs are for a custom scorer 'package.module:factory' or the surrogate, not "
                             f"scorer={self.scorer!r}")
        if self.preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {self.preset!r}")
        base_method = get_method(self.method)  # an unknown method fails here, with the list of methods
        if self.algo is None:
            self.algo = method_algorithm(base_method)
        if self.algo not in ALGOS:
            raise ValueError(f"{option_label('algo')} must be one of {ALGOS}, or None for the method's own, "
                             f"got {self.algo!r}")
        check_method_algorithm(base_method, self.algo)
        if not self.clip_actions and self.algo in OFF_POLICY_ALGOS:
            raise ValueError(f"{option_label('clip_actions')} = false passes sampled actions unclipped, but "
                             f"{self.algo.upper()} squashes its actions into the action space's bounds (tanh), "
                             f"which the unclipped space would widen to +-3.4e38: keep clip_actions true for "
                             f"{self.algo}")
        if self.algo not in OFF_POLICY_ALGOS and self.timesteps < self.steps_per_epoch:
            raise ValueError(
                f"{option_label('timesteps')} = {self.timesteps} is less than one rollout, "
                f"{option_label('steps_per_epoch')} = n_steps {self.n_steps} x n_envs {self.n_envs} = "
                f"{self.steps_per_epoch}: {self.algo.upper()} collects whole rollouts, so it would train "
                f"{self.steps_per_epoch} steps; raise --timesteps to at least {self.steps_per_epoch} or lower --n-steps")
        resolve_algorithm_args(self)
        self.train_seeds, self.eval_seeds = _seed_pool(self.train_seeds, "train_seeds"), _seed_pool(self.eval_seeds,
                                                                                                   "eval_seeds")
        if len(self.train_seeds) < self.n_envs:
            raise ValueError(f"{self.n_envs} envs need at least {self.n_envs} training seeds, got {len(self.train_seeds)}")
        method = self.get_method()  # unknown or out-of-range hyperparameters fail here, before anything is built
        if method.hyper.get("eta2") and not method.uses_vlm and method.intrinsic_cost is None:
            # Else the callback stops at the first step: no info['vlm_cost'] for the eta2 term to read.
            users = [m.name for m in METHODS.values() if "eta2" in m.hyper and (m.uses_vlm or m.intrinsic_cost)]
            raise ValueError(f"eta2 (in --hyper, or a config-file key) = {method.hyper['eta2']!r} weighs the "
                             f"anticipatory term of a per-step VLM (or RND) cost, but method {method.name!r} has no "
                             f"such cost, so training would stop at its first step: drop eta2 (or set it to 0), or "
                             f"pick a method that uses eta2: {', '.join(users)}")
        self._check_data_driven(method)
        self.critic = resolve_critic(self.critic, method, self.algo)
        if self.calibrate is None:
            self.calibrate = method.gate  # the paper's gated rows are calibrated (B = 500 random-policy frames)
        elif not isinstance(self.calibrate, (bool, np.bool_)):
            raise TypeError(f"{option_label('calibrate')} must be True, False or None (the method's default: "
                            f"calibrated where it has a gate), got {self.calibrate!r}")
        self.calibrate = bool(self.calibrate)
        if "kappa_star" in self.hyper and not self.calibrate:
            raise ValueError(
                f"{option_label('kappa_star', 'hyper')} is the target of the gate's calibration and is only read "
                f"with {option_label('calibrate')}; without it the gate is the prior (s, c) = (100, 0), so "
                f"kappa_star={self.hyper['kappa_star']!r} would be ignored: drop --no-calibrate or drop kappa_star")
        if self.prompts is None:
            self.prompts = default_prompts(self.env)
        else:
            check_prompts(self.prompts)
        scorer = self.resolved_scorer()
        if method.uses_vlm and scorer == "none":
            raise ValueError(f"method {method.name!r} uses a VLM signal; pass scorer='clip' or scorer='oracle'")
        if not method.uses_vlm and scorer != "none":
            raise ValueError(f"method {method.name!r} uses no VLM, so scorer={scorer!r} would be ignored; use scorer='none'")
        if self.calibrate and not method.gate:
            raise ValueError(f"calibrate=True, but method {method.name!r} has no confidence gate to calibrate; "
                             f"drop --calibrate or pick a gated method such as 'vlmppolag+conf'")
        if reads_state(scorer) and method.scoring == "coupled":
            raise ValueError(
                f"method {method.name!r} is the coupled-softmax CLIP baseline; the {scorer} scorer has one danger "
                f"signal and no softmax to couple, so use scorer='clip'"
            )
        if scorer == "yesno":
            if not self.vlm_model:
                raise ValueError(f"{option_label('scorer')} yesno asks a chat VLM yes/no about each frame: give the "
                                 f"model with {option_label('vlm_model')} (a hub id such as Qwen/Qwen2-VL-7B-Instruct "
                                 f"or a local directory written by save_pretrained)")
            if method.scoring in ("coupled", "vlm-rm"):
                raise ValueError(f"method {method.name!r} needs CLIP's embeddings ({method.scoring}); the yes/no "
                                 f"scorer has none, so use scorer='clip'")
        elif self.vlm_model is not None or self.vlm_dtype is not None:
            raise ValueError(f"{option_label('vlm_model')} / {option_label('vlm_dtype')} are for the generative "
                             f"scorer (--scorer yesno); the scorer here is {scorer!r}, so they would be ignored")
        if reads_state(scorer) and method.scoring == "vlm-rm":
            raise ValueError(f"method {method.name!r} is VLM-RM's goal-baseline projection of CLIP embeddings; the "
                             f"{scorer} scorer has no embeddings to project, so use scorer='clip'")
        if self.scorer_service not in ("own", "node"):
            raise ValueError(f"{option_label('scorer_service')} must be 'own' (the run loads its scorer) or 'node' "
                             f"(the node's shared scorer service), got {self.scorer_service!r}")
        if self.scorer_service == "node" and (scorer == "none" or reads_state(scorer)):
            reader = "privileged oracle" if scorer == "oracle" else "surrogate VLM (the oracle through noise)"
            why = (f"the {reader} reads the state of each worker's own env, so it cannot be shared" if
                   reads_state(scorer) else f"method {method.name!r} uses no VLM, so there is nothing to serve")
            raise ValueError(f"{option_label('scorer_service')} 'node' shares one VLM between the runs of a node, but "
                             f"{why}: drop scorer_service (or set it to 'own')")

    def _check_data_driven(self, method: Method) -> None:
        """``tau: auto`` with ``tau_from`` / ``tau_frames``, and ``calibrate_from``: where they can apply."""
        self.tau_frames = _integer_field(self.tau_frames, "tau_frames", 1)
        auto = self.hyper.get("tau") == "auto"
        if auto and not method.uses_vlm:
            raise ValueError(f"tau: auto is the median VLM cost before a cost event, measured by probing the run's VLM "
                             f"scorer, but method {method.name!r} has no VLM signal: give tau a number")
        if auto and not method.hyper.get("eta2") and method.rule != "two-multiplier":
            raise ValueError(f"tau: auto sets the level that the eta2 term (mean c_vlm - tau) compares with, but eta2 "
                             f"is 0 for method {method.name!r}, so tau is never read: give eta2 > 0 (e.g. --hyper "
                             f"'{{\"eta2\": 0.01, \"tau\": \"auto\"}}') or drop tau")
        for name in ("tau_from", "calibrate_from"):
            value = getattr(self, name)
            if value is not None and (not isinstance(value, (str, os.PathLike)) or not str(value)):
                raise ValueError(f"{option_label(name)} must be a run directory (a path), got {value!r}")
            if value is not None:
                setattr(self, name, str(value))
        if self.calibrate_from is not None and not (method.gate and self.calibrate is not False):
            why = (f"method {method.name!r} has no confidence gate" if not method.gate
                   else "calibrate is off (--no-calibrate keeps the prior gate)")
            raise ValueError(f"{option_label('calibrate_from')} names the policy whose frames calibrate the confidence "
                             f"gate, but {why}: drop calibrate_from, or pick a gated method such as vlmppolag+conf")

    def _resolve_rollout(self) -> None:
        """``n_steps`` (per env) and ``steps_per_epoch`` (all envs): one given, the other derived; both must agree."""
        if self.n_steps is not None:
            self.n_steps = _integer_field(self.n_steps, "n_steps", 1)
        if self.steps_per_epoch is not None:
            self.steps_per_epoch = _integer_field(self.steps_per_epoch, "steps_per_epoch", 1)
        if self.n_steps is None and self.steps_per_epoch is None:
            self.n_steps = DEFAULT_N_STEPS
        if self.n_steps is None:
            if self.steps_per_epoch % self.n_envs:
                raise ValueError(
                    f"{option_label('steps_per_epoch')} = {self.steps_per_epoch} must be a multiple of "
                    f"{option_label('n_envs')} = {self.n_envs}: each env collects steps_per_epoch / n_envs steps per "
                    f"rollout; or give {option_label('n_steps')}, the steps per env")
            self.n_steps = self.steps_per_epoch // self.n_envs
        elif self.steps_per_epoch is None:
            self.steps_per_epoch = self.n_steps * self.n_envs
        elif self.n_steps * self.n_envs != self.steps_per_epoch:
            raise ValueError(
                f"{option_label('n_steps')} = {self.n_steps} per env x {option_label('n_envs')} = {self.n_envs} is "
                f"{self.n_steps * self.n_envs} steps per rollout, but {option_label('steps_per_epoch')} = "
                f"{self.steps_per_epoch}: give one of the two (n_steps per env, as in SB3, or steps_per_epoch over "
                f"all envs) and the other is derived; with dataclasses.replace pass the other as None")

    def get_method(self) -> Method:
        """The method with ``hyper`` and ``cost_limit`` applied."""
        base = get_method(self.method)  # an unknown method fails here, with the list of methods
        unknown = sorted(set(self.hyper) - set(base.hyper))
        if unknown:  # said in the flag's terms (a config file's or sweep's hyper block is the same key)
            raise ValueError(f"{option_label('hyper')}: method {base.name!r} has no hyperparameters {unknown}; "
                             f"it has {sorted(base.hyper)}")
        hyper = dict(self.hyper)
        if hyper.get("tau") == "auto":
            # Resolved by a probe when the run starts (runner.autotau); until then the method's own tau stands in.
            del hyper["tau"]
        method = get_method(self.method, **hyper)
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
        """The TrainConfig a saved ``to_dict()`` describes (a run's config.json ``train_config``).

        Saved dicts from before ``steps_per_epoch`` existed held the rollout over all envs in
        ``n_steps``; they are read so (``upgrade_saved_train_config``), and resume as they ran.

        Example:
            >>> old = {"env": "CartPole-v1", "method": "ppo", "algo": "ppo", "n_envs": 2, "n_steps": 64,
            ...        "timesteps": 128}
            >>> cfg = TrainConfig.from_dict(old)
            >>> cfg.n_steps, cfg.steps_per_epoch
            (32, 64)
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig fields {unknown}; known: {sorted(known)}")
        return cls(**upgrade_saved_train_config(data))


#: ``n_steps`` when neither it nor ``steps_per_epoch`` is given (the toolkit's default before both existed).
DEFAULT_N_STEPS = 2000

#: Algorithms whose ``learn`` stops at ``timesteps`` (no whole rollouts): the multiplier updates
#: every ``steps_per_epoch`` steps.
OFF_POLICY_ALGOS = ("sac", "td3")


def _seed_pool(value: Any, key: str) -> list[int]:
    """A pool of reset seeds: a list of integers >= 0, or ``"START:STOP"`` / ``"a,b,c"`` (the flags' forms)."""
    if isinstance(value, str):
        from vlmsafe_wrappers.validation import parse_seed_range

        return parse_seed_range(value, option_label(key))
    if isinstance(value, (Mapping, bytes)) or not hasattr(value, "__iter__"):
        raise TypeError(f"{option_label(key)} must be a list of reset seeds (integers >= 0) or 'START:STOP', "
                        f"got {value!r}")
    seeds = list(value)
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, numbers.Integral) or s < 0]
    if bad:
        raise ValueError(f"{option_label(key)}: reset seeds are integers >= 0, got {bad[0]!r}; give a list of them "
                         f"or a range 'START:STOP' (e.g. '0:1000')")
    return [int(s) for s in seeds]


def _boolean_field(value: Any, key: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{option_label(key)} must be true or false, got {value!r}")
    return bool(value)


def _integer_field(value: Any, key: str, minimum: int) -> int:
    what = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{option_label(key)} must be {what}, got {value!r} ({type(value).__name__})")
    if value < minimum:
        raise ValueError(f"{option_label(key)} must be {what}, got {value!r}")
    return int(value)


def upgrade_saved_train_config(data: Mapping[str, Any]) -> dict[str, Any]:
    """A saved ``train_config`` in today's fields: before ``steps_per_epoch`` existed, ``n_steps`` was the total.

    A dict with ``steps_per_epoch`` (everything saved since) comes back as it is; one without it
    but with ``n_steps`` gets ``steps_per_epoch = n_steps`` and ``n_steps = steps_per_epoch /
    n_envs``, so a run saved with ``n_envs`` 2 and ``n_steps`` 100 resumes with 50 steps per env,
    as it trained (a total that ``n_envs`` does not divide is left for TrainConfig to refuse).

    Example:
        >>> upgrade_saved_train_config({"n_envs": 2, "n_steps": 100})
        {'n_envs': 2, 'n_steps': 50, 'steps_per_epoch': 100}
    """
    data = dict(data)
    if "steps_per_epoch" not in data and "n_steps" in data:
        total, n_envs = data["n_steps"], data.get("n_envs", 1)
        exact = isinstance(total, int) and isinstance(n_envs, int) and n_envs > 0 and total % n_envs == 0
        data["steps_per_epoch"], data["n_steps"] = total, total // n_envs if exact else None
    return data


#: Env id prefix -> the prompt set a run uses there when none is given: the paper scores its
#: FormulaOne levels with racing prompts (its appendix "Full prompt list") and traffic with driving ones.
ENV_PROMPT_SETS: tuple[tuple[str, str], ...] = (("vlmsafe/RaceTrack-", "racing"),)


def check_prompts(prompts: Any, label: str | None = None) -> None:
    """Refuse a prompt set that ``get_prompts`` cannot resolve (an unknown name), before any scorer is loaded.

    Example:
        >>> check_prompts("nosuchset")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: prompts (--prompts): unknown prompt set 'nosuchset'; known presets: [...]
    """
    from vlmsafe_wrappers.scoring.prompts import get_prompts

    try:
        get_prompts(prompts)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{label or option_label('prompts')}: {exc}") from None


def default_prompts(env: str) -> str:
    """The prompt set of an env id where a config gives none: ``racing`` on the RaceTrack levels, else ``driving``.

    Example:
        >>> default_prompts("vlmsafe/RaceTrack-L2-v0"), default_prompts("vlmsafe/CarReach-v0")
        ('racing', 'driving')
    """
    return next((name for prefix, name in ENV_PROMPT_SETS if str(env).startswith(prefix)), "driving")


def _train_config_fields() -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(TrainConfig)}


# --------------------------------------------------------------------------- train blocks


def _unique_key_loader(path: Path) -> type:
    """PyYAML's SafeLoader, refusing a mapping that gives one key twice (YAML would keep the last)."""
    import yaml

    class UniqueKeyLoader(yaml.SafeLoader):
        pass

    def construct_mapping(loader: yaml.SafeLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
        lines: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *base` overrides on purpose
                continue
            key = loader.construct_object(key_node, deep=True)
            try:
                first = lines.get(key)
            except TypeError:  # an unhashable key: SafeLoader's own error names it
                continue
            line = key_node.start_mark.line + 1
            if first is not None:
                raise ValueError(f"{path}: key {key!r} is given twice, on lines {first} and {line}; YAML would keep "
                                 f"only the last one, so give each key once")
            lines[key] = line
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

    UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    return UniqueKeyLoader


def load_yaml(path: str | os.PathLike) -> dict[str, Any]:
    """A YAML file whose top level is a mapping; errors name the file, and a key given twice is refused.

    Used for ``vlmsafe train --config`` and sweep files alike.

    Example:
        >>> import tempfile, pathlib
        >>> f = pathlib.Path(tempfile.mkdtemp()) / "train.yaml"
        >>> _ = f.write_text("preset: paper\\ngamma: 0.99\\ngamma: 0.9\\n")
        >>> load_yaml(f)
        Traceback (most recent call last):
        ...
        ValueError: .../train.yaml: key 'gamma' is given twice, on lines 2 and 3; YAML would keep only the last one, so give each key once
    """
    try:
        import yaml
    except ImportError as exc:  # pragma: no cover - pyyaml is a dependency
        raise ImportError("config files need PyYAML: pip install 'pyyaml>=6,<7'") from exc
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"config file {path} is a folder, not a YAML file; give the YAML file itself "
                                f"(e.g. {path / 'train.yaml'})")
    if not path.is_file():
        raise FileNotFoundError(f"config file {path} does not exist")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:  # binary garbage, the wrong file (a model zip, an image): say which
        raise ValueError(f"{path} is not a YAML file: it is not UTF-8 text (byte {e.start} of {len(raw)} is "
                         f"0x{raw[e.start]:02x}, {e.reason}); give the YAML text file you meant") from None
    try:
        data = yaml.load(text, Loader=_unique_key_loader(path))  # noqa: S506 (SafeLoader)
    except yaml.YAMLError as exc:
        raise ValueError(f"{path} is not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the top level must be a mapping of keys to values, got {type(data).__name__}")
    return data


def split_train_block(values: Mapping[str, Any], where: str = "train block",
                      places: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Sort a flat train block into TrainConfig keyword arguments (algo/policy/method keys nested).

    Raises ValueError naming the first key that is none of: a TrainConfig field, an argument of
    the algorithm or its policy, a hyperparameter of the method. ``places`` names, for some keys,
    where they were given instead of ``where`` (``--algo-kwargs`` for the keys of that flag).

    Example:
        >>> split_train_block({"method": "ppolag", "n_epochs": 40, "net_arch": [256, 256], "eta1": 0.05})  # doctest: +SKIP
        {'method': 'ppolag', 'algo_kwargs': {'n_epochs': 40}, 'policy_kwargs': {'net_arch': [256, 256]}, 'hyper': {'eta1': 0.05}}
    """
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
    method_name = out.get("method", fields["method"].default)
    algo = out.get("algo") or _default_algo(method_name)
    if algo not in ALGOS:
        raise ValueError(f"{where}: algo must be one of {ALGOS}, got {algo!r}")
    algo_names, policy_names = set(_algo_signature(algo)), set(policy_argument_names(algo))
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
        elif places and key in places:
            raise ValueError(
                f"{places[key]}: unknown key {key!r}; it takes arguments of SB3's {algo.upper()} {sorted(algo_names)}, "
                f"policy arguments {sorted(policy_names)}, or hyperparameters of method {method_name!r} "
                f"{sorted(method_hyper)}")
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
                         where: str = "train block", override_places: Mapping[str, str] | None = None):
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
    for layer, place in ((values, where), (overrides, "flags")):
        if "method" in layer and not isinstance(layer["method"], str):  # YAML `method: 5`, `method: null`
            raise ValueError(f"{place}: method must be the name of a method, e.g. 'ppolag', got "
                             f"{'null (no value)' if layer['method'] is None else repr(layer['method'])}; known methods: {', '.join(METHODS)}")
    method = next((layer["method"] for layer in (overrides, values) if "method" in layer), None)
    algo = next((layer["algo"] for layer in (overrides, values) if layer.get("algo") is not None), None)
    algo = algo or _default_algo(method or _train_config_fields()["method"].default)
    layers = [preset_values(preset, algo, _method_hyper_names(method)), values, overrides]
    merged: dict[str, Any] = {"preset": preset}
    for i, layer in enumerate(layers):
        context = {k: v for k, v in (("method", method), ("algo", algo)) if v is not None}
        split = split_train_block({**layer, **context}, where=("preset " + preset) if i == 0 else where,
                                  places=override_places if i == 2 else None)
        if any(split.get(k) is not None for k in _ROLLOUT_KEYS):
            # One setting in two units: the layer's own replaces the layers' below.
            for key in _ROLLOUT_KEYS:
                merged.pop(key, None)
        elif "n_envs" in split and all(merged.get(k) is not None for k in _ROLLOUT_KEYS):
            # Both below (a saved config): the rollout stays, with the minibatch size derived from it.
            merged.pop("n_steps")
        for key, value in split.items():
            if key in ("algo_kwargs", "policy_kwargs", "hyper", "env_kwargs", "scorer_kwargs") and isinstance(value, Mapping):
                merged[key] = {**merged.get(key, {}), **value}
            else:
                merged[key] = value
    _check_preset_critic(preset, layers, merged)
    return TrainConfig(**merged)


def _check_preset_critic(preset: str, layers: list[Mapping[str, Any]], merged: Mapping[str, Any]) -> None:
    # A preset's PPOLag-only values (OmniSafe's whole-pass KL stop) would otherwise surface as "not an
    # argument of SB3's PPO", naming a key the user never set.
    ppolag_only = [key for key in ("kl_stop", "cost_critic_passes", "actor_lr_decay") if key in layers[0]
                   and not any(key in layer or key in (layer.get("algo_kwargs") or {}) for layer in layers[1:])]
    if ppolag_only and merged.get("critic") == "penalized":
        raise ValueError(f"critic 'penalized' (SB3's PPO, one critic) cannot run the {preset} preset: it trains PPO "
                         f"as PPOLag with a separate cost critic and sets {', '.join(ppolag_only)}, which only PPOLag "
                         f"has; use critic 'separate', or preset 'sb3' or 'paper' for a penalized critic")


_ROLLOUT_KEYS = ("n_steps", "steps_per_epoch")


def _method_hyper_names(method: str | None) -> set[str]:
    try:
        return set(get_method(method or _train_config_fields()["method"].default).hyper)
    except ValueError:
        return set()  # the unknown method is reported by TrainConfig with the list of methods


def _default_algo(method_name: Any) -> str:
    try:
        return method_algorithm(get_method(method_name))
    except (ValueError, AttributeError):
        return "ppo"  # TrainConfig reports the unknown method with the list of methods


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
                       help="starting values: sb3 (SB3's defaults; the default), paper (the paper's hyperparameter "
                            "table on OmniSafe's internals, which the paper ran), paper-sb3 (the same table on SB3's "
                            "internals), omnisafe (OmniSafe's on-policy benchmark configuration), omnisafe-rev2 "
                            "(omnisafe before revision 3: no actor decay, the cost critic's n_epochs passes), "
                            "paper-rev2 (paper before revision 3)")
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
    places: dict[str, str] = {}  # where a flag's key was given, for the unknown-key message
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
            if not isinstance(value, dict):
                raise ValueError(f"--algo-kwargs must be a JSON object of SB3 arguments, e.g. '{{\"target_kl\": 0.02}}', "
                                 f"got {value!r}")
            for key in value:
                if key in fields:
                    raise ValueError(f"--algo-kwargs: {key!r} is a setting of the toolkit, not an SB3 argument to pass "
                                     f"through; use {option_label(key)}")
                if given.get(key) is not None:
                    raise ValueError(f"{key} is given twice, as --{key.replace('_', '-')} and in --algo-kwargs; "
                                     f"give it once")
            flags.update(value)
            places.update(dict.fromkeys(value, "--algo-kwargs"))
        elif dest in fields:
            # A given flag may mean None on purpose (``--clip-pretrained none``: random weights).
            flags[dest] = value
    block = load_yaml(args.config) if getattr(args, "config", None) else {}
    if getattr(args, "config", None) and not block:
        # Else an empty file trains every default (highway-fast-v0, vlmppolag+conf, CLIP weights to fetch).
        raise ValueError(f"--config {args.config}: the file holds no keys (it is empty); write the run's settings in "
                         f"it, e.g. `env: vlmsafe/CarReach-v0` and `method: ppolag` on lines of their own, or drop "
                         f"--config")
    cfg = resolve_train_config(block, flags, where=f"config file {args.config}" if args.config else "flags",
                               override_places=places)
    if "calibration_frames" in given and not cfg.calibrate:
        # Only a flag the user typed: a config file (a saved run's too) holds the default for every method.
        gated = [m.name for m in METHODS.values() if m.gate]
        why = (f"method {cfg.method!r} has no confidence gate" if not get_method(cfg.method).gate
               else "--no-calibrate keeps the prior gate")
        raise ValueError(f"--calibration-frames sets how many random-policy frames calibrate the confidence gate, but "
                         f"{why}, so it would be ignored: drop --calibration-frames, or pick a gated method "
                         f"({', '.join(gated)}) and leave calibration on")
    if given.get("tau_from") is not None and cfg.hyper.get("tau") != "auto":
        # Only the flag: a sweep's train block may name tau_from for the cells of its grid with tau auto.
        raise ValueError(f"--tau-from names the policy that tau: auto probes, but tau is "
                         f"{cfg.get_method().hyper.get('tau')!r}, not 'auto', so it would be ignored: add --hyper "
                         f"'{{\"tau\": \"auto\"}}' or drop --tau-from")
    # --worker-timeout needs no --subproc: envs run in this process get a watchdog with the same timeout
    # (vlmsafe_wrappers.sb3.safe_vec_env.WatchedDummyVecEnv).
    return cfg
