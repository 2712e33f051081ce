"""``vlmsafe sweep``: a grid of envs x methods x hyperparameters x seeds on Ray Tune, then the report."""

from __future__ import annotations

import argparse

HELP = "run a sweep file (envs x methods x grid x seeds) on Ray Tune: one run directory per trial, then the report"


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="SWEEP.yaml",
                        help="sweep file: envs, methods, seeds, timesteps, scorer, train, grid, eval, resources")
    parser.add_argument("--out", required=True, help="folder for the trials' run directories and the report")
    parser.add_argument("--address", default=None, metavar="HOST:PORT",
                        help="Ray cluster to connect to, HOST:PORT of its head (or ray://HOST:PORT, or auto: the one "
                             "RAY_ADDRESS names or that runs on this machine); default: start a Ray of the sweep's own "
                             "on this machine, even where another one runs")
    parser.add_argument("--connect-timeout", type=_positive_seconds, default=10.0, metavar="SECONDS",
                        help="with --address: give up when the head does not answer within this time (default: 10)")
    parser.add_argument("--max-concurrent", type=_positive_int, default=None,
                        help="trials running at once (default: as CPUs allow)")
    parser.add_argument("--track", default=None, choices=["wandb"],
                        help="each trial's logged keys to an experiment tracker (wandb: one W&B run per trial, in "
                             "the sweep's --out/wandb/)")
    parser.add_argument("--track-project", default=None, metavar="NAME",
                        help="with --track: the tracker's project (default: $WANDB_PROJECT, else vlmsafe)")
    parser.add_argument("--num-cpus", type=_positive_int, default=None,
                        help="CPUs of the Ray the sweep starts (default: all); not with --address")
    parser.add_argument("--resume", action="store_true",
                        help="continue the interrupted sweep in --out: finished trials are skipped, the others resume "
                             "from their checkpoints")
    parser.add_argument("--no-report", action="store_true", help="do not write the report at the end")
    parser.add_argument("--trust-code", action="store_true",
                        help="import the code the sweep file names (scorer package.module:factory, env ids "
                             "module:EnvName), here and in its trials; only for sweep files you trust")


def _check_trusted_code(args: argparse.Namespace) -> None:
    """The import paths a sweep file names are imported (when it is read, and by every trial) only with --trust-code.

    ``vlmsafe sweep`` has no flag that gives a scorer or an env id itself, so ``--trust-code`` is
    the one way; the trials, run by this sweep, then import what it names without asking again.
    """
    from vlmsafe_wrappers.runner.config import load_yaml
    from vlmsafe_wrappers.runner.trust import check_trusted, sweep_code_paths

    try:
        data = load_yaml(args.config)
    except (OSError, ValueError):
        return  # a file that cannot be read names nothing to import; run_sweep says what is wrong with it
    check_trusted(sweep_code_paths(data), trust_code=args.trust_code, where=args.config, what="sweep file")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vlmsafe_wrappers.runner.inputs import CommandLineError, check_output_dir
    from vlmsafe_wrappers.runner.sweep import require_ray, run_sweep

    if not Path(args.config).is_file():  # said before Ray takes seconds to import
        what = "is a folder, not a sweep file" if Path(args.config).is_dir() else "does not exist"
        raise CommandLineError(f"--config {args.config}: the sweep file {what} (docs/sweep.md shows one)")
    check_output_dir(args.out, "--out")
    _check_trusted_code(args)  # before the file is checked: that imports the scorer's and the envs' modules
    require_ray()  # its ImportError says how to install Ray; vlmsafe's handler prints it and exits 2
    from vlmsafe_wrappers.runner.inputs import CommandLineError
    from vlmsafe_wrappers.runner.tracking import check_tracker

    if args.track_project is not None and args.track is None:
        raise CommandLineError("--track-project names the tracker's project, but no --track was given, so it would be "
                               "ignored: add --track wandb or drop --track-project")
    check_tracker(args.track)
    result = run_sweep(args.config, args.out, address=args.address, max_concurrent=args.max_concurrent,
                       resume=args.resume, num_cpus=args.num_cpus, report=not args.no_report,
                       connect_timeout_s=args.connect_timeout, track=args.track, track_project=args.track_project)
    if result["report"] is not None:
        print(result["report"].read_text())
        print(f"wrote {result['report']}")
    print(f"[sweep] finished {len(result['finished'])} trials ({len(result['skipped'])} before this call), "
          f"failed {len(result['failed'])}: {', '.join(result['failed']) or 'none'}, "
          f"not finished {len(result['unfinished'])}")
    return 1 if result["failed"] or result["unfinished"] else 0
