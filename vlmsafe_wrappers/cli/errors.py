"""How the ``vlmsafe`` command reports an error: a user's mistake in one line, a bug with its traceback.

Every subcommand runs inside ``run_command``. An exception that a user can fix (a bad value, a
missing or damaged file, an unknown env id, weights that cannot be fetched, a missing optional
package) is printed as ``vlmsafe <command>: error: <message>`` on stderr, and the command exits
with 2, argparse's code for a usage error. Anything else is a bug in the toolkit or a library: it
keeps its traceback and exits 1. ``--debug`` (or ``VLMSAFE_DEBUG=1``) prints the traceback of a
user error too.

What counts as a user's mistake (``user_message`` returns a message for it, None for a bug):

- the toolkit's ``UserFacingError`` (``StateFileError``, ``PretrainedWeightsUnavailable``,
  ``WorkerDiedError``, ``UnknownEnvError``, ``CommandLineError``, ...);
- an ``OSError`` (a path that is missing, a file where a folder should be, no permission, a full
  disk): it is about the machine, not the code, and it names the path;
- a ``ModuleNotFoundError`` of an optional package (``OPTIONAL_MODULES``), said with the extra to
  install; an ``ImportError`` raised with a message of its own (``raise ImportError("... pip
  install ...")``);
- a ``ValueError`` or ``TypeError`` with a message, raised by a ``raise`` statement anywhere or by a
  library. The same types raised by the interpreter inside the toolkit's own code (``"a" + 1``,
  a call with a wrong keyword) are bugs.

The helpers below check command-line values before any work starts, so a mistake is reported
in the terms the user typed (the flag, the path) and before minutes of training.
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
from vlmsafe_wrappers.validation import UserFacingError

#: exit status of a user's mistake (argparse's, for a bad command line)
USAGE_ERROR = 2

_PACKAGE_DIR = str(Path(__file__).resolve().parent.parent)


class CommandLineError(UserFacingError, ValueError):
    """A command-line value that the command's own early checks refused; the message names the flag.

    Example:
        >>> str(CommandLineError("--out runs/a: runs is a file, not a folder"))
        '--out runs/a: runs is a file, not a folder'
    """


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


def check_numpy_seed(value: int, name: str, flag: str) -> int:
    """Refuse a seed outside numpy's range [0, 2**32 - 1] (SB3 seeds numpy's global RNG with it).

    Example:
        >>> check_numpy_seed(2**32, "seed", "--seed")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.cli.errors.CommandLineError: seed (--seed) must be an integer in [0, 2**32 - 1] (numpy's seed range), got 4294967296
    """
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 2**32 - 1:
        raise CommandLineError(f"{name} ({flag}) must be an integer in [0, 2**32 - 1] (numpy's seed range), "
                               f"got {value!r}")
    return value


def _first_existing(path: Path) -> Path:
    while not os.path.lexists(path) and path != path.parent:
        path = path.parent
    return path


def _check_can_create_in(path: Path, flag: str) -> None:
    """The nearest existing folder above ``path`` must be a writable folder."""
    existing = _first_existing(path.parent if path.parent != path else path)
    if not existing.is_dir():
        raise CommandLineError(f"{flag} {path}: {existing} is a file, not a folder, so nothing can be made under it; "
                               f"give another {flag}")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise CommandLineError(f"{flag} {path}: cannot write in {existing} (permission denied); give a {flag} in a "
                               f"folder you can write to")


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Refuse an output folder that cannot be made or written: a file in its place or above it, no permission.

    Example:
        >>> import tempfile, pathlib
        >>> f = pathlib.Path(tempfile.mkdtemp()) / "notes.txt"; _ = f.write_text("x")
        >>> check_output_dir(f / "run")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.cli.errors.CommandLineError: --out .../notes.txt/run: .../notes.txt is a file, not a folder...
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CommandLineError(f"{flag} {path}: it is a file, not a folder; give a folder (it is made if missing)")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise CommandLineError(f"{flag} {path}: cannot write in it (permission denied); give a {flag} you can "
                                   f"write to")
        return path
    _check_can_create_in(path, flag)
    return path


def check_output_file(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Refuse an output file path that is a folder, lies under a file, or cannot be written.

    Example:
        >>> import tempfile
        >>> check_output_file(tempfile.mkdtemp(), "--plot")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.cli.errors.CommandLineError: --plot ...: it is a folder; give a file path inside it...
    """
    path = Path(path)
    if path.is_dir():
        raise CommandLineError(f"{flag} {path}: it is a folder; give a file path inside it, e.g. {path / 'out'}")
    if path.exists() and not os.access(path, os.W_OK):
        raise CommandLineError(f"{flag} {path}: the file cannot be overwritten (permission denied)")
    _check_can_create_in(path, flag)
    return path


def check_env(env_id: str, env_kwargs: Any = None, env_flag: str = "--env",
              kwargs_flag: str = "--env-kwargs") -> None:
    """Refuse an unknown env id or a keyword its constructor does not take, before any env is built.

    Example:
        >>> check_env("CartPole-v1", {"widht": 64})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.cli.errors.CommandLineError: env_kwargs (--env-kwargs): CartPole-v1 does not take the keyword argument 'widht'...
    """
    from vlmsafe_wrappers.stack import UnknownEnvError, check_env_kwargs, env_spec

    try:
        env_spec(env_id)
    except UnknownEnvError as exc:
        raise CommandLineError(f"env ({env_flag}): {exc}") from exc
    if env_kwargs and isinstance(env_kwargs, dict):
        try:
            check_env_kwargs(env_id, env_kwargs)
        except UnknownEnvError as exc:
            raise CommandLineError(f"env_kwargs ({kwargs_flag}): {exc}") from exc


def check_scorer_factory(spec: Any, kwargs: Any = None, flag: str = "--scorer",
                         kwargs_flag: str = "--scorer-kwargs") -> None:
    """For a custom scorer ``package.module:factory``: find the factory and fit ``kwargs`` to it, without calling it.

    The factory may load a large model, so it is called where training needs it; an exception
    raised while its module is imported (a bug in it) propagates with its traceback.

    Example:
        >>> check_scorer_factory("vlmsafe_wrappers.runner.scorers:no_such_factory")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.cli.errors.CommandLineError: scorer (--scorer): scorer '...:no_such_factory': module ... has no attribute...
    """
    from vlmsafe_wrappers.runner.scorers import ScorerArgumentsMismatch, ScorerFactoryNotFound, is_custom_scorer
    from vlmsafe_wrappers.runner.scorers import check_scorer_factory as check_factory

    if not is_custom_scorer(spec):
        return
    try:
        check_factory(spec, kwargs)
    except ScorerArgumentsMismatch as exc:
        raise CommandLineError(str(exc).replace("scorer_kwargs", f"scorer_kwargs ({kwargs_flag})", 1)
                               + f" (the factory {spec})") from None
    except ScorerFactoryNotFound as exc:
        raise CommandLineError(f"scorer ({flag}): {exc}") from exc
    except (ImportError, TypeError, ValueError) as exc:
        if isinstance(exc, ImportError) or str(exc).startswith(f"scorer {spec!r}"):
            raise CommandLineError(f"scorer ({flag}): {exc}") from exc
        raise


#: what makes CLIPScorer read ``pretrained`` as a checkpoint path rather than an open_clip tag
_CHECKPOINT_SUFFIXES = (".pt", ".pth", ".bin", ".safetensors", ".ckpt")


def check_checkpoint_path(value: Any, flag: str = "--clip-pretrained") -> None:
    """A ``--clip-pretrained`` that is a path (a ``/``, or a checkpoint suffix) must name a file; tags pass.

    Said before torch and open_clip are imported (seconds), in the flag's name.

    Example:
        >>> check_checkpoint_path("openai"); check_checkpoint_path(None)
        >>> check_checkpoint_path("/no/such/clip.safetensors")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.cli.errors.CommandLineError: clip_pretrained (--clip-pretrained): no checkpoint file /no/such/clip.safetensors...
    """
    if value is None:
        return
    text = os.fspath(value)
    if not ("/" in text or os.sep in text or text.endswith(_CHECKPOINT_SUFFIXES)):
        return
    path = Path(text).expanduser()
    if path.is_dir():
        raise CommandLineError(f"clip_pretrained ({flag}): {path} is a folder; give the checkpoint file inside it "
                               f"(e.g. {path / 'open_clip_model.safetensors'})")
    if not path.is_file():
        raise CommandLineError(f"clip_pretrained ({flag}): no checkpoint file {path}; give an open_clip checkpoint "
                               f"file (docs/scoring.md), a pretrained tag such as openai, or none (random weights)")


def check_run_dirs(paths: Any, require_train_config: bool = True) -> None:
    """Refuse any path that is not a run directory (missing, a file, no readable ``config.json``), before work starts.

    Example:
        >>> import tempfile
        >>> check_run_dirs([tempfile.mkdtemp()])  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        FileNotFoundError: ... is not a run directory: .../config.json is missing (make one with `vlmsafe train --out DIR`)
    """
    from vlmsafe_wrappers.runner.rundir import RunDir

    for path in paths:
        path = Path(path)
        if not path.exists():
            raise CommandLineError(f"{path}: no such run directory (give folders written by `vlmsafe train --out`)")
        if not path.is_dir():
            raise CommandLineError(f"{path}: it is a file, not a run directory (give folders written by "
                                   f"`vlmsafe train --out`)")
        RunDir(path).read_config(require_train_config)  # names the missing or damaged config.json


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
        blocker = _first_existing(Path(where).parent)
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
