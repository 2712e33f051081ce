"""``vlmsafe``: the toolkit's command line. Each subcommand lives in its own module."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from typing import Sequence

from vlmsafe_wrappers.cli import calibrate, demo, evaluate, report, sweep, train

COMMANDS = {"demo": demo, "train": train, "eval": evaluate, "calibrate": calibrate, "report": report,
            "sweep": sweep}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vlmsafe", description="Safe RL with a frozen vision-language model's danger signal."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        module.add_arguments(sub.add_parser(name, help=module.HELP, description=module.HELP))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vlmsafe`` command.

    Example:
        >>> main(["demo", "--episodes", "2"])  # doctest: +SKIP
    """
    args = build_parser().parse_args(argv)
    if not os.environ.get("XDG_RUNTIME_DIR"):
        # SDL (highway-env's pygame) prints an error on every start without one, on headless machines.
        os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="vlmsafe-xdg-")
    return COMMANDS[args.command].run(args) or 0


if __name__ == "__main__":
    sys.exit(main())
