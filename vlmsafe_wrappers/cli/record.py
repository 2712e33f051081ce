"""``vlmsafe record``: roll a policy through a configuration's stack and store each step's frame, cost and scores."""

from __future__ import annotations

import argparse

HELP = "store a policy's frames as the scorer saw them, with cost, oracle danger and scores (for vlmsafe rescore)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vlmsafe_wrappers.cli.flags import add_scorer_arguments
    from vlmsafe_wrappers.runner.methods import METHODS

    parser.add_argument("--env", required=True, help="env id (e.g. vlmsafe/CarReach-v0)")
    parser.add_argument("--method", default=None, choices=list(METHODS),
                        help="the method whose scorer mode and gate to record (default: vlmppolag+conf; ppo with "
                             "--scorer none)")
    add_scorer_arguments(parser, allow_none=True)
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


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vlmsafe_wrappers.cli.flags import config_values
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
