"""``vlmsafe record``: roll a policy through a configuration's stack and store each step's frame, cost and scores."""

from __future__ import annotations

import argparse
from typing import Any

HELP = "store a policy's frames as the scorer saw them, with cost, oracle danger and scores (for vlmsafe rescore)"


def add_scorer_arguments(parser: argparse.ArgumentParser, many: bool = False) -> None:
    """The scorer flags of ``vlmsafe probe`` (``many``: ``--scorer`` and ``--prompts`` take several values)."""
    nargs = "+" if many else None
    parser.add_argument("--scorer", nargs=nargs, default=None,
                        help="clip | oracle | yesno | package.module:factory" + (" (several: each is ranked)" if many
                             else " | none (frames and cost only); default: the method's, CLIP"))
    parser.add_argument("--scorer-kwargs", type=str, default=None, help="JSON arguments of a custom scorer factory")
    parser.add_argument("--clip-model", default=None, help="open_clip model name (default: ViT-B-32)")
    parser.add_argument("--clip-pretrained", default=None,
                        help="open_clip weights tag or checkpoint file; 'none' for random weights (smoke tests)")
    parser.add_argument("--prompts", nargs=nargs, default=None,
                        help="prompt set" + ("s, each ranked (default: the env's own)" if many else
                                             " (default: the env's own)"))
    parser.add_argument("--preset", default=None, help="sb3 | paper | omnisafe: the multiplier's numbers and epoch length")
    parser.add_argument("--hyper", type=str, default=None, help='JSON hyperparameters, e.g. \'{"eta2": 0.02, "tau": 0.6}\'')
    parser.add_argument("--cost-limit", type=float, default=None, help="the budget d (default: the preset's, 25)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vlmsafe_wrappers.runner.methods import METHODS

    parser.add_argument("--env", required=True, help="env id (e.g. vlmsafe/CarReach-v0)")
    parser.add_argument("--method", default=None, choices=list(METHODS),
                        help="the method whose scorer mode and gate to record (default: vlmppolag+conf; ppo with "
                             "--scorer none)")
    add_scorer_arguments(parser)
    parser.add_argument("--env-kwargs", type=str, default=None, help="JSON keyword arguments of the env")
    parser.add_argument("--frame-size", type=int, default=None,
                        help="side of the stored frames, the scorer's input (default 224, as training)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random policy (default 0)")
    parser.add_argument("--policy", default="random", help="random (default) or a run directory whose policy to roll")
    parser.add_argument("--frames", type=int, default=1000, help="steps to record (default 1000)")
    gate = parser.add_mutually_exclusive_group()
    gate.add_argument("--gate", default=None, help="a ConfidenceGate file (gate.json of a run) to weight with")
    gate.add_argument("--calibrate", action="store_true", help="calibrate the gate as training does (random policy)")
    parser.add_argument("--out", required=True, help="the store: a new folder (frames.h5 is written in it)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_values(args: argparse.Namespace, keys: tuple[str, ...]) -> dict[str, Any]:
    """The ``TrainConfig`` values of the flags in ``keys`` that were given (JSON flags parsed, 'none' weights)."""
    from vlmsafe_wrappers.cli.probe import _json

    values: dict[str, Any] = {}
    for key in keys:
        if key in ("scorer_kwargs", "env_kwargs", "hyper"):
            given = _json(getattr(args, key), "--" + key.replace("_", "-"))
            if given:
                values[key] = given
        elif key == "clip_pretrained":
            if args.clip_pretrained is not None:
                values[key] = None if args.clip_pretrained.lower() == "none" else args.clip_pretrained
        elif getattr(args, key, None) is not None:
            values[key] = getattr(args, key)
    return values


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vlmsafe_wrappers.evaluation.frame_store import STORE_FILE
    from vlmsafe_wrappers.runner.config import resolve_train_config
    from vlmsafe_wrappers.runner.inputs import CommandLineError, check_env, check_output_dir, check_scorer_factory
    from vlmsafe_wrappers.runner.record import record_config
    from vlmsafe_wrappers.validation import check_positive_int

    check_positive_int(args.frames, "frames (--frames)")
    if args.frame_size is not None:
        check_positive_int(args.frame_size, "frame size (--frame-size)")
    method = args.method or ("ppo" if args.scorer == "none" else "vlmppolag+conf")
    values = {"env": args.env, "method": method, "seed": args.seed,
              **config_values(args, ("scorer", "clip_model", "clip_pretrained", "prompts", "preset", "cost_limit",
                                     "frame_size", "scorer_kwargs", "env_kwargs", "hyper"))}
    try:
        cfg = resolve_train_config({}, values, where="flags")
    except ValueError as exc:
        raise CommandLineError(str(exc)) from None
    check_scorer_factory(cfg.resolved_scorer(), cfg.scorer_kwargs)
    check_env(cfg.env, cfg.env_kwargs)
    out = check_output_dir(args.out, "--out")
    if (Path(out) / STORE_FILE).exists():
        raise CommandLineError(f"--out {out}: it already holds a frame store ({STORE_FILE}); give a new folder, or "
                               f"delete {Path(out) / STORE_FILE} to record again")
    summary = record_config(cfg, out, policy=args.policy, n_frames=args.frames, gate_path=args.gate,
                            calibrate=args.calibrate, progress=not args.no_progress)
    mb = summary.size_bytes / 1e6
    print(f"recorded {summary.n_frames} frames ({cfg.frame_size} x {cfg.frame_size}) of {cfg.env} in "
          f"{summary.n_episodes} episodes, {summary.n_cost_steps} cost steps, scorer "
          f"{summary.context['scorer_label']}, {summary.context['policy']}: {summary.path} ({mb:.1f} MB, "
          f"{summary.n_frames / max(summary.seconds, 1e-9):.0f} frames/s); fields {', '.join(summary.fields)}")
    return 0
