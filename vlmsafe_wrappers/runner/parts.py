"""The parts a run is built from: its env stack (``EnvFactory``), its scorer and gate, a trained policy.

``vlmsafe train`` (``runner.training``), ``vlmsafe probe`` (``runner.probe``) and the start-of-run
steps that need a rollout (the surrogate VLM's fit, ``tau: auto``, ``--calibrate-from``) build the
same stack from the same parts, so this module sits below all of them. ``runner.training``
re-exports every name here.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.fileio import StateFileError
from vlmsafe_wrappers.runner.algorithms import model_class, option_label
from vlmsafe_wrappers.runner.config import TrainConfig
from vlmsafe_wrappers.runner.methods import Method
from vlmsafe_wrappers.runner.rundir import RunDir
from vlmsafe_wrappers.runner.scorers import reads_state
from vlmsafe_wrappers.scoring.gate import ConfidenceGate, calibrate_gate, default_gate
from vlmsafe_wrappers.stack import make_env
from vlmsafe_wrappers.wrappers import CostBudget, RenderFrame, SeedSchedule, UnclippedActions, VLMScore
from vlmsafe_wrappers.wrappers.render_frame import as_rendered_frame


class PixelFreeFrames(RenderFrame):
    """``RenderFrame``'s cadence with a 1 x 1 black placeholder in place of the render.

    The privileged oracle reads simulator state and never the pixels, yet ``VLMScore`` scores
    ``info["frame"]`` when one arrives (reset and every k-th step). Rendering those frames cost
    about half of an oracle run's wall time on CarReach (~3.5 ms per step of the ray caster);
    rendering reads the state and changes nothing in it, so the run is the same step for step
    (tests/test_pixel_free_frames.py checks the logs against a run that renders).

    Example:
        >>> import gymnasium as gym
        >>> env = PixelFreeFrames(gym.make("CartPole-v1", render_mode="rgb_array"), size=32, every=2)
        >>> env.reset(seed=0)[1]["frame"].shape, "frame" in env.step(0)[4], "frame" in env.step(0)[4]
        ((1, 1, 3), False, True)
    """

    _PLACEHOLDER = as_rendered_frame(np.zeros((1, 1, 3), np.uint8))

    def _render(self) -> np.ndarray:
        self.last_frame = self._PLACEHOLDER
        return self.last_frame


def apply_clip_actions(env: gym.Env, env_id: str, clip_actions: bool) -> gym.Env:
    """``env`` as it is, or ``UnclippedActions(env)`` for ``clip_actions: false`` (an env without Box actions is refused by that name).

    Example:
        >>> env = apply_clip_actions(gym.make("MountainCarContinuous-v0"), "MountainCarContinuous-v0", False)
        >>> type(env).__name__, bool(env.action_space.high[0] > 1e38)
        ('UnclippedActions', True)
    """
    if clip_actions:
        return env
    if not isinstance(env.action_space, gym.spaces.Box):
        env.close()
        raise ValueError(f"{option_label('clip_actions')} = false passes sampled Box actions unclipped, but {env_id} "
                         f"acts in {env.action_space}, which SB3 does not clip: drop clip_actions for it")
    return UnclippedActions(env)


@dataclass(frozen=True)
class EnvFactory:
    """A picklable ``() -> gym.Env`` building one worker's wrapper stack (SubprocVecEnv needs pickling).

    The stack, innermost first: the env, ``UnclippedActions`` unless ``clip_actions``, ``SeedSchedule`` (strict, over this worker's seeds),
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
    #: a fitted ``SurrogateModel``'s dict: with ``oracle``, bind the surrogate VLM instead of the oracle
    surrogate: dict[str, Any] | None = None
    env_kwargs: tuple[tuple[str, Any], ...] = ()
    clip_actions: bool = True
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
        env = apply_clip_actions(make_env(self.env_id, **kwargs), self.env_id, self.clip_actions)
        env = SeedSchedule(env, self.seeds, strict=True)
        env = CostBudget(env, cost_limit=self.cost_limit)
        env = Monitor(env, info_keywords=("episode_cost",))
        if self.render:
            frames = PixelFreeFrames if self.oracle else RenderFrame
            env = frames(env, size=self.frame_size, every=self.frame_every, defer_resize=self.defer_resize)
        if self.oracle:
            gate = None if self.oracle_gate is None else ConfidenceGate.from_dict(self.oracle_gate)
            env = VLMScore(env, state_scorer(env, self.surrogate), gate)
        return env


def state_scorer(env: gym.Env, surrogate: dict[str, Any] | None = None) -> Any:
    """The scorer that reads ``env``'s simulator state: the surrogate VLM of ``surrogate`` (a fitted
    ``SurrogateModel``'s dict), else the privileged oracle."""
    if surrogate is not None:
        from vlmsafe_wrappers.envs.surrogate import SurrogateVLMScorer

        return SurrogateVLMScorer(env, surrogate)
    from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer

    return PrivilegedOracleScorer(env)


def make_scorer(cfg: TrainConfig, method: Method) -> Any:
    """The scorer ``cfg`` describes (CLIP, the yes/no VLM or a custom factory), built as the node's scorer
    service builds it; None for the oracle (``EnvFactory`` binds one to each env) and for no VLM.

    CLIP in the method's scoring mode (VLM-RM's projection: ``VLMRMScorer``), random weights from a
    fixed seed in a forked RNG; the yes/no VLM is ``YesNoVLMScorer.from_pretrained(cfg.vlm_model)``
    with the prompt set's yes/no pair, on ``cfg.clip_device`` ("auto": CUDA when present).

    Example:
        >>> make_scorer(TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="oracle"), None) is None
        True
    """
    if cfg.resolved_scorer() == "none" or reads_state(cfg.resolved_scorer()):
        return None
    from vlmsafe_wrappers.runner.scorer_service import build_described_scorer, scorer_description

    return build_described_scorer(**scorer_description(cfg, method)["kwargs"])


def build_gate(cfg: TrainConfig, method: Method, scorer: Any, progress: bool = True) -> ConfidenceGate | None:
    """The method's gate: calibrated with ``cfg.calibrate`` on a buffer of a random policy (or of
    ``cfg.calibrate_from``'s policy), else the prior. A degenerate buffer is said on stdout too."""
    if not method.gate:
        return None
    if not cfg.calibrate:
        return default_gate(scorer)  # the scorer's prior: CLIP's (s, c) = (100, 0), the yes/no VLM's |m|
    frames = PixelFreeFrames if scorer is None else RenderFrame  # None: the oracle or surrogate, which ignore pixels
    env = frames(make_env(cfg.env, render_mode="rgb_array", **cfg.env_kwargs), size=cfg.frame_size)
    # The calibration episodes use training seeds too: no evaluation scenario is looked at.
    env = SeedSchedule(env, cfg.train_seeds, strict=True)
    try:
        batch_size = 32
        if scorer is None:  # the oracle (or surrogate) reads the state of the env it is bound to: one frame per call
            from vlmsafe_wrappers.runner.surrogate import surrogate_factory_kwargs

            scorer, batch_size = state_scorer(env, surrogate_factory_kwargs(cfg)), 1
        policy, who = calibration_policy(cfg, env)
        gate = calibrate_gate(env, scorer, n_frames=cfg.calibration_frames, kappa_star=method.hyper["kappa_star"],
                              policy=policy, seed=cfg.train_seeds[0], batch_size=batch_size, progress=progress)
        note = getattr(gate.calibration, "note", "")
        # What the gate will do, before any training: kappa near 1 at every quartile weights nothing, kappa
        # well below 1 at all of them damps every term the gate weights (vlmsafe probe --gate measures it).
        cal = gate.calibration
        # tanh(|s (q - c)| / 2) in the gate's own space (a log-ratio gate's quartiles are log ratios).
        quartiles = "/".join(f"{math.tanh(abs(gate.s * (q - gate.c)) / 2):.2f}" for q in (cal.q25, cal.median, cal.q75))
        print(f"gate calibrated on {cfg.calibration_frames} frames of {who}: s = {gate.s:.3g}, c = {gate.c:.3g}, "
              f"kappa {quartiles} at the buffer's q25/median/q75 margin"
              + (f"; DEGENERATE buffer: {note}" if note else ""))
        return gate
    finally:
        env.close()


def _sha256_of(path: Path) -> str | None:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else None


def load_policy(run_dir: str | os.PathLike, device: str = "cpu"):
    """The trained SB3 model of a run directory: its newest checkpoint's ``model.zip``.

    The top-level ``model.zip`` is a copy of it. Where the two differ (the run stopped between
    writing a checkpoint and copying it, e.g. on a full disk) a ``RuntimeWarning`` says so and
    the checkpoint's model is used; ``vlmsafe train --resume`` rewrites the copy. A run without
    checkpoints (written by a version before them) loads its ``model.zip``; a run whose every
    checkpoint is damaged and that has no ``model.zip`` raises ``StateFileError`` saying why.

    A run trained with ``obs_normalize`` gives an ``ObsNormalizedPolicy``: the model, normalizing
    each observation with the statistics of the same checkpoint before acting.

    Example:
        >>> model = load_policy("runs/ppolag-0")  # doctest: +SKIP
    """
    import io
    import warnings

    from vlmsafe_wrappers.runner.checkpoint import CheckpointStore

    run = RunDir(run_dir)
    train_config = run.read_config()["train_config"]
    # Runs from before the critic field trained one critic.
    cls = model_class(train_config["algo"], train_config.get("critic") or "penalized")
    store = CheckpointStore(run.checkpoints)
    found = store.newest_file("model.zip")
    if found is not None:
        checkpoint, data = found
        if run.model.is_file() and _sha256_of(run.model) != checkpoint.files["model.zip"]["sha256"]:
            warnings.warn(f"{run.model} is not the model of the newest checkpoint (step {checkpoint.step}): the run "
                          f"stopped between writing that checkpoint and copying it (a full disk?); using "
                          f"{checkpoint.path / 'model.zip'} (`vlmsafe train --resume` rewrites the copy)",
                          RuntimeWarning, stacklevel=2)
        model = cls.load(io.BytesIO(data), device=device)
        return _with_saved_normalization(model, checkpoint) if train_config.get("obs_normalize") else model
    problems = store.problems()
    if train_config.get("obs_normalize"):
        raise StateFileError(f"{run.root} trained on normalized observations, whose statistics only its checkpoints "
                             f"hold, and no checkpoint in {run.checkpoints} verifies"
                             + (": " + "; ".join(str(e) for _, e in problems) if problems else ""))
    if run.model.is_file():
        if problems:
            warnings.warn(f"no checkpoint of {run.root} holds a model that verifies ("
                          + "; ".join(str(e) for _, e in problems) + f"); using {run.model}",
                          RuntimeWarning, stacklevel=2)
        _check_model_zip(run.model)
        return cls.load(run.model, device=device)
    if problems:
        raise StateFileError(f"{run.model} is missing and no checkpoint in {run.checkpoints} holds a model that "
                             f"verifies: " + "; ".join(str(e) for _, e in problems))
    raise FileNotFoundError(f"{run.model} is missing and {run.checkpoints} holds no complete checkpoint: "
                            f"the run has not saved a model yet")


def _check_model_zip(path: Path) -> None:
    """Refuse a ``model.zip`` that is no complete zip (cut short by a full disk or a kill), naming the file.

    SB3's own load says only ``AssertionError: No data found in the saved file``.
    """
    import zipfile

    restore = (f"no verified checkpoint in {path.parent / 'checkpoints'} holds a copy, so train the run again "
               f"into a new --out, or restore {path.name} from a backup")
    try:
        with zipfile.ZipFile(path) as archive:
            names, damaged = archive.namelist(), archive.testzip()
    except (zipfile.BadZipFile, EOFError) as exc:
        names, damaged = None, str(exc)
    if names is None or damaged is not None or "data" not in names:
        what = (f"it is not a zip: {damaged}" if names is None else f"its member {damaged!r} is damaged"
                if damaged is not None else "it holds no SB3 'data' member")
        raise StateFileError(f"{path} is not a complete SB3 model ({what}; cut short by a full disk or a kill?); "
                             f"{restore}")


def _with_saved_normalization(model: Any, checkpoint: Any):
    from vlmsafe_wrappers.sb3.vec_obs_normalize import ObsNormalizedPolicy, VecObsNormalize, read_stats

    names = [name for name in checkpoint.files if name.endswith(f"-{VecObsNormalize.__name__}.bin")]
    if len(names) != 1:
        raise StateFileError(f"{checkpoint.path} should hold one {VecObsNormalize.__name__} statistics file (the run "
                             f"normalized its observations), it holds {names or 'none'}")
    return ObsNormalizedPolicy(model, read_stats(checkpoint.read_bytes(names[0]), str(checkpoint.path / names[0])))


def run_policy(policy: str | os.PathLike, env: Any, seed: int):
    """``(act, who)``: ``act(obs) -> action`` of a seeded random policy (``"random"``) or of a run directory's
    trained policy (stochastic, as it trained), and the words that name it."""
    if str(policy) == "random":
        env.action_space.seed(seed)
        return (lambda obs: env.action_space.sample()), "a random policy (seeded)"
    from vlmsafe_wrappers.runner.inputs import check_run_dirs

    check_run_dirs([policy])
    model = load_policy(policy)
    return (lambda obs: model.predict(obs, deterministic=False)[0]), f"the policy of {policy} (stochastic, as it trained)"


def calibration_policy(cfg: Any, env: Any) -> tuple[Any, str]:
    """The policy the gate's calibration buffer is gathered with: ``calibrate_from``'s, or None (random)."""
    if cfg.calibrate_from is None:
        return None, "a random policy"
    from vlmsafe_wrappers.runner.surrogate import policy_dir

    return run_policy(policy_dir(cfg.calibrate_from, cfg.env, "calibrate_from"), env, cfg.seed)


def fit_surrogate_config(cfg: Any, progress: bool = True) -> Any:
    """``cfg`` with the surrogate VLM fitted into its ``scorer_kwargs`` (``cfg`` itself when it needs no fit).

    The fit rolls ``fit_policy`` (a run directory; by default the env's shipped
    ``examples/policies/<env>-ppolag``) for ``fit_frames`` steps on the training seeds (no
    evaluation scenario is looked at) with the privileged oracle, then ``fit_surrogate``; the
    fitted model goes into ``scorer_kwargs``, so config.json records it and a resumed run or an
    evaluation rebuilds the same scorer without fitting again.
    """
    from vlmsafe_wrappers.runner.surrogate import (FIT_FRAMES, SURROGATE_RUNNER_KEYS, default_fit_policy,
                                                   surrogate_model)

    if cfg.resolved_scorer() != "surrogate":
        return cfg
    model = surrogate_model(cfg)
    if model.fitted:
        return cfg
    from vlmsafe_wrappers.envs.surrogate import fit_surrogate
    from vlmsafe_wrappers.evaluation.probe import roll_for_probe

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
        act, who = run_policy(str(policy), env, cfg.seed)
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
