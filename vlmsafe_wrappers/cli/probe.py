"""``vlmsafe probe``: the danger signal of a configuration on a policy's frames, against the simulator's cost."""

from __future__ import annotations

import argparse

HELP = "measure a danger signal against the simulator's cost before training (AUC, tau, gate, eta2's share)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vlmsafe_wrappers.cli.flags import add_scorer_arguments
    from vlmsafe_wrappers.runner.methods import METHODS

    parser.add_argument("--env", required=True, help="env id (e.g. vlmsafe/CarReach-v0)")
    parser.add_argument("--method", default="vlmppolag+conf", choices=list(METHODS),
                        help="the method whose signal, gate and multiplier to probe (default: vlmppolag+conf)")
    add_scorer_arguments(parser)
    parser.add_argument("--steps-per-epoch", type=int, default=None, help="the multiplier's epoch length in steps")
    parser.add_argument("--env-kwargs", type=str, default=None, help="JSON keyword arguments of the env")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random policy (default 0)")
    parser.add_argument("--policy", default="random", help="random (default) or a run directory whose policy to roll")
    parser.add_argument("--frames", type=int, default=500, help="steps to probe (default 500, the paper's |B|)")
    parser.add_argument("--horizon", type=int, default=10,
                        help="K: a step counts as unsafe when a cost occurs within its next K steps (default 10)")
    gate = parser.add_mutually_exclusive_group()
    gate.add_argument("--gate", default=None, help="a ConfidenceGate file (gate.json of a run) to weight with")
    gate.add_argument("--calibrate", action="store_true", help="calibrate the gate as training does (random policy)")
    parser.add_argument("--out", required=True, help="folder for probe.json, probe.md, probe.png")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from vlmsafe_wrappers.cli.flags import config_values
    from vlmsafe_wrappers.runner.config import resolve_train_config
    from vlmsafe_wrappers.runner.inputs import CommandLineError, check_env, check_output_dir, check_scorer_factory
    from vlmsafe_wrappers.runner.probe import probe_config
    from vlmsafe_wrappers.validation import check_positive_int

    from vlmsafe_wrappers.runner.methods import get_method

    if not get_method(args.method).uses_vlm:
        raise CommandLineError(f"method (--method) {args.method!r} uses no VLM signal, so there is nothing to probe; "
                               f"give a method that does (e.g. --method vlmppolag+conf)")
    check_positive_int(args.frames, "frames (--frames)")
    check_positive_int(args.horizon, "horizon (--horizon)")
    values = {"env": args.env, "method": args.method, "seed": args.seed,
              **config_values(args, ("scorer", "clip_model", "clip_pretrained", "prompts", "preset", "cost_limit",
                                     "steps_per_epoch", "scorer_kwargs", "env_kwargs", "hyper"))}
    try:
        cfg = resolve_train_config({}, values, where="flags")
    except ValueError as exc:
        raise CommandLineError(str(exc)) from None
    check_scorer_factory(cfg.resolved_scorer(), cfg.scorer_kwargs)
    check_env(cfg.env, cfg.env_kwargs)
    check_output_dir(args.out, "--out")
    result = probe_config(cfg, args.out, policy=args.policy, n_frames=args.frames, horizon=args.horizon,
                          gate_path=args.gate, calibrate=args.calibrate, progress=not args.no_progress)
    def show(value: float | None, spec: str = ".3f") -> str:
        return "undefined" if value is None else format(value, spec)

    share = None if result.eta2_step_share is None else 100 * result.eta2_step_share
    print(f"probe of {cfg.method} ({cfg.resolved_scorer()}) on {cfg.env}, {result.n_frames} frames, "
          f"{result.n_cost_events} cost steps: AUC c_vlm {show(result.auc_c_vlm)}, suggested tau "
          f"{show(result.suggested_tau)}, eta2 share of the step {show(share, '.3g')}%; written to "
          f"{args.out}/probe.json, probe.md, probe.png")
    for sentence in result.sentences:
        print(f"- {sentence}")
    return 0
