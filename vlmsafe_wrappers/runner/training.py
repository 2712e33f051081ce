"""From a method name to a trained SB3 model: the parts of the toolkit composed as the paper does.

``TrainConfig`` says what to train; ``build_training`` builds the scorer, the gate, the vector env
and the callback from it; ``train`` runs it and writes a run directory (``vlmsafe_wrappers.runner.rundir``)
that ``vlmsafe eval`` and ``vlmsafe report`` read. ``vlmsafe train`` is a thin layer over these.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym

from vlmsafe_wrappers.fileio import StateFileError, atomic_write_bytes, read_json
from vlmsafe_wrappers.lagrange import (
    AnticipatoryLagrange,
    LagrangeRule,
    PIDLagrange,
    TwoMultiplierLagrange,
    VLGLagrange,
)
from vlmsafe_wrappers.runner.algorithms import (PPOLAG_ALGOS, method_algorithm_kwargs, model_class, option_label,
                                               sb3_model_arguments)
from vlmsafe_wrappers.runner.config import TrainConfig
from vlmsafe_wrappers.runner.methods import PRESET_REVISION, Method
from vlmsafe_wrappers.runner.rundir import DISK_FULL_ERRNOS, DiskFullError, RunDir, disk_errors, write_json
from vlmsafe_wrappers.runner.scorers import is_custom_scorer, reads_state
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.stack import make_env
from vlmsafe_wrappers.wrappers import CostBudget, RenderFrame
from vlmsafe_wrappers.wrappers.held_out_seeds import HeldOutSeeds
from vlmsafe_wrappers.runner.parts import (  # noqa: F401  (re-exported: the names other modules and run files use)
    EnvFactory, PixelFreeFrames, _check_model_zip, _sha256_of, _with_saved_normalization, apply_clip_actions, build_gate,
    calibration_policy, fit_surrogate_config, load_policy, make_scorer, run_policy, state_scorer,
)


#: Seconds the subprocess workers get to build their envs (imports, simulators, assets) when
#: ``worker_timeout`` is shorter.
START_TIMEOUT_S = 300.0


def make_rule(method: Method) -> LagrangeRule:
    """The multiplier rule a method names, with its hyperparameters.

    A method without a rule (``ppo``, ``ppo-clg``) gets a rule that never moves from 0, so the
    callback still measures and logs costs but the reward stays the environment's.

    Example:
        >>> from vlmsafe_wrappers.runner.methods import get_method
        >>> make_rule(get_method("cppopid"))
        PIDLagrange(cost_limit=25.0, kp=0.1, ...)
    """
    h = method.hyper
    if method.rule is None:
        return AnticipatoryLagrange(cost_limit=h.get("cost_limit", 25.0), eta1=0.0, eta2=0.0, init=0.0)
    optimizer = h.get("lambda_optimizer", "sgd")
    if method.rule == "anticipatory":
        return AnticipatoryLagrange(cost_limit=h["cost_limit"], eta1=h["eta1"], eta2=h["eta2"], tau=h["tau"],
                                    init=h["lambda_init"], optimizer=optimizer,
                                    upper=h.get("lambda_upper"))  # OmniSafe's cap (focops, cup); None: no cap
    if method.rule == "pid":
        return PIDLagrange(cost_limit=h["cost_limit"], kp=h["kp"], ki=h["ki"], kd=h["kd"], d_delay=h["d_delay"],
                           alpha_p=h["ema"], alpha_d=h["ema"], init=h["lambda_init"], sum_norm=h["sum_norm"],
                           diff_norm=h["diff_norm"], penalty_max=h["penalty_max"])
    if method.rule == "vlg":
        return VLGLagrange(cost_limit=h["cost_limit"], eta1=h["eta1"], init=h["lambda_init"], optimizer=optimizer,
                           gain=h["vlg_gain"])
    if method.rule == "two-multiplier":
        return TwoMultiplierLagrange(cost_limit=h["cost_limit"], eta1=h["eta1"], eta2=h["eta2"], tau=h["tau"],
                                     init=h["lambda_init"], init_vlm=h["lambda_vlm_init"], optimizer=optimizer)
    raise ValueError(f"method {method.name!r} names an unknown rule {method.rule!r}")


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
                                progress_bar=progress_bar, reset_num_timesteps=reset_num_timesteps,
                                log_interval=_log_interval(self.model))


def _log_interval(model: Any) -> int | None:
    """SB3's ``log_interval`` that gives one log row per multiplier update.

    On-policy: a row per rollout (A2C's default would be one per 100). Off-policy: none of SB3's
    episode-count rows; the callback writes one after each update (``log_each_update``).
    """
    from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

    return None if isinstance(model, OffPolicyAlgorithm) else 1


def build_training(cfg: TrainConfig, gate: ConfidenceGate | None = None, progress: bool = True,
                   scorer: Any = None) -> Training:
    """Build the scorer, gate, vector env, callback and SB3 model of ``cfg`` (nothing is trained yet).

    ``scorer`` replaces the CLIP scorer ``cfg`` describes (one already loaded, or another
    backend with the Scorer interface); ``gate`` replaces the one ``cfg`` would build.

    Example:
        >>> t = build_training(TrainConfig(env="CartPole-v1", method="ppo", timesteps=64, n_steps=32))  # doctest: +SKIP
    """
    from vlmsafe_wrappers.sb3.safe_vec_env import SafeSubprocVecEnv, WatchedDummyVecEnv

    from vlmsafe_wrappers.sb3.callback import VLMLagrangeCallback
    from vlmsafe_wrappers.sb3.vec_score import VecVLMScore
    from vlmsafe_wrappers.sb3.vec_shaping import VecVLMShaping

    from vlmsafe_wrappers.runner.surrogate import surrogate_factory_kwargs

    if cfg.hyper.get("tau") == "auto":
        raise ValueError("tau is 'auto': it is resolved by a probe when a run starts (vlmsafe train does it); call "
                         "vlmsafe_wrappers.runner.autotau.resolve_tau(cfg, run_dir, None) first, or give tau a number")
    cfg = fit_surrogate_config(cfg, progress=progress)  # the surrogate VLM's fit, once; `Training.config` keeps it
    method = cfg.get_method()
    pools = cfg.seed_pools()
    pools.check()
    scorer_kind = cfg.resolved_scorer()
    custom = is_custom_scorer(scorer_kind)
    if scorer is not None and scorer_kind not in ("clip", "yesno") and not custom:
        raise ValueError(f"a scorer was passed but the config's scorer is {scorer_kind!r}; use scorer='clip'")
    if scorer is None and cfg.scorer_service == "node":
        from vlmsafe_wrappers.runner.scorer_service import node_scorer

        scorer = node_scorer(cfg, method)  # the node's one model, shared with every run on it
    if scorer is None:
        scorer = make_scorer(cfg, method)
    if gate is None:
        gate = build_gate(cfg, method, scorer, progress=progress)
    factories = [
        EnvFactory(
            cfg.env, tuple(cfg.train_seeds[i :: cfg.n_envs]), cfg.cost_limit, render=method.uses_vlm,
            frame_size=cfg.frame_size, frame_every=cfg.frame_every,
            oracle=reads_state(scorer_kind), oracle_gate=None if gate is None else gate.to_dict(),
            surrogate=surrogate_factory_kwargs(cfg),
            env_kwargs=tuple(sorted(cfg.env_kwargs.items())), clip_actions=cfg.clip_actions,
            ignore_stop_signals=cfg.vec_env == "subproc",
            # A subprocess worker resizes its own frames: a 224 px frame, not the whole render, crosses the pipe.
            defer_resize=cfg.vec_env != "subproc",
        )
        for i in range(cfg.n_envs)
    ]
    # SafeSubprocVecEnv: a dead or hung worker raises WorkerDiedError naming it, and close() never hangs.
    if cfg.vec_env == "subproc":
        timeout = cfg.worker_timeout
        venv = SafeSubprocVecEnv(factories, env_ids=[cfg.env] * cfg.n_envs, timeout=timeout,
                                 start_timeout=None if timeout is None else max(timeout, START_TIMEOUT_S))
    else:  # in this process: a step or reset that hangs past worker_timeout raises EnvHungError naming it
        timeout = cfg.worker_timeout
        venv = WatchedDummyVecEnv(factories, env_ids=[cfg.env] * cfg.n_envs, timeout=timeout,
                                  start_timeout=None if timeout is None else max(timeout, START_TIMEOUT_S))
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

        venv = VecRNDCost(venv, update_every=cfg.steps_per_epoch, learning_rate=method.hyper["rnd_lr"], seed=cfg.seed,
                          device=cfg.device)
    if cfg.obs_normalize:
        venv = _normalized_observations(venv, cfg)

    off_policy = cfg.algo in ("sac", "td3")
    if cfg.cost_window is not None and cfg.algo == "p3o":
        venv.close()
        raise ValueError(f"{option_label('cost_window')} = {cfg.cost_window}: P3O estimates J_C from each rollout's own "
                         f"episodes and has no window; drop cost_window for method {cfg.method!r}")
    callback = VLMLagrangeCallback(rule=make_rule(method), vlm_cost=method.vlm_cost_stat,
                                   cost_key=method.cost_key, update_every=cfg.steps_per_epoch if off_policy else None,
                                   cost_window=cfg.cost_window)
    algo_cls = model_class(cfg.algo, cfg.critic)
    kwargs: dict[str, Any] = {"seed": cfg.seed, "device": cfg.device, "verbose": 0}
    if cfg.algo in ("ppo", "a2c", *PPOLAG_ALGOS):
        kwargs.update(n_steps=cfg.n_steps)  # per env, as SB3's
    policy, algo_kwargs = sb3_model_arguments(cfg)  # cfg.algo_kwargs, policy_kwargs, critic_lr
    if cfg.algo == "cpo":
        kwargs.update(n_steps=cfg.n_steps, cost_limit=method.hyper["cost_limit"],
                      cost_key=method.cost_key, cost_window=cfg.cost_window)
    if algo_cls.__name__ == "PPOLag" or cfg.algo in PPOLAG_ALGOS:  # the cost critic learns the cost J_C sums
        kwargs.update(cost_key=method.cost_key, vlm_cost=callback.vlm_cost if callback.rule.penalizes_vlm_cost else None)
    kwargs.update(method_algorithm_kwargs(method, cfg.algo))  # FOCOPS's focops_lam, P3O's p3o_kappa, ...
    model = algo_cls(policy, venv, **kwargs, **algo_kwargs)
    # SB3's seed=... queues reset(seed=seed + i) for each env's first reset, which would bypass the
    # workers' seed pools (and a strict SeedSchedule refuses it); every reset seed comes from the pool.
    venv.unwrapped._reset_seeds()
    if cfg.overlap:
        from vlmsafe_wrappers.sb3.overlap import OverlappedScoring

        callback = OverlappedScoring(callback)  # runs the callback on each step once its scores landed
    return Training(cfg, method, model, callback, venv, gate, scorer)


def _normalized_observations(venv: Any, cfg: TrainConfig) -> Any:
    """The outermost wrapper: the policy sees normalized observations, every other wrapper the env's own."""
    from gymnasium import spaces

    from vlmsafe_wrappers.sb3.vec_obs_normalize import VecObsNormalize

    if not isinstance(venv.observation_space, spaces.Box):
        venv.close()
        raise ValueError(f"{option_label('obs_normalize')} normalizes vector (Box) observations; {cfg.env} observes "
                         f"{venv.observation_space}: turn obs_normalize off for it")
    return VecObsNormalize(venv, clip_obs=cfg.obs_clip)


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
RESUMABLE_FIELDS = frozenset({"timesteps", "checkpoint_every", "progress", "device", "clip_device", "worker_timeout",
                              "scorer_service"})


def _shown(value: Any) -> str:
    if isinstance(value, list) and len(value) > 6 and all(isinstance(v, int) for v in value):
        contiguous = value == list(range(value[0], value[0] + len(value)))
        return f"{len(value)} seeds {value[0]}:{value[-1] + 1}" if contiguous else f"{len(value)} seeds {value[:3]}..."
    return repr(value)


def resume_differences(saved: TrainConfig, new: TrainConfig) -> list[str]:
    """Every TrainConfig field (but ``RESUMABLE_FIELDS``) in which ``new`` differs from ``saved``.

    Example:
        >>> a = TrainConfig(env="CartPole-v1", method="ppo")
        >>> resume_differences(a, dataclasses.replace(a, n_envs=2, steps_per_epoch=None, timesteps=10**6))
        ['n_envs: the run has 1, this call 2', 'steps_per_epoch: the run has 2000, this call 4000']
    """
    out = []
    for f in dataclasses.fields(TrainConfig):
        if f.name in RESUMABLE_FIELDS:
            continue
        before, after = getattr(saved, f.name), getattr(new, f.name)
        if f.name == "scorer_kwargs" and saved.resolved_scorer() == new.resolved_scorer() == "surrogate":
            # The run holds its fitted surrogate; the call asks for one: the same when the requests agree.
            from vlmsafe_wrappers.runner.surrogate import requested_settings

            before, after = requested_settings(before, saved.env), requested_settings(after, new.env)
        if before != after:
            out.append(f"{f.name}: the run has {_shown(before)}, this call {_shown(after)}")
    return out


def _check_resumable(run: RunDir, cfg: TrainConfig) -> None:
    saved = TrainConfig.from_dict(run.read_config()["train_config"])
    differences = resume_differences(saved, cfg)
    if differences:
        raise ValueError(
            f"cannot resume {run.root} with another configuration: " + "; ".join(differences)
            + ". Resume with the options the run was started with (only --timesteps, --checkpoint-every, "
              "--worker-timeout, --scorer-service and the devices may change), or train into another --out"
        )
    if run.seeds.is_file():
        seeds = HeldOutSeeds.from_dict(read_json(run.seeds, "the run's seed pools"))
        if seeds != cfg.seed_pools():
            raise ValueError(f"cannot resume {run.root}: its seeds.json holds other seed pools than its config.json; "
                             f"the run directory was edited by hand")


def _with_saved_fit(run: RunDir, cfg: TrainConfig) -> TrainConfig:
    """A resumed surrogate run goes on with the surrogate its start fitted (``cfg`` may hold only the request)."""
    if cfg.resolved_scorer() != "surrogate":
        return cfg
    from vlmsafe_wrappers.runner.surrogate import surrogate_model

    saved = TrainConfig.from_dict(run.read_config()["train_config"])
    return dataclasses.replace(cfg, scorer_kwargs=dict(saved.scorer_kwargs)) if surrogate_model(saved).fitted else cfg


def _run_config(cfg: TrainConfig, method: Method) -> dict[str, Any]:
    return {
        "method": method.name,
        "env": cfg.env,
        "cost_limit": cfg.cost_limit,
        "scorer": cfg.resolved_scorer(),
        "clip_pretrained": cfg.clip_pretrained if cfg.resolved_scorer() == "clip" else None,
        "vlm_model": cfg.vlm_model,
        "method_config": method.to_dict(),
        "train_config": cfg.to_dict(),
        "versions": _versions(),
        # Not part of the configuration (a resume may change it), but the floats of a run depend on it.
        "torch_threads": _torch_threads(),
        "preset_revision": PRESET_REVISION,  # what a preset's name meant when the run was written
    }


def _torch_threads() -> int:
    import torch

    return torch.get_num_threads()


def train(cfg: TrainConfig, out: str | os.PathLike, progress_bar: bool = True, resume: bool = False,
          scorer: Any = None, keep_checkpoints: int = 2, track: str | None = None,
          track_project: str | None = None) -> RunDir:
    """Train ``cfg`` and write the run directory ``out`` (checkpoints, model, multiplier, gate, seeds, logs).

    A checkpoint (``vlmsafe_wrappers.runner.checkpoint``) is written every ``cfg.checkpoint_every``
    steps at a rollout boundary, at the end, and on SIGINT/SIGTERM, after which training stops
    and ``TrainingInterrupted`` is raised (``vlmsafe train`` exits with 128 + the signal).
    ``progress.csv`` and ``episodes.csv`` are appended to and flushed row by row; each
    checkpoint keeps a copy of their rows up to its step.

    The process holds ``out``'s lock (``vlmsafe_wrappers.runner.lock``) while it runs: a second
    ``train`` into the same directory raises ``RunDirLocked`` naming the holder. A write that
    fails for want of space (or the file size limit) raises ``DiskFullError`` naming the file,
    the last complete checkpoint and how to resume.

    ``track``: an experiment tracker (``"wandb"``; ``runner.tracking``) that receives every logged
    key through its TensorBoard sync, in ``wandb/`` beside ``out``, resumed with the run; ``track_project`` its
    project (default: ``$WANDB_PROJECT``, else "vlmsafe").

    With ``resume`` the run in ``out`` continues from its newest complete checkpoint until it
    has trained ``cfg.timesteps`` steps in total: model and optimizer, multiplier, gate, RNG
    states and every worker's seed schedule are restored, the episodes in progress restart from
    their own seeds, and the logs are checked against the checkpoint's copy (a cut or emptied
    log is restored from it) and truncated back to its step. ``cfg`` must equal the run's
    configuration but for ``RESUMABLE_FIELDS``; a run killed before its first checkpoint starts
    again from step 0 in the same directory, and so does one killed before it wrote its
    ``config.json`` (or a directory that holds no run at all): ``resume`` never fails for want
    of a run, so a retry loop can always pass it. A damaged checkpoint (a file that no longer
    matches its manifest) is named as such.

    Example:
        >>> train(TrainConfig(env="highway-fast-v0", method="ppolag", timesteps=4000), "runs/ppolag-0")  # doctest: +SKIP
    """
    from vlmsafe_wrappers.runner.lock import DirLock

    run = RunDir(out)
    created = _folders_to_create(run.root)  # made by the lock below; removed again if the run writes nothing
    lock = DirLock(run.root, what="run directory").acquire()
    try:
        note = lock.takeover_note()
        if note:
            print(note)
        try:
            return _train(cfg, run, progress_bar, resume, scorer, keep_checkpoints, track, track_project)
        except OSError as error:
            if isinstance(error, DiskFullError) or error.errno in DISK_FULL_ERRNOS:
                raise _disk_full_stop(run, error, keep_checkpoints) from error
            raise
    except BaseException:
        if created:
            _remove_if_only_the_lock(run.root, lock, created)
        raise
    finally:
        lock.release()


def _folders_to_create(folder: Path) -> list[Path]:
    """The folders that making ``folder`` creates, deepest first (none if it exists)."""
    missing = []
    while not os.path.lexists(folder) and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    return missing


def _remove_if_only_the_lock(root: Path, lock: Any, created: list[Path]) -> None:
    """After a failed start into a folder ``train`` made: remove it if it holds only the lock, so a retry is clean.

    A folder that held anything else (a seeds.json, a checkpoint, a file of the user's) is left
    as it is; so is every folder that existed before ``train`` was called.
    """
    from vlmsafe_wrappers.runner.lock import LOCK_FILE

    try:
        if {entry.name for entry in os.scandir(root)} != {LOCK_FILE}:
            return
        os.unlink(root / LOCK_FILE)  # still held: no other process may have started in it
    except OSError:
        return
    lock.release()
    for folder in created:  # deepest first; one that someone else has put something in stays
        try:
            folder.rmdir()
        except OSError:
            return


def _stale_copies(run: RunDir, checkpoint: Any) -> list[Path]:
    """The top-level copies (``model.zip``, ``lagrange.json``) that are not the checkpoint's files."""
    return [path for path in (run.model, run.lagrange)
            if checkpoint.has(path.name) and _sha256_of(path) != checkpoint.files[path.name]["sha256"]]


def _disk_full_stop(run: RunDir, error: OSError, keep: int) -> DiskFullError:
    """The error a training stopped by a full disk raises: the file, the intact checkpoint, how to go on."""
    from vlmsafe_wrappers.runner.checkpoint import CheckpointStore

    if isinstance(error, DiskFullError):
        first, path = str(error), error.path
    else:  # a write without a name of its own (TensorBoard's thread, a library's)
        path = Path(error.filename) if error.filename else run.root
        first = f"{os.strerror(error.errno)} writing {error.filename or 'a file in ' + str(run.root)}"
    latest = CheckpointStore(run.checkpoints, keep=keep).latest()
    if latest is None:
        kept = "No checkpoint was complete yet, so nothing trained is kept"
        then = "starts the run again from step 0"
    else:
        kept = f"The last complete checkpoint, step {latest.step} ({latest.path}), is intact"
        stale = _stale_copies(run, latest)
        if stale:
            names = " and ".join(p.name for p in stale)
            kept += (f"; {names} at the top of the run {'is' if len(stale) == 1 else 'are'} older than it "
                     f"(`vlmsafe eval` uses the checkpoint's model, and the resume rewrites {names})")
        then = f"continues from step {latest.step}"
    message = (f"training stopped: {first}. {kept}. Free some space (or raise the file size limit) and "
               f"`vlmsafe train --resume --out {run.root}` {then}")
    return DiskFullError(error.errno, path, message)


def _expected_progress_steps(cfg: TrainConfig, step: int) -> list[int] | None:
    """The ``time/total_timesteps`` of every progress.csv row up to ``step``, where they are known.

    On-policy algorithms write one row per rollout (``_log_interval``: A2C too), so one per
    ``steps_per_epoch`` steps; off-policy ones one per multiplier update, written by the callback.
    """
    if cfg.algo in ("sac", "td3"):
        return None
    every = getattr(cfg, "steps_per_epoch", None) or cfg.n_steps
    return list(range(every, step + 1, every))


#: What the start of a run writes before its config.json (a kill in the first seconds leaves some of it).
_START_FILES = frozenset({"seeds.json", "gate.json", "progress.csv", "episodes.csv"})


def _is_start_of_a_run(name: str) -> bool:
    from vlmsafe_wrappers.runner.tracking import TRACKER_DIRS

    if name in _START_FILES or name in TRACKER_DIRS or name.startswith("events.out.tfevents."):
        return True
    # fileio's temporary file of an atomic write that a kill interrupted: ".seeds.json.<random>.tmp"
    return any(name.startswith(f".{start}.") and name.endswith(".tmp") for start in _START_FILES | {"config.json"})


def _refuse_config_less_run(run: RunDir, store: Any) -> None:
    """A directory without config.json may be started from 0 only if it holds nothing trained."""
    trained = [p for p in (run.model, run.lagrange) if p.is_file()] + [p for p, _ in store.problems()]
    trained += [c.path for c in store.complete()]
    if trained:
        copy = next((c for c in store.complete() if c.has("config.json")), None)
        fix = (f"copy {copy.path / 'config.json'} to {run.config} (the newest checkpoint's copy, step {copy.step}) "
               f"and run the same command again to resume from that checkpoint" if copy is not None else
               "no checkpoint keeps a copy of it, so restore config.json from a backup")
        shown = ", ".join(str(p.relative_to(run.root)) for p in trained[:4])
        raise StateFileError(f"cannot resume {run.root}: it holds what a run trained ({shown}) but no config.json "
                             f"(deleted?); {fix}, or train into another --out")


def _train(cfg: TrainConfig, run: RunDir, progress_bar: bool, resume: bool, scorer: Any,
           keep_checkpoints: int, track: str | None = None, track_project: str | None = None) -> RunDir:
    """``train`` with the run directory's lock held."""
    from stable_baselines3.common.callbacks import CallbackList

    from vlmsafe_wrappers.runner.checkpoint import (CheckpointCallback, CheckpointDamaged, CheckpointStore,
                                                    StopSignals, TrainingInterrupted, capture_state, checkpoint_files,
                                                    restore_state)
    from vlmsafe_wrappers.runner.lock import LOCK_FILE
    from vlmsafe_wrappers.runner.logs import (AppendCSVOutputFormat, ContinuingLogger, EpisodeLogCallback,
                                              ResumingTensorBoardOutputFormat, resume_log, rows_up_to, truncate_csv)

    store = CheckpointStore(run.checkpoints, keep=keep_checkpoints)
    checkpoint = None
    gate = None
    started = run.config.is_file()
    if resume and not started:
        # Killed before config.json was written, or never started: nothing trained, so it starts (a retry loop that
        # always passes --resume recovers from a kill in the first seconds).
        _refuse_config_less_run(run, store)
        leftovers = sorted(p.name for p in run.root.iterdir() if p.name != LOCK_FILE)
        foreign = [name for name in leftovers if not _is_start_of_a_run(name)]
        if foreign:
            raise FileExistsError(
                f"cannot resume {run.root}: it holds no config.json, and files a run does not write "
                f"({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''}), so it is not a run directory "
                f"(a mistyped --out?); pick the run's own directory, or a new one")
        if leftovers:
            print(f"note: {run.root} holds only the start of a run ({', '.join(leftovers)}; it was stopped before "
                  f"writing its config.json); training starts it from step 0")
        else:
            print(f"note: {run.root} holds no run yet; training starts it from step 0")
    elif resume:
        _check_resumable(run, cfg)
        cfg = _with_saved_fit(run, cfg)
        checkpoint = store.latest()
        problems = store.problems()
        for path, error in problems:
            if checkpoint is None or path.name > checkpoint.path.name:
                kind = "damaged" if isinstance(error, CheckpointDamaged) else "incomplete"
                print(f"note: skipping the {kind} checkpoint {path.name} ({error})")
        if checkpoint is None:
            damaged = [(path, error) for path, error in problems if isinstance(error, CheckpointDamaged)]
            if damaged:
                raise CheckpointDamaged(
                    f"cannot resume {run.root}: no complete checkpoint remains, its checkpoint "
                    + "; ".join(f"{path.name} is damaged ({error})" for path, error in damaged)
                    + f". Restore {'that folder' if len(damaged) == 1 else 'those folders'} from a backup; or, to "
                      f"train the run again from step 0, move {run.checkpoints} and {run.model} out of the run "
                      f"directory first")
            if run.model.is_file():
                if problems:
                    raise StateFileError(
                        f"cannot resume {run.root}: it has a model.zip but every checkpoint folder in "
                        f"{run.checkpoints} is incomplete ({'; '.join(str(e) for _, e in problems)}), so the run's "
                        f"trained state is gone; train into another --out")
                where = (f"its checkpoints folder {run.checkpoints} is missing" if not run.checkpoints.exists()
                         else f"{run.checkpoints} holds none")
                raise StateFileError(
                    f"cannot resume {run.root}: it has a model.zip but no complete checkpoint: {where} (deleted?, or "
                    f"a run of a vlmsafe-wrappers from before checkpoints), and model.zip alone cannot continue the run "
                    f"(a checkpoint also holds the seed-schedule, RNG and log state); restore {run.checkpoints} from a "
                    f"backup, or train into another --out (`vlmsafe eval {run.root}` still evaluates its model.zip)")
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
    if checkpoint is not None:
        # What `vlmsafe eval` reads must be the checkpoint the run continues from (also when nothing is left to train).
        for path in _stale_copies(run, checkpoint):
            print(f"note: {path} was not the newest checkpoint's (step {start}; the run stopped while copying it, "
                  f"e.g. on a full disk); rewritten from {checkpoint.path}")
            with disk_errors(path):
                atomic_write_bytes(path, checkpoint.read_bytes(path.name))
    if start >= cfg.timesteps:
        print(f"{run.root} has trained {start} steps, which reaches timesteps={cfg.timesteps}: nothing to train "
              f"(--timesteps is the run's total; raise it to train longer)")
        return run

    if checkpoint is not None:
        # The logs must hold every row up to the checkpoint: checked against its copy (repaired from it) before
        # anything is built, and cut back to its step (this segment writes the later rows again).
        where = f"checkpoint {checkpoint.path}"
        for path, column, expected in ((run.progress, "time/total_timesteps", _expected_progress_steps(cfg, start)),
                                       (run.episodes, "timesteps", None)):
            saved = checkpoint.read_bytes(path.name) if checkpoint.has(path.name) else None
            note = resume_log(path, column, start, saved, expected_steps=expected, checkpoint=where)
            if note:
                print(note)
        print(f"resuming {run.root} from its checkpoint at step {start}; training up to {cfg.timesteps} steps in total")
    from vlmsafe_wrappers.runner.autotau import resolve_tau

    asked = cfg
    resolved, tau_record = resolve_tau(cfg, run.root, run.read_config() if started else None, progress=progress_bar)
    training = build_training(resolved, gate=gate, progress=progress_bar, scorer=scorer)
    # What was fitted at the start (the surrogate VLM's model) is kept; tau stays as it was asked ("auto"), its value
    # goes into config.json's "tau".
    cfg = (dataclasses.replace(training.config, hyper=dict(asked.hyper), tau_from=asked.tau_from) if tau_record
           else training.config)
    config = _run_config(cfg, training.method)
    if tau_record is not None:
        config["tau"] = tau_record
    run.root.mkdir(parents=True, exist_ok=True)
    if not started:
        # A start from nothing: a seeds.json left by a start that never wrote its config.json trained nothing.
        pools = cfg.seed_pools().to_dict()
        if run.seeds.is_file() and read_json(run.seeds, "the run's seed pools") != json.loads(json.dumps(pools)):
            print(f"note: {run.seeds} (left by a start that was stopped before its config.json) held other seed "
                  f"pools; rewritten with this run's")
        with disk_errors(run.seeds):
            write_json(run.seeds, pools)
    elif not run.seeds.is_file():
        with disk_errors(run.seeds):
            write_json(run.seeds, cfg.seed_pools().to_dict())
    if training.gate is not None:
        with disk_errors(run.gate):
            write_json(run.gate, training.gate.to_dict())
    with disk_errors(run.config):
        write_json(run.config, config)
    state: dict[str, Any] | None = None
    if checkpoint is not None:
        training.model, state = restore_state(type(training.model), checkpoint, training.venv, training.callback,
                                              device=cfg.device)
    else:
        # Starting from step 0: any rows (and a cut-off row) are an earlier segment's.
        truncate_csv(run.progress, "time/total_timesteps", None)
        truncate_csv(run.episodes, "timesteps", None)
    progress_csv = AppendCSVOutputFormat(run.progress)
    iterations = 0 if state is None else state["iterations"]
    elapsed = 0.0 if state is None else state["elapsed_s"]
    # TensorBoard's event files are cut back like the CSVs: after the checkpoint's step, or all of
    # them when a run that never completed a checkpoint starts again.
    if checkpoint is not None:
        purge_step: int | None = start + 1
    else:
        purge_step = 0 if any(run.root.glob("events.out.tfevents.*")) else None
    from vlmsafe_wrappers.runner.tracking import start_tracking

    # Before the TensorBoard writer is made: W&B's sync patches the writer class.
    finish_tracking = start_tracking(track, run.root, config, project=track_project)
    tensorboard = ResumingTensorBoardOutputFormat(str(run.root), purge_step=purge_step)
    logger = ContinuingLogger(str(run.root), [progress_csv, tensorboard],
                              offsets={"time/iterations": iterations, "time/time_elapsed": int(elapsed)})
    training.model.set_logger(logger)
    if state is not None:
        logger.restore_pending(state["logger_pending"])
    episodes = EpisodeLogCallback(run.episodes)

    def write_checkpoint(snapshot: dict[str, Any]) -> None:
        step = snapshot["num_timesteps"]
        # The logs' rows up to the step go into the checkpoint: a resume checks the run's logs against them.
        logs = {"progress.csv": rows_up_to(run.progress, "time/total_timesteps", step).encode("utf-8"),
                "episodes.csv": rows_up_to(run.episodes, "timesteps", step).encode("utf-8")}
        files = checkpoint_files(training.model, snapshot, training.gate, config, logs=logs)
        store.write(step, files)
        progress_csv.sync()
        episodes.sync()
        # What `vlmsafe eval` and `report` read: copies of the newest complete checkpoint.
        for path in (run.model, run.lagrange):
            with disk_errors(path):
                atomic_write_bytes(path, files[path.name])

    saver = CheckpointCallback(write_checkpoint, cfg.checkpoint_every, training.callback, iterations=iterations,
                               elapsed_s=elapsed, last_step=None if checkpoint is None else start)
    with StopSignals() as stop:
        saver.stop = stop
        failed = False
        try:
            # One progress.csv row per multiplier update, as Training.learn: A2C's own default (100) would
            # write one per 100 updates.
            training.model.learn(cfg.timesteps - start, callback=CallbackList([training.callback, episodes, saver]),
                                 progress_bar=progress_bar, reset_num_timesteps=checkpoint is None,
                                 log_interval=_log_interval(training.model))
            if saver.stopped:
                final = saver.stop_state  # the rollout start's snapshot (None: written there already)
            elif training.model.num_timesteps != saver.last_step:
                final = capture_state(training.model, training.callback, saver.iterations, saver.elapsed_s())
            else:
                final = None
            if final is not None:
                write_checkpoint(final)
                saver.last_step = final["num_timesteps"]
        except BaseException:
            failed = True
            raise
        finally:
            _close_all([episodes.close, logger.close, training.venv.close, finish_tracking], raise_first=not failed)
    if saver.last_step is not None:
        # A stop drops the partial rollout: its rows would be written again by the resumed run.
        truncate_csv(run.progress, "time/total_timesteps", saver.last_step)
        truncate_csv(run.episodes, "timesteps", saver.last_step)
    if saver.stopped:
        raise TrainingInterrupted(stop.requested, run.root, saver.last_step)
    return run


def _close_all(closers: list[Callable[[], None]], raise_first: bool) -> None:
    """Call every closer; the first error is raised afterwards, unless an error is on its way already."""
    first: BaseException | None = None
    for close in closers:
        try:
            close()
        except Exception as error:  # noqa: BLE001 - every part is closed; the error that stopped training wins
            first = first or error
    if first is not None and raise_first:
        raise first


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
        # The policy's actions reach the env as in training.
        env = CostBudget(apply_clip_actions(make_env(cfg.env, **kwargs), cfg.env, cfg.clip_actions),
                         cost_limit=cfg.cost_limit)
        if scored:
            env = RenderFrame(env, size=cfg.frame_size, every=cfg.frame_every)
        return env

    return make
