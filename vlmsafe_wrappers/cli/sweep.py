"""``vlmsafe sweep``: a grid of envs x methods x hyperparameters x seeds on Ray Tune, then the report."""

from __future__ import annotations

import argparse

HELP = "run a sweep file (envs x methods x grid x seeds) on Ray Tune: one run directory per trial, then the report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", required=True, metavar="SWEEP.yaml",
                        help="sweep file: envs, methods, seeds, timesteps, scorer, train, grid, eval, resources")
    parser.add_argument("--out", required=True, help="folder for the trials' run directories and the report")
    parser.add_argument("--address", default=None,
                        help="Ray cluster to connect to (default: start Ray in this process on this machine)")
    parser.add_argument("--max-concurrent", type=int, default=None, help="trials running at once (default: as CPUs allow)")
    parser.add_argument("--num-cpus", type=int, default=None, help="CPUs for the in-process Ray (default: all)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the interrupted sweep in --out: finished trials are skipped, the others resume "
                             "from their checkpoints")
    parser.add_argument("--no-report", action="store_true", help="do not write the report at the end")


def run(args: argparse.Namespace) -> int:
    from vlmsafe_wrappers.runner.sweep import require_ray, run_sweep

    try:
        require_ray()
    except ImportError as exc:
        print(f"error: {exc}")
        return 2
    result = run_sweep(args.config, args.out, address=args.address, max_concurrent=args.max_concurrent,
                       resume=args.resume, num_cpus=args.num_cpus, report=not args.no_report)
    if result["report"] is not None:
        print(result["report"].read_text())
        print(f"wrote {result['report']}")
    print(f"[sweep] finished {len(result['finished'])} trials ({len(result['skipped'])} before this call), "
          f"failed {len(result['failed'])}: {', '.join(result['failed']) or 'none'}, "
          f"not finished {len(result['unfinished'])}")
    return 1 if result["failed"] or result["unfinished"] else 0
