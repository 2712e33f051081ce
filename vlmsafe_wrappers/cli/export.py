"""``vlmsafe export``: a run's trained policy as a plain Stable-Baselines3 ``PPO`` zip (``sb3.export``)."""

from __future__ import annotations

import argparse

HELP = "write a run's policy (actor and reward critic) as a plain SB3 PPO zip that PPO.load reads"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run", help="a run directory written by `vlmsafe train`")
    parser.add_argument("--out", required=True, help="the .zip to write (a normalized run also gets "
                                                     "<name>.vecnormalize.pkl, SB3's VecNormalize statistics)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from vlmsafe_wrappers.runner.inputs import CommandLineError, check_run_dirs
    from vlmsafe_wrappers.runner.training import load_policy
    from vlmsafe_wrappers.sb3.export import export_policy

    check_run_dirs([args.run])
    if Path(args.out).suffix != ".zip":
        raise CommandLineError(f"--out {args.out}: give the exported model a .zip path (SB3 appends .zip otherwise)")
    if Path(args.out).exists():
        raise CommandLineError(f"--out {args.out} already exists; pick another path or remove it first")
    try:
        written = export_policy(load_policy(args.run), args.out)
    except TypeError as exc:
        raise CommandLineError(f"{args.run}: {exc}") from None
    print(f"wrote {written['model']}: load it with stable_baselines3.PPO.load (no vlmsafe-wrappers needed)"
          + (f"; normalize observations with VecNormalize.load({written['vecnormalize']!r}, venv) and "
             f"venv.training = False" if "vecnormalize" in written else ""))
    return 0
