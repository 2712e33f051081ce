"""``vlmsafe demo``: the main job. A short training run of the full stack, then held-out evaluation.

It trains VLMPPOLag+Conf (decoupled VLM reward and cost, calibrated gate, anticipatory multiplier)
with PPO, then runs the policy on held-out seeds and prints a per-episode safety table with
bootstrap CIs. It uses CLIP ViT-B/32 with OpenAI's weights when they can be loaded; where they
cannot (no model hub), it says so and uses the env's privileged oracle scorer instead, which reads
simulator state and is NOT a VLM, so the rest of the stack still runs on a meaningful signal.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from vlmsafe_wrappers.fileio import read_json

HELP = "train VLMPPOLag+Conf briefly on a traffic env, then print a held-out safety table"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="vlmsafe/Highway-Easy-v0", help="Gymnasium id (default: vlmsafe/Highway-Easy-v0)")
    parser.add_argument("--method", default="vlmppolag+conf", help="method to train (default: vlmppolag+conf)")
    parser.add_argument("--timesteps", type=int, default=3000, help="training steps (default: 3000)")
    parser.add_argument("--n-steps", type=int, default=500, help="steps per rollout / multiplier update (default: 500)")
    parser.add_argument("--episodes", type=int, default=10, help="held-out episodes, one per seed from 10000 (default: 10)")
    parser.add_argument("--cost-limit", type=float, default=0.2,
                        help="budget d (default 0.2: a crash costs 1 and ends the episode, so d bounds the crash rate)")
    parser.add_argument("--scorer", choices=["auto", "clip", "oracle"], default="auto",
                        help="auto: CLIP when its weights load, else the privileged oracle (default: auto)")
    parser.add_argument("--clip-pretrained", default="openai", help="CLIP weights: tag or checkpoint path (default: openai)")
    parser.add_argument("--frame-every", type=int, default=2, help="score every k-th frame (default: 2)")
    parser.add_argument("--seed", type=int, default=0, help="run seed (default: 0)")
    parser.add_argument("--out", default="runs/demo",
                        help="run directory (default: runs/demo); one a previous demo wrote is replaced, any other "
                             "folder with files in it is refused")


#: The file that marks a folder as a demo's output, which the next demo may delete and rewrite.
DEMO_MARKER = ".vlmsafe-demo"


def _refuse_foreign_out(out: Path) -> None:
    """The demo deletes ``--out`` before it trains: only an empty folder or a previous demo's output."""
    from vlmsafe_wrappers.runner.inputs import CommandLineError

    if out.is_dir() and not (out / DEMO_MARKER).is_file() and any(out.iterdir()):
        raise CommandLineError(f"--out {out}: the folder holds files and is not a previous demo's output (it has no "
                               f"{DEMO_MARKER}), so the demo will not delete it; give another --out, or remove the "
                               f"folder yourself")


def _choose_scorer(args: argparse.Namespace):
    """(kind, scorer or None, a sentence saying what is used)."""
    if args.scorer == "oracle":
        return "oracle", None, "the privileged oracle scorer (simulator state; NOT a VLM)"
    from vlmsafe_wrappers.scoring.clip import CLIPScorer, PretrainedWeightsUnavailable

    try:
        scorer = CLIPScorer("ViT-B-32", pretrained=args.clip_pretrained, prompts="driving")
        return "clip", scorer, f"CLIP ViT-B-32 with {args.clip_pretrained!r} weights"
    except PretrainedWeightsUnavailable as error:
        if args.scorer == "clip":
            raise
        print("=" * 100)
        print(f"CLIP weights {args.clip_pretrained!r} are not available here: {error}")
        print("This demo therefore runs with the PRIVILEGED ORACLE scorer: a danger signal read from the simulator")
        print("(time to contact with the car ahead), NOT a vision-language model. Every other part is the same.")
        print("Pass --clip-pretrained /path/to/checkpoint.safetensors to use real CLIP weights.")
        print("=" * 100)
        return "oracle", None, "the privileged oracle scorer (simulator state; NOT a VLM), because CLIP weights are unavailable"


def _check_arguments(args: argparse.Namespace) -> None:
    """Every value checked before minutes of training (an --episodes 0 would otherwise fail after them)."""
    from vlmsafe_wrappers.runner.inputs import (CommandLineError, check_checkpoint_path, check_env, check_numpy_seed,
                                                check_output_dir)
    from vlmsafe_wrappers.runner.methods import get_method
    from vlmsafe_wrappers.validation import check_positive_finite, check_positive_int

    try:
        get_method(args.method)
    except ValueError as exc:
        raise CommandLineError(f"method (--method): {exc}") from None
    for name in ("timesteps", "n_steps", "episodes", "frame_every"):
        check_positive_int(getattr(args, name), f"{name} (--{name.replace('_', '-')})")
    check_positive_finite(args.cost_limit, "cost_limit (--cost-limit)")
    check_numpy_seed(args.seed, "seed", "--seed")
    if args.scorer != "oracle":
        check_checkpoint_path(args.clip_pretrained)
    check_env(args.env)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise CommandLineError(f"--out {out}: it is a file; the demo replaces a run directory there, not a file "
                               f"(give another --out)")
    check_output_dir(out, "--out")
    _refuse_foreign_out(out)


def run(args: argparse.Namespace) -> int:
    _check_arguments(args)
    from vlmsafe_wrappers.evaluation.evaluate import evaluate, records_table
    from vlmsafe_wrappers.evaluation.statistics import summarize
    from vlmsafe_wrappers.runner.methods import get_method
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import eval_env_factory, load_policy, train

    kind, scorer, what = _choose_scorer(args)
    out = Path(args.out)
    _refuse_foreign_out(out)  # again: choosing the scorer took seconds
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / DEMO_MARKER).write_text("written by `vlmsafe demo`: the next demo with this --out deletes this folder\n",
                                   encoding="utf-8")
    cfg = TrainConfig(env=args.env, method=args.method, timesteps=args.timesteps, seed=args.seed, n_steps=args.n_steps,
                      # Every scorer's gate is calibrated, the oracle's too (centred on its neutral margin 0,
                      # docs/gate.md); a method without a gate has nothing to calibrate.
                      scorer=kind, clip_pretrained=args.clip_pretrained, calibrate=get_method(args.method).gate,
                      calibration_frames=200,
                      frame_every=args.frame_every, cost_limit=args.cost_limit)
    print(f"training {cfg.method} on {cfg.env} for {cfg.timesteps} steps with {what}")
    run_dir = train(cfg, out, scorer=scorer)

    gate = read_json(run_dir.gate, "the run's confidence gate") if run_dir.gate.is_file() else None
    print("\nmultiplier after each rollout (safety/lambda):")
    from vlmsafe_wrappers.evaluation.plots import read_progress

    progress = read_progress(run_dir)
    for steps, lam, cost in zip(progress["time/total_timesteps"], progress["safety/lambda"],
                                progress.get("safety/ep_cost_mean", progress["safety/lambda"] * float("nan"))):
        print(f"  {int(steps):>7} steps   lambda {lam:.4f}   mean episode cost {cost:.3f}")
    if gate is not None and gate.get("calibration"):
        print(f"gate calibrated on {gate['calibration']['n']} random-policy frames: s = {gate['s']:.4g}, c = {gate['c']:.4g}")
    elif gate is not None:
        print(f"gate: the prior (s, c) = ({gate['s']:g}, {gate['c']:g}), not calibrated")

    seeds = list(range(10000, 10000 + args.episodes))
    records = list(evaluate(load_policy(run_dir), eval_env_factory(run_dir), seeds=seeds, run_dir=run_dir,
                            progress=True))
    print(f"\n{cfg.method} on {cfg.env}, held-out seeds {seeds[0]}..{seeds[-1]} (training used 0..999), "
          f"budget d = {cfg.cost_limit:g}, signal: {what}")
    print(records_table(records))
    print("-" * 50)
    print(summarize(records).pooled.to_text())
    print(f"\nrun directory: {run_dir.root} (vlmsafe eval / vlmsafe report read it)")
    return 0
