"""``vlmsafe``: the toolkit's command line. Each subcommand lives in its own module.

Every subcommand runs inside one error handler (``vlmsafe_wrappers.cli.errors.run_command``): a
user's mistake ends in one line ``vlmsafe <command>: error: <message>`` on stderr and exit status
2; a bug keeps its traceback (exit status 1). ``--debug`` or ``VLMSAFE_DEBUG=1`` shows the
traceback of a user's mistake too.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from typing import Sequence

from vlmsafe_wrappers._version import __version__
from vlmsafe_wrappers.cli import calibrate, demo, evaluate, export, probe, record, report, rescore, sweep, train
from vlmsafe_wrappers.cli.errors import debug_requested, run_command, use_json_value_types

COMMANDS = {"demo": demo, "train": train, "eval": evaluate, "calibrate": calibrate, "probe": probe,
            "record": record, "rescore": rescore, "report": report, "sweep": sweep, "export": export}


_DEBUG_HELP = "on an error, also print its Python traceback (as does VLMSAFE_DEBUG=1)"


def build_parser() -> argparse.ArgumentParser:
    """The ``vlmsafe`` parser: one subparser per command of ``COMMANDS``, and ``--debug``.

    Example:
        >>> build_parser().parse_args(["--debug", "report", "runs/a", "--out", "reports"]).debug
        True
    """
    parser = argparse.ArgumentParser(
        prog="vlmsafe", description="Safe RL with a frozen vision-language model's danger signal."
    )
    parser.add_argument("--debug", action="store_true", help=_DEBUG_HELP)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        command = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(command)
        # Also after the command (`vlmsafe train --debug ...`); SUPPRESS keeps a --debug given before it.
        command.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help=_DEBUG_HELP)
        use_json_value_types(command)
    return parser


def _subparser(parser: argparse.ArgumentParser, command: str) -> argparse.ArgumentParser | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(command)
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``vlmsafe`` command: the command's exit status (2 after a user's mistake).

    Example:
        >>> main(["demo", "--episodes", "2"])  # doctest: +SKIP
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    if not os.environ.get("XDG_RUNTIME_DIR"):
        # SDL (highway-env's pygame) prints an error on every start without one, on headless machines.
        os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="vlmsafe-xdg-")
    return run_command(args.command, lambda: COMMANDS[args.command].run(args), parser=_subparser(parser, args.command),
                       debug=debug_requested(args))


if __name__ == "__main__":
    sys.exit(main())
