"""``vlmsafe calibrate``: fit the confidence gate on a random policy's frames, save it as JSON."""

from __future__ import annotations

import argparse

HELP = "calibrate the confidence gate (c = median, s from the IQR) on random-policy frames of an env"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", required=True, help="Gymnasium id")
    parser.add_argument("--frames", type=int, default=500, help="frames in the buffer (default: 500)")
    parser.add_argument("--kappa-star", type=float, default=0.5, help="kappa one IQR above the median (default: 0.5)")
    parser.add_argument("--scorer", choices=["clip", "oracle", "yesno"], default="clip",
                        help="clip, oracle (privileged simulator state of vlmsafe/* envs, not a VLM), or yesno (a chat "
                             "VLM asked yes/no, --vlm-model)")
    parser.add_argument("--vlm-model", default=None, metavar="NAME_OR_PATH",
                        help="--scorer yesno: a transformers chat VLM, hub id or local directory")
    parser.add_argument("--vlm-dtype", default=None, choices=["fp16", "bf16", "fp32"],
                        help="--scorer yesno: the model's dtype (default: fp16 on CUDA, fp32 on CPU)")
    parser.add_argument("--clip-model", default="ViT-B-32")
    parser.add_argument("--clip-pretrained", default="openai", help="tag, checkpoint path, or 'none' (random weights)")
    parser.add_argument("--prompts", default=None,
                        help="prompt set (default: racing on the vlmsafe/RaceTrack levels, driving elsewhere)")
    parser.add_argument("--frame-size", type=int, default=224)
    parser.add_argument("--seed", type=int, default=0, help="first reset seed and the random policy's seed")
    parser.add_argument("--out", required=True, help="gate JSON to write")
    parser.add_argument("--plot", default=None, help="also write the margin histogram with the kappa curves (PNG)")


def _check_arguments(args: argparse.Namespace) -> None:
    """Every value checked before an env is built or a model loaded, in the flags' own names."""
    from vlmsafe_wrappers.runner.inputs import (CommandLineError, check_checkpoint_path, check_env, check_numpy_seed,
                                                check_output_file)
    from vlmsafe_wrappers.validation import check_positive_int

    check_positive_int(args.frames, "frames (--frames)")
    if not 0.0 < args.kappa_star < 1.0:
        raise CommandLineError(f"kappa_star (--kappa-star) must be strictly between 0 and 1 (the kappa one IQR above "
                               f"the median), got {args.kappa_star!r}")
    check_positive_int(args.frame_size, "frame_size (--frame-size)")
    check_numpy_seed(args.seed, "seed", "--seed")
    check_output_file(args.out, "--out")
    if args.plot:
        check_output_file(args.plot, "--plot")
    if args.scorer == "clip" and args.clip_pretrained.lower() != "none":
        check_checkpoint_path(args.clip_pretrained)
    if (args.scorer == "yesno") != (args.vlm_model is not None):
        raise CommandLineError("--vlm-model NAME_OR_PATH is the chat VLM of --scorer yesno: give both or neither")
    check_env(args.env)
    if args.prompts is not None:
        from vlmsafe_wrappers.runner.config import check_prompts

        check_prompts(args.prompts, "prompts (--prompts)")  # said before a scorer is loaded, as train says it


def run(args: argparse.Namespace) -> int:
    _check_arguments(args)
    if args.prompts is None:
        from vlmsafe_wrappers.runner.config import default_prompts

        args.prompts = default_prompts(args.env)
    from vlmsafe_wrappers.scoring.gate import GATE_KINDS, collect_margins, default_gate, gate_kind, neutral_margin
    from vlmsafe_wrappers.stack import make_env
    from vlmsafe_wrappers.wrappers import RenderFrame

    env = RenderFrame(make_env(args.env, render_mode="rgb_array"), size=args.frame_size)
    if args.scorer == "oracle":
        from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer

        scorer, batch = PrivilegedOracleScorer(env), 1
        print("scoring with the privileged oracle (simulator state, not a VLM)")
    elif args.scorer == "yesno":
        from vlmsafe_wrappers.scoring.yesno import YesNoVLMScorer

        scorer = YesNoVLMScorer.from_pretrained(args.vlm_model, descriptors=args.prompts, dtype=args.vlm_dtype)
        batch = 8
    else:
        import torch

        from vlmsafe_wrappers.scoring.clip import CLIPScorer

        pretrained = None if args.clip_pretrained.lower() == "none" else args.clip_pretrained
        torch.manual_seed(args.seed)  # random weights (pretrained none) are then the same on every run
        scorer, batch = CLIPScorer(args.clip_model, pretrained=pretrained, prompts=args.prompts), 32
    margins = collect_margins(env, scorer, n_frames=args.frames, seed=args.seed, batch_size=batch)
    env.close()
    # The oracle's margin is absolute (neutral at 0); a degenerate buffer gets docs/gate.md's fallback, said below.
    # The scorer's own gate kind: CLIP's and the oracle's sigmoid, the yes/no VLM's log-ratio (kappa = |m|).
    gate = GATE_KINDS[gate_kind(scorer)].calibrate(margins, kappa_star=args.kappa_star, center=neutral_margin(scorer))
    gate.save(args.out)
    print(f"calibrated on {len(margins)} margins: c = {gate.c:.6g}, s = {gate.s:.6g}; wrote {args.out}")
    if gate.calibration.note:
        print(f"note: {gate.calibration.note}")
    if args.plot:
        from vlmsafe_wrappers.evaluation.plots import plot_margin_histogram

        prior = default_gate(scorer)
        plot_margin_histogram(margins, args.plot, {f"prior (s={prior.s:g}, c={prior.c:g})": prior, "calibrated": gate})
        print(f"wrote {args.plot}")
    return 0
