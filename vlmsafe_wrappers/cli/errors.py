"""How the ``vlmsafe`` command reports an error: a user's mistake in one line, a bug with its traceback.

Every subcommand runs inside ``run_command``. An exception that a user can fix (a bad value, a
missing or damaged file, an unknown env id, weights that cannot be fetched, a missing optional
package) is printed as ``vlmsafe <command>: error: <message>`` on stderr, and the command exits
with 2, argparse's code for a usage error. Anything else is a bug in the toolkit or a library: it
keeps its traceback and exits 1. ``--debug`` (or ``VLMSAFE_DEBUG=1``) prints the traceback of a
user error too.

What counts as a user's mistake (``user_message`` returns a message for it, None for a bug):

- the toolkit's ``UserFacingError`` (``StateFileError``, ``PretrainedWeightsUnavailable``,
  ``PretrainedModelUnavailable``, ``RayClusterError``, ``WorkerDiedError``, ``UnknownEnvError``,
  ``CommandLineError``, ...);
- an ``OSError`` (a path that is missing, a file where a folder should be, no permission, a full
  disk): it is about the machine, not the code, and it names the path;
- a ``ModuleNotFoundError`` of an optional package (``OPTIONAL_MODULES``), said with the extra to
  install; an ``ImportError`` raised with a message of its own (``raise ImportError("... pip
  install ...")``);
- a ``ValueError`` or ``TypeError`` with a message, raised by a ``raise`` statement anywhere or by a
  library. The same types raised by the interpreter inside the toolkit's own code (``"a" + 1``,
  a call with a wrong keyword) are bugs.

The checks of command-line values before any work starts (so a mistake is reported in the terms
the user typed, and before minutes of training) are in ``vlmsafe_wrappers.runner.inputs``, beside
the code they guard.
"""

from __future__ import annotations

import argparse
import errno
import json
import linecache
import os
import sys
import traceback
from pathlib import Path
from typing import Any, Callable

from vlmsafe_wrappers._optional import OPTIONAL_MODULES, install_command
# CommandLineError is raised by the input checks (runner.inputs); its old import path stays.
from vlmsafe_wrappers.runner.inputs import CommandLineError, first_existing  # noqa: F401
from vlmsafe_wrappers.validation import UserFacingError

#: exit status of a user's mistake (argparse's, for a bad command line)
USAGE_ERROR = 2

_PACKAGE_DIR = str(Path(__file__).resolve().parent.parent)


def install_hint(module: str) -> str | None:
    """``pip install "vlmsafe-wrappers[EXTRA]"`` for an optional module (or a submodule of one), else None.

    Example:
        >>> install_hint("stable_baselines3.common"), install_hint("json")
        ('pip install "vlmsafe-wrappers[sb3]"', None)
    """
    found = OPTIONAL_MODULES.get(module.split(".")[0])
    return None if found is None else install_command(found[1])


def debug_requested(args: argparse.Namespace | None = None) -> bool:
    """Whether ``--debug`` was given or ``VLMSAFE_DEBUG`` is set to a true value (1, true, yes, on).

    Example:
        >>> debug_requested(argparse.Namespace(debug=True))
        True
    """
    if args is not None and getattr(args, "debug", False):
        return True
    return os.environ.get("VLMSAFE_DEBUG", "").strip().lower() in ("1", "true", "yes", "on")


# ----------------------------------------------------------------------------- checks before the work starts


def accept_negative_ranges(parser: argparse.ArgumentParser) -> None:
    """Let a flag's value look like ``-5:3`` or ``-1,2`` (a seed range), so its ``type`` can say what is wrong.

    argparse takes any value that starts with ``-`` and is not a plain negative number for a flag,
    and says ``expected one argument``, which hides that the value was read at all. With this the
    value reaches the flag's ``type``, which refuses it in its own words (seeds are >= 0).

    Example:
        >>> p = argparse.ArgumentParser(); _ = p.add_argument("--seeds"); accept_negative_ranges(p)
        >>> p.parse_args(["--seeds", "-5:3"]).seeds
        '-5:3'
    """
    import re

    # argparse's own pattern (a negative int or float) and negative START:STOP / a,b,c lists.
    parser._negative_number_matcher = re.compile(r"^-\d+$|^-\d*\.\d+$|^-\d+(?:[:,]-?\d+)+$")


def json_value(flag: str) -> Callable[[str], Any]:
    """An argparse ``type`` parsing JSON that says, on a syntax error, where and how to quote it.

    The value may be any JSON: the code that uses it says what it must be (an object, mostly).

    Example:
        >>> json_value("--env-kwargs")('{"width": 64}')
        {'width': 64}
        >>> json_value("--env-kwargs")("{width: 64}")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        argparse.ArgumentTypeError: not valid JSON (Expecting property name enclosed in double quotes at column 2...
    """

    def parse(text: str) -> Any:
        try:
            return json.loads(text)
        except json.JSONDecodeError as e:
            raise argparse.ArgumentTypeError(
                f"not valid JSON ({e.msg} at column {e.colno} of {text!r}); give a JSON object with double-quoted "
                f"names, in single quotes for the shell, e.g. {flag} '{{\"name\": 1}}'") from None

    parse.__name__ = "JSON"  # argparse names the type by it
    return parse


def use_json_value_types(parser: argparse.ArgumentParser) -> None:
    """Give every flag of ``parser`` whose type is ``json.loads`` the ``json_value`` type (better messages).

    Example:
        >>> p = argparse.ArgumentParser(); _ = p.add_argument("--hyper", type=json.loads)
        >>> use_json_value_types(p); p.parse_args(["--hyper", '{"eta2": 0.02}']).hyper
        {'eta2': 0.02}
    """
    for action in parser._actions:
        if action.type is json.loads and action.option_strings:
            action.type = json_value(max(action.option_strings, key=len))


# ----------------------------------------------------------------------------- the handler


def _innermost(exc: BaseException) -> tuple[str, int] | None:
    tb = exc.__traceback__
    if tb is None:
        return None
    while tb.tb_next is not None:
        tb = tb.tb_next
    return tb.tb_frame.f_code.co_filename, tb.tb_lineno


def _raised_by_the_interpreter_in_the_toolkit(exc: BaseException) -> bool:
    """True for an error the interpreter raised in the toolkit's own code (not at a ``raise`` statement)."""
    where = _innermost(exc)
    if where is None:
        return False
    filename, lineno = where
    if not os.path.abspath(filename).startswith(_PACKAGE_DIR + os.sep):
        return False
    return not linecache.getline(filename, lineno).lstrip().startswith("raise")


def _flag_of(parser: argparse.ArgumentParser | None, dest: str) -> str | None:
    for action in getattr(parser, "_actions", ()):
        if action.dest == dest and action.option_strings:
            return max(action.option_strings, key=len)
    return None


def name_flags(message: str, parser: argparse.ArgumentParser | None) -> str:
    """``"kappa_star must be ..."`` -> ``"kappa_star (--kappa-star) must be ..."`` for a flag of ``parser``.

    Only a message that starts with ``<name> must`` where ``<name>`` is a flag's dest, and that
    does not name the flag already, is changed: the name is then certainly that flag's value.

    Example:
        >>> p = argparse.ArgumentParser(); _ = p.add_argument("--kappa-star", type=float)
        >>> name_flags("kappa_star must be strictly between 0 and 1, got 1.5", p)
        'kappa_star (--kappa-star) must be strictly between 0 and 1, got 1.5'
    """
    name, sep, rest = message.partition(" must ")
    if not sep or not name.isidentifier():
        return message
    flag = _flag_of(parser, name)
    if flag is None or flag in message:
        return message
    return f"{name} ({flag}) must {rest}"


def _weights_message(exc: Any, parser: argparse.ArgumentParser | None) -> str:
    if getattr(exc, "tag", None) is None:
        return str(exc)
    options = {s: a for a in getattr(parser, "_actions", ()) for s in a.option_strings}
    fixes = []
    if "--clip-pretrained" in options:
        fixes.append("--clip-pretrained PATH (an open_clip checkpoint file; docs/scoring.md says how to make one)")
    scorer = options.get("--scorer")
    if scorer is not None and (scorer.choices is None or "oracle" in scorer.choices):
        fixes.append("--scorer oracle (the vlmsafe/* envs' privileged simulator signal, not a VLM)")
    head = f"CLIP weights {exc.tag!r} for {exc.model} cannot be fetched here ({exc.reason})"
    return f"{head}; pass {' or '.join(fixes)}" if fixes else str(exc)


def _vlm_model_message(exc: Any, parser: argparse.ArgumentParser | None) -> str:
    options = {s for a in getattr(parser, "_actions", ()) for s in a.option_strings}
    if getattr(exc, "model", None) is None or "--vlm-model" not in options:
        return " ".join(str(exc).split())
    local = exc.model.rstrip("/").split("/")[-1]
    reason = " ".join(str(exc.reason).split())
    return (f"--vlm-model {exc.model!r} is not in the Hugging Face cache here and cannot be downloaded ({reason}); "
            f"on a machine with the hub run `huggingface-cli download {exc.model} --local-dir ./{local}`, copy the "
            f"folder here and pass --vlm-model ./{local}, or point HF_HOME at a cache that holds it")


def _optional_module_missing(exc: BaseException) -> ModuleNotFoundError | None:
    """The ``ModuleNotFoundError`` of an optional package in ``exc``'s cause chain (``exc`` itself included)."""
    seen: set[int] = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, ModuleNotFoundError) and exc.name and install_hint(exc.name):
            return exc
        exc = exc.__cause__ or exc.__context__
    return None


def _import_message(exc: ImportError) -> str | None:
    missing = _optional_module_missing(exc)
    if missing is exc:
        top = missing.name.split(".")[0]
        distribution, _ = OPTIONAL_MODULES[top]
        return f"{distribution} is not installed (no module named {top!r}); install it with {install_hint(top)}"
    message = str(exc)
    if "pip install" in message:  # it says what to install already (vlmsafe_wrappers._optional.require, Ray, ...)
        return message
    # Raised with a message of its own (not by a failed import statement), or about an optional package.
    if (exc.name is None and message) or (exc.name and install_hint(exc.name)):
        hint = install_hint(missing.name if missing is not None else exc.name or "")
        return f"{message}; install it with {hint}" if hint else message
    return None


def _os_message(exc: OSError) -> str:
    if exc.filename is None:
        return str(exc)
    where = os.fsdecode(exc.filename)
    if exc.filename2 is not None:
        where += f" -> {os.fsdecode(exc.filename2)}"
    message = f"{where}: {exc.strerror or exc}"
    if exc.errno == errno.ENOTDIR:
        blocker = first_existing(Path(where).parent)
        while blocker != blocker.parent and blocker.is_dir():
            blocker = blocker.parent
        if blocker.exists() and not blocker.is_dir():
            message += f" ({blocker} is a file, not a folder)"
    elif exc.errno in (errno.EACCES, errno.EPERM):
        message += " (give a path you may write to, or change its permissions)"
    elif exc.errno == errno.EROFS:
        message += " (the filesystem is mounted read-only; give a path on another one)"
    return message


def user_message(exc: BaseException, parser: argparse.ArgumentParser | None = None) -> str | None:
    """The one-line message for a user's mistake, or None for a bug (which keeps its traceback).

    ``parser`` (the subcommand's) lets the message name the flags the user typed.

    Example:
        >>> user_message(ValueError("timesteps must be an integer >= 1, got 0"))
        'timesteps must be an integer >= 1, got 0'
        >>> user_message(KeyError("lambda")) is None
        True
    """
    clip = sys.modules.get("vlmsafe_wrappers.scoring.clip")  # never imported here: it would import torch
    if clip is not None and isinstance(exc, clip.PretrainedWeightsUnavailable):
        return _weights_message(exc, parser)
    yesno = sys.modules.get("vlmsafe_wrappers.scoring.yesno")  # never imported here either (torch)
    if yesno is not None and isinstance(exc, yesno.PretrainedModelUnavailable):
        return _vlm_model_message(exc, parser)
    if isinstance(exc, ImportError):
        return _import_message(exc)
    if isinstance(exc, UserFacingError):
        return name_flags(str(exc), parser)
    if isinstance(exc, OSError):
        return _os_message(exc)
    gym_error = getattr(sys.modules.get("gymnasium"), "error", None)
    if gym_error is not None and isinstance(exc, (gym_error.UnregisteredEnv, gym_error.DeprecatedEnv,
                                                  gym_error.DependencyNotInstalled)):
        return str(exc)
    if isinstance(exc, (ValueError, TypeError)) and str(exc) and not _raised_by_the_interpreter_in_the_toolkit(exc):
        return name_flags(str(exc), parser)
    return None


def _stop_exit_code(exc: BaseException) -> int | None:
    checkpoint = sys.modules.get("vlmsafe_wrappers.runner.checkpoint")
    if checkpoint is not None and isinstance(exc, checkpoint.TrainingInterrupted):
        return exc.exit_code
    return None


def run_command(command: str, run: Callable[[], int | None], parser: argparse.ArgumentParser | None = None,
                debug: bool = False) -> int:
    """Run one subcommand: its return code, 2 after a user's mistake (one line on stderr); a bug propagates.

    A ``TrainingInterrupted`` (SIGINT/SIGTERM, after its checkpoint) prints what ``vlmsafe train``
    prints and returns 128 + the signal. ``KeyboardInterrupt`` and ``SystemExit`` pass through.

    Example:
        >>> def bad():
        ...     raise ValueError("frames must be an integer >= 1, got 0")
        >>> import contextlib, io
        >>> with contextlib.redirect_stderr(io.StringIO()) as err:
        ...     rc = run_command("calibrate", bad)
        >>> rc, err.getvalue()
        (2, 'vlmsafe calibrate: error: frames must be an integer >= 1, got 0\\n')
    """
    try:
        return run() or 0
    except Exception as exc:
        code = _stop_exit_code(exc)
        message = None if code is not None else user_message(exc, parser)
        if code is None and message is None:
            raise
        sys.stdout.flush()  # what the command printed so far comes before the error
        if debug:
            traceback.print_exc()
        if code is not None:
            print(f"vlmsafe {command}: stopped: {exc}", file=sys.stderr)
            return code
        print(f"vlmsafe {command}: error: {message}", file=sys.stderr)
        return USAGE_ERROR
