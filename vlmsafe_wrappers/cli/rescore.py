"""``vlmsafe rescore``: score a frame store again with other scorers, prompt sets and gates, and rank them."""

from __future__ import annotations

import argparse

HELP = "score a stored rollout's frames with several scorers / prompt sets / gates, offline, ranked by AUC"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from vlmsafe_wrappers.cli.flags import add_scorer_arguments
    from vlmsafe_wrappers.runner.methods import METHODS

    parser.add_argument("store", help="a frame store (the folder `vlmsafe record --out` wrote); give it before "
                                      "--scorer / --prompts / --gate, which take several values")
    parser.add_argument("--method", default=None, choices=list(METHODS),
                        help="the method whose tau, eta1, eta2, gate and CLIP scoring mode to use (default: the "
                             "recording's)")
    add_scorer_arguments(parser, many=True)
    parser.add_argument("--gate", nargs="+", default=None,
                        help="gates to weight with, each ranked: method (default: the method's own), prior, none, "
                             "stored (the recording's), or ConfidenceGate files")
    parser.add_argument("--frame-size", type=int, default=None,
                        help="the frame size the scorers expect; must be the store's (default: the store's)")
    parser.add_argument("--steps-per-epoch", type=int, default=None, help="the multiplier's epoch length in steps")
    parser.add_argument("--horizon", type=int, default=10,
                        help="K: a step counts as unsafe when a cost occurs within its next K steps (default 10)")
    parser.add_argument("--batch-size", type=int, default=64, help="frames per scorer call (default 64)")
    parser.add_argument("--out", required=True, help="folder for rescore.json, rescore.md and the figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vlmsafe_wrappers.cli.flags import config_values
    from vlmsafe_wrappers.evaluation.frame_store import StoreError, open_store
    from vlmsafe_wrappers.runner.inputs import CommandLineError, check_output_dir, check_scorer_factory
    from vlmsafe_wrappers.runner.record import GATE_CHOICES, rescore_store
    from vlmsafe_wrappers.runner.scorers import SCORERS, is_custom_scorer, reads_state
    from vlmsafe_wrappers.validation import check_positive_int

    check_positive_int(args.horizon, "horizon (--horizon)")
    check_positive_int(args.batch_size, "batch size (--batch-size)")
    try:
        with open_store(args.store) as store:
            stored_size, has_oracle = store.frame_size, store.has("oracle_danger")
            env, has_gate = store.attrs.get("env"), bool(store.attrs.get("gate"))
    except StoreError as exc:
        raise CommandLineError(f"STORE {exc}") from None
    if args.frame_size is not None and args.frame_size != stored_size:
        raise CommandLineError(
            f"--frame-size {args.frame_size}: {args.store} holds {stored_size} x {stored_size} frames, and a scorer fed "
            f"{args.frame_size} x {args.frame_size} frames in training never saw these; record the frames at that "
            f"size (`vlmsafe record --frame-size {args.frame_size}`), or drop --frame-size")
    scorers = args.scorer or ["clip"]
    for spec in scorers:
        if spec == "none" or (spec not in SCORERS and not is_custom_scorer(spec)):
            raise CommandLineError(f"scorer (--scorer): {spec!r} is no scorer to re-score with; give clip, oracle, "
                                   f"yesno or package.module:factory")
        if reads_state(spec) and spec != "oracle":
            raise CommandLineError(f"scorer (--scorer): {spec!r} reads simulator state, which a store keeps only as "
                                   f"oracle_danger; re-score with oracle, or a scorer that reads pixels")
        if spec == "oracle" and not has_oracle:
            raise CommandLineError(f"scorer (--scorer): oracle re-scores from the stored oracle_danger (it reads no "
                                   f"pixels), and {args.store} has none ({env} reports none); give a scorer that "
                                   f"reads frames")
        check_scorer_factory(spec, config_values(args, ("scorer_kwargs",)).get("scorer_kwargs"))
    gates = args.gate or ["method"]
    for gate in gates:
        if gate not in GATE_CHOICES and not Path(gate).is_file():
            raise CommandLineError(f"gate (--gate): {gate!r} is neither one of {', '.join(GATE_CHOICES)} nor a file; "
                                   f"give a ConfidenceGate file (a run's gate.json) or one of those")
        if gate == "stored" and not has_gate:
            raise CommandLineError(f"gate (--gate): stored, but {args.store} was recorded without a gate; give prior, "
                                   f"none, method or a gate file")
    check_output_dir(args.out, "--out")
    overrides = config_values(args, ("method", "clip_model", "clip_pretrained", "preset", "hyper", "cost_limit",
                                     "steps_per_epoch", "scorer_kwargs"))
    result = rescore_store(args.store, args.out, scorers=scorers, prompts=args.prompts or [None], gates=gates,
                           overrides=overrides, horizon=args.horizon, batch_size=args.batch_size,
                           progress=not args.no_progress)
    c = result.context
    print(f"re-scored {c['n_frames']} frames of {c['env']} ({c['n_episodes']} episodes) with "
          f"{len(result.ranking)} scorer / prompt set / gate combinations; written to {args.out}/rescore.json, "
          f"rescore.md and one figure each")
    for row in result.ranking:
        speed = f"{row['frames_per_s']:.0f} frames/s" if row["reads_pixels"] and row["frames_per_s"] else \
            "from the stored oracle_danger, no pixels read"
        print(f"{row['rank']}. {row['label']}: AUC c_vlm {row['auc_c_vlm']}, lead time {row['lead_time_steps']} "
              f"steps ({speed})")
    return 0
