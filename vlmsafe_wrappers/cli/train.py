"""``vlmsafe train``: one of the paper's methods on an env, written to a run directory."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import tempfile
from pathlib import Path

from vlmsafe_wrappers.fileio import read_json
from vlmsafe_wrappers.runner.algorithms import ALGOS
from vlmsafe_wrappers.runner.methods import METHODS

HELP = "train a method of the paper (ppo, ppolag, ..., vlmppolag+conf) and write a run directory"

#: Torch's intra-op threads unless --torch-threads says otherwise: one per process. The MLPs of
#: these policies are too small to gain from more, and torch's own default (one per core) made
#: the paper preset on CarReach 10x slower on a busy 2-core machine (docs/performance.md).
DEFAULT_TORCH_THREADS = 1


def _pretrained(value: str) -> str | None:
    return None if value.lower() == "none" else value


def _seed_range(value: str) -> list[int]:
    from vlmsafe_wrappers.validation import parse_seed_range

    try:
        return parse_seed_range(value, "")  # argparse names the flag
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _seconds_or_none(value: str) -> float | None:
    if value.lower() == "none":
        return None
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds or 'none', got {value!r}") from None


def _episodes_or_none(value: str) -> int | None:
    if value.lower() == "none":
        return None
    try:
        return int(value)  # TrainConfig says what is wrong with a number < 1
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of episodes or 'none', got {value!r}") from None


def _scorer(value: str) -> str:
    from vlmsafe_wrappers.runner.scorers import scorer_argument

    return scorer_argument(("clip", "oracle", "surrogate", "yesno", "none"))(value)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="highway-fast-v0", help="Gymnasium id (default: highway-fast-v0)")
    parser.add_argument("--method", default="vlmppolag+conf", choices=list(METHODS),
                        help="method (default: vlmppolag+conf); it picks its algorithm: a method defined on one "
                             "(cpo for the cpo* methods) runs on it, the others on ppo unless --algo says otherwise")
    parser.add_argument("--timesteps", type=int, default=20_000,
                        help="environment steps of the whole run; a --resume trains up to this total (default: 20000)")
    parser.add_argument("--seed", type=int, default=0, help="run seed (default: 0)")
    parser.add_argument("--out", required=True, help="run directory to write")
    parser.add_argument("--scorer", type=_scorer, default=None,
                        help="VLM scorer: clip, oracle (privileged simulator state of vlmsafe/* envs, not a VLM), "
                             "surrogate (the oracle through a declared VLM-like noise model, not a VLM; settings in "
                             "--scorer-kwargs), yesno (a chat VLM asked yes/no, --vlm-model), none, or a factory "
                             "package.module:factory; default: clip for methods that use a VLM")
    parser.add_argument("--vlm-model", default=None, metavar="NAME_OR_PATH",
                        help="--scorer yesno: a transformers chat VLM, hub id (Qwen/Qwen2-VL-7B-Instruct) or local "
                             "directory")
    parser.add_argument("--vlm-dtype", default=None, choices=["fp16", "bf16", "fp32"],
                        help="--scorer yesno: the model's dtype (default: fp16 on CUDA, fp32 on CPU)")
    parser.add_argument("--clip-model", default="ViT-B-32", help="open_clip architecture (default: ViT-B-32)")
    parser.add_argument("--clip-pretrained", type=_pretrained, default="openai",
                        help="open_clip pretrained tag, a local checkpoint path, or 'none' for random weights (tests only)")
    parser.add_argument("--prompts", default=None,
                        help="prompt set (default: racing on the vlmsafe/RaceTrack levels, driving elsewhere)")
    parser.add_argument("--n-envs", type=int, default=1, help="parallel envs (default: 1)")
    parser.add_argument("--subproc", action="store_true", help="run the envs in subprocesses (SubprocVecEnv)")
    parser.add_argument("--calibrate", action=argparse.BooleanOptionalAction, default=None,
                        help="calibrate the gate on random-policy frames first (default: yes for a method with a "
                             "confidence gate, as the paper's headline row; --no-calibrate keeps the prior gate)")
    parser.add_argument("--calibration-frames", type=int, default=500, help="calibration buffer size (default: 500)")
    parser.add_argument("--calibrate-from", default=None, metavar="RUN_DIR",
                        help="gather the gate's calibration buffer with this trained run's policy instead of a random "
                             "one (which may never near a hazard: a degenerate buffer)")
    parser.add_argument("--tau-from", default=None, metavar="RUN_DIR",
                        help="with --hyper '{\"tau\": \"auto\"}': the run whose policy the start-of-run probe rolls "
                             "to set tau (default: a random policy); tau = the median c_vlm before a cost")
    parser.add_argument("--tau-frames", type=int, default=2000,
                        help="with tau auto: the steps the start-of-run probe rolls (default: 2000)")
    parser.add_argument("--frame-every", type=int, default=1, help="score every k-th frame (default: 1)")
    parser.add_argument("--frame-size", type=int, default=224, help="frame side in pixels (default: 224)")
    parser.add_argument("--overlap", action="store_true",
                        help="score step t's frames in the background while the envs compute step t+1 (ppo/a2c, clip)")
    parser.add_argument("--scorer-service", nargs="?", const="node", default="own", choices=["node", "own"],
                        metavar="node|own",
                        help="score frames in this node's one scorer service, shared by every run on the node that "
                             "uses the same scorer (started by the first; the scores are the run's own); 'own' (the "
                             "default) loads a scorer in this run")
    parser.add_argument("--n-steps", type=int, default=None,
                        help="steps per env per rollout, SB3's n_steps (default: 2000, unless --steps-per-epoch); "
                             "a rollout is n_steps x n_envs steps")
    parser.add_argument("--steps-per-epoch", type=int, default=None,
                        help="steps per rollout (epoch) over all envs, OmniSafe's steps_per_epoch (the paper preset: "
                             "2000); each env collects steps_per_epoch / n_envs. Give this or --n-steps")
    parser.add_argument("--cost-limit", type=float, default=25.0, help="cost budget d (default: 25)")
    parser.add_argument("--obs-normalize", action=argparse.BooleanOptionalAction, default=False,
                        help="normalize observations by running statistics, saved in each checkpoint and frozen for "
                             "evaluation, as OmniSafe does (the omnisafe preset turns it on; default: off)")
    parser.add_argument("--obs-clip", type=float, default=5.0,
                        help="--obs-normalize: clip normalized observations to [-x, x] (default: 5, OmniSafe's)")
    parser.add_argument("--clip-actions", action=argparse.BooleanOptionalAction, default=True,
                        help="clip each sampled action to the Box action space before env.step, as SB3 does "
                             "(default); --no-clip-actions passes it as it is, as OmniSafe does (the omnisafe "
                             "preset): MuJoCo clamps the control, its control cost sees the raw action")
    parser.add_argument("--cost-window", type=_episodes_or_none, default=None, metavar="EPISODES",
                        help="J_C for the multiplier (and CPO's constraint) over the last N finished episodes, "
                             "across epochs, as OmniSafe (the omnisafe preset: 50, its benchmark's window); "
                             "'none': the epoch's episodes (default: none)")
    parser.add_argument("--algo", choices=list(ALGOS), default=None,
                        help="SB3 algorithm (default: the method's own, e.g. cpo for the cpo* methods, else ppo); "
                             "override it for a method that has none of its own, e.g. --method ppolag --algo a2c")
    parser.add_argument("--critic", choices=["penalized", "separate"], default=None,
                        help="separate: PPOLag, a cost critic and (A_R - lambda A_C) / (1 + lambda) as in the paper; "
                             "penalized: one critic on (r - lambda c) / (1 + lambda); default: separate for the "
                             "Lagrangian methods on ppo, penalized otherwise")
    parser.add_argument("--train-seeds", type=_seed_range, default=None, help="training reset seeds START:STOP (default 0:1000)")
    parser.add_argument("--hyper", type=json.loads, default={},
                        help='method hyperparameter overrides as JSON, e.g. \'{"eta2": 0.02}\'')
    parser.add_argument("--env-kwargs", type=json.loads, default={},
                        help='keyword arguments for gym.make as JSON, e.g. \'{"width": 64, "height": 64}\'')
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --out from its newest complete checkpoint, up to --timesteps in total; "
                             "options not given take the run's saved values, and a given option that differs from "
                             "them (env, method, seeds, budget, n_envs, a hyperparameter, ...) is refused")
    parser.add_argument("--checkpoint-every", type=int, default=50_000,
                        help="steps between checkpoints, written at a rollout boundary (0: only at the end and on "
                             "SIGINT/SIGTERM, which always write one; default: 50000)")
    parser.add_argument("--worker-timeout", type=_seconds_or_none, default=60.0, metavar="SECONDS",
                        help="stop the run, naming the env, when one step or reset takes longer than this (a hung "
                             "or SIGSTOPped --subproc worker, or a hung env in this process); 'none' waits for ever "
                             "(default: 60)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--torch-threads", type=int, default=DEFAULT_TORCH_THREADS, metavar="N",
                        help=f"threads torch may use (default: {DEFAULT_TORCH_THREADS}: the policy's MLPs gain nothing "
                             f"from more, and on a busy machine torch's own one per core was 10x slower; a CLIP scorer "
                             f"on the CPU of an otherwise idle machine may score faster with one per core)")
    parser.add_argument("--track", default=None, choices=["wandb"],
                        help="send every logged key to an experiment tracker through its TensorBoard sync (wandb: "
                             "W&B, in wandb/ beside the run directory; WANDB_MODE=offline writes it to disk for a later "
                             "`wandb sync`)")
    parser.add_argument("--track-project", default=None, metavar="NAME",
                        help="with --track: the tracker's project (default: $WANDB_PROJECT, else vlmsafe)")
    parser.add_argument("--trust-code", action="store_true",
                        help="import the code that --config or, with --resume, the run's config.json names (a scorer "
                             "package.module:factory, an env id module:EnvName) without giving it again as --scorer "
                             "or --env; only for files you trust (it does not make model.zip, a pickle, safe)")
    from vlmsafe_wrappers.runner.config import add_config_arguments

    add_config_arguments(parser)  # --config, --preset, algorithm flags; must come after every other flag
    from vlmsafe_wrappers.cli.errors import accept_negative_ranges

    accept_negative_ranges(parser)  # --train-seeds -5:3 reaches _seed_range, which says seeds are >= 0


@contextlib.contextmanager
def _saved_config_as_base(args: argparse.Namespace):
    """On ``--resume`` without ``--config``, the run's own config.json is the base the given flags override.

    So ``vlmsafe train --resume --out RUN`` continues RUN as it was started, ``--timesteps N`` raises
    its total, and a flag that changes anything else is refused by ``train`` naming the difference.
    """
    # `is not True`: until train_config_from_args runs, a flag not given holds a (truthy) "not given" marker.
    if args.resume is not True or getattr(args, "config", None):
        yield
        return
    from vlmsafe_wrappers.runner.config import dump_yaml, upgrade_saved_train_config
    from vlmsafe_wrappers.runner.rundir import RunDir

    run = RunDir(args.out)
    if not run.config.is_file():
        yield  # train() says that there is nothing to resume
        return
    # A run saved before steps_per_epoch existed held the total in n_steps.
    saved = upgrade_saved_train_config(run.read_config()["train_config"])
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"{run.root.name}-config.yaml"
        path.write_text(dump_yaml(saved), encoding="utf-8")
        args.config = str(path)
        try:
            yield
        finally:
            args.config = None


def _check_trusted_code(cfg, args: argparse.Namespace, source: str | None) -> None:
    """A scorer or env import path that came from a file (not a flag) is imported only with --trust-code.

    Flags override the file, so a path the file names that no flag gave is the file's own:
    ``--config FILE``, or on ``--resume`` without one the run's ``config.json``.
    """
    from vlmsafe_wrappers.runner.trust import check_trusted, code_paths

    where, what = (source, "config file") if source else (str(Path(args.out) / "config.json"), "run directory")
    check_trusted(code_paths(cfg), given={"scorer": args.scorer, "env": args.env}, trust_code=args.trust_code,
                  where=where, what=what)


def _refuse_render_mode(env_kwargs) -> None:
    """``render_mode`` in the env's keywords: training chooses it (rgb_array frames where a scorer reads them)."""
    from vlmsafe_wrappers.runner.inputs import CommandLineError

    mode = env_kwargs.get("render_mode", "rgb_array") if isinstance(env_kwargs, dict) else "rgb_array"
    if mode != "rgb_array":
        raise CommandLineError(f"env_kwargs (--env-kwargs) render_mode={mode!r}: training makes its envs itself, "
                               f"rendering 'rgb_array' frames where a scorer reads them and nothing otherwise (a "
                               f"{mode!r} render would open windows or slow every step); drop render_mode")


def _check_before_training(cfg, args: argparse.Namespace) -> None:
    """Mistakes that would surface deep inside SB3 or gym.make, or after minutes of training, said in flag terms."""
    from vlmsafe_wrappers.runner.inputs import (check_checkpoint_path, check_env, check_env_gives_cost,
                                                check_numpy_seed, check_output_dir, check_scorer_factory)

    check_numpy_seed(cfg.seed, "seed", "--seed")
    from vlmsafe_wrappers.runner.inputs import CommandLineError
    from vlmsafe_wrappers.runner.tracking import check_tracker

    if args.track_project is not None and args.track is None:
        raise CommandLineError("--track-project names the tracker's project, but no --track was given, so it would be "
                               "ignored: add --track wandb or drop --track-project")
    check_tracker(args.track)
    check_scorer_factory(cfg.resolved_scorer(), cfg.scorer_kwargs)  # first: importing its module may register envs
    check_env(cfg.env, cfg.env_kwargs)
    if cfg.resolved_scorer() == "clip":
        check_checkpoint_path(cfg.clip_pretrained)
    if not args.resume:  # a resumed run's folder is checked by train(), which says why it cannot resume
        _refuse_render_mode(cfg.env_kwargs)
        check_output_dir(args.out, "--out")
        # Last: it builds the env once (a resumed run's env gave a cost when it trained).
        check_env_gives_cost(cfg.env, cfg.env_kwargs, cfg.train_seeds[0])


def run(args: argparse.Namespace) -> int:
    from vlmsafe_wrappers.runner.config import train_config_from_args
    from vlmsafe_wrappers.runner.training import train

    source = args.config  # before the saved config becomes a --config of its own
    with _saved_config_as_base(args):
        cfg = train_config_from_args(args)  # preset < --config FILE < the flags given
    _check_trusted_code(cfg, args, source)  # before _check_before_training imports the scorer's and env's modules
    _check_before_training(cfg, args)
    from vlmsafe_wrappers.validation import check_positive_int

    check_positive_int(args.torch_threads, "torch_threads (--torch-threads)")
    scorer = cfg.resolved_scorer()
    what = {"clip": f"CLIP {cfg.clip_model} weights {cfg.clip_pretrained or 'RANDOM (not a real VLM signal)'}",
            "oracle": "the PRIVILEGED ORACLE (simulator state, not a VLM)", "none": "no VLM",
            "surrogate": "the SURROGATE VLM (oracle + declared noise; not a VLM)"}.get(
        scorer, f"the scorer {scorer}")
    print(f"training {cfg.method} on {cfg.env} for {cfg.timesteps} steps with {what}; run directory {args.out}")
    import torch

    torch.set_num_threads(args.torch_threads)  # the run's config.json records it (torch_threads)
    from vlmsafe_wrappers.runner.checkpoint import TrainingInterrupted

    try:
        run_dir = train(cfg, args.out, progress_bar=not args.no_progress, resume=args.resume, track=args.track,
                        track_project=args.track_project)
    except TrainingInterrupted as stopped:
        print(f"stopped: {stopped}", file=sys.stderr)
        return stopped.exit_code
    state = read_json(run_dir.lagrange, "the run's multiplier state")
    print(f"done: lambda = {state['rule']['state'].get('lambda', float('nan')):.4g}; wrote {run_dir.root}")
    return 0
