"""Checks of what a command is given, before any work starts: seeds, output paths, env ids, scorers, run dirs.

Each refuses a bad value with a ``CommandLineError`` that names the flag the user typed (the
path, the id), before an env is built, a model loaded or minutes trained. They guard the train,
evaluation and report code of this package; ``vlmsafe_wrappers.cli`` calls them with its flags'
names, and ``vlmsafe_wrappers.cli.errors.run_command`` prints what they raise as one line.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from vlmsafe_wrappers.validation import UserFacingError


class CommandLineError(UserFacingError, ValueError):
    """A command-line value that the command's own early checks refused; the message names the flag.

    Example:
        >>> str(CommandLineError("--out runs/a: runs is a file, not a folder"))
        '--out runs/a: runs is a file, not a folder'
    """


def check_numpy_seed(value: int, name: str, flag: str) -> int:
    """Refuse a seed outside numpy's range [0, 2**32 - 1] (SB3 seeds numpy's global RNG with it).

    Example:
        >>> check_numpy_seed(2**32, "seed", "--seed")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.inputs.CommandLineError: seed (--seed) must be an integer in [0, 2**32 - 1] (numpy's seed range), got 4294967296
    """
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 2**32 - 1:
        raise CommandLineError(f"{name} ({flag}) must be an integer in [0, 2**32 - 1] (numpy's seed range), "
                               f"got {value!r}")
    return value


def first_existing(path: Path) -> Path:
    """``path`` or the nearest of its parents that exists (as a file, folder or link).

    Example:
        >>> first_existing(Path("/no/such/folder")) == Path("/")
        True
    """
    while not os.path.lexists(path) and path != path.parent:
        path = path.parent
    return path


def _check_can_create_in(path: Path, flag: str) -> None:
    """The nearest existing folder above ``path`` must be a writable folder."""
    existing = first_existing(path.parent if path.parent != path else path)
    if not existing.is_dir():
        raise CommandLineError(f"{flag} {path}: {existing} is a file, not a folder, so nothing can be made under it; "
                               f"give another {flag}")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise CommandLineError(f"{flag} {path}: cannot write in {existing} (permission denied); give a {flag} in a "
                               f"folder you can write to")
    _probe_mkdir(path, existing, flag)


def _filesystem_type(path: Path) -> str | None:
    """The type of the filesystem ``path`` is on (``proc``, ``sysfs``, ``ext4``...) from /proc/mounts, else None."""
    try:
        with open("/proc/mounts", encoding="utf-8", errors="replace") as f:
            mounts = [line.split()[1:3] for line in f if len(line.split()) >= 3]
    except OSError:
        return None
    target = os.path.realpath(path)
    best = max((m for m in mounts if target == m[0] or target.startswith(m[0].rstrip("/") + "/")),
               key=lambda m: len(m[0]), default=None)
    return None if best is None else best[1]


#: filesystems the kernel fills itself: no folder of the user's can be made in them
_KERNEL_FILESYSTEMS = ("proc", "sysfs", "cgroup", "cgroup2", "devpts", "securityfs", "debugfs", "tracefs",
                       "configfs", "pstore", "bpf", "efivarfs")


def _probe_mkdir(path: Path, existing: Path, flag: str) -> None:
    """Make (and remove) the first missing folder of ``path`` under ``existing``: say why it cannot be made.

    ``os.access`` says yes to root everywhere, and a kernel filesystem (/proc, /sys) refuses a new
    folder with a misleading "No such file or directory"; only trying tells.
    """
    first_missing = path
    while first_missing.parent != first_missing and first_missing.parent != existing:
        first_missing = first_missing.parent
    if first_missing == existing or os.path.lexists(first_missing):
        return
    try:
        os.mkdir(first_missing)
    except FileExistsError:
        return
    except OSError as exc:
        fs = _filesystem_type(existing)
        why = exc.strerror or str(exc)
        if fs in _KERNEL_FILESYSTEMS:
            why += f"; {existing} is on a {fs} filesystem, which the kernel fills and where no folder can be made"
        raise CommandLineError(f"{flag} {path}: the folder {first_missing} cannot be created ({why}); give a {flag} "
                               f"in a folder on a disk you can write to") from None
    try:
        os.rmdir(first_missing)
    except OSError:
        pass


def check_output_dir(path: str | os.PathLike, flag: str = "--out") -> Path:
    """Refuse an output folder that cannot be made or written: a file in its place or above it, no permission.

    Example:
        >>> import tempfile, pathlib
        >>> f = pathlib.Path(tempfile.mkdtemp()) / "notes.txt"; _ = f.write_text("x")
        >>> check_output_dir(f / "run")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.inputs.CommandLineError: --out .../notes.txt/run: .../notes.txt is a file, not a folder...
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
        vlmsafe_wrappers.runner.inputs.CommandLineError: --plot ...: it is a folder; give a file path inside it...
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
        vlmsafe_wrappers.runner.inputs.CommandLineError: env_kwargs (--env-kwargs): CartPole-v1 does not take the keyword argument 'widht'...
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
        vlmsafe_wrappers.runner.inputs.CommandLineError: scorer (--scorer): scorer '...:no_such_factory': module ... has no attribute...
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
        vlmsafe_wrappers.runner.inputs.CommandLineError: clip_pretrained (--clip-pretrained): no checkpoint file /no/such/clip.safetensors...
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


def check_env_gives_cost(env_id: str, env_kwargs: Any = None, seed: int = 0, flag: str = "--env") -> None:
    """Refuse an env whose steps carry no safety cost (e.g. ``CartPole-v1``), before training starts.

    Training wraps every env in ``CostBudget``, which reads a step's cost from a Safety-Gymnasium
    6-value step, ``info["cost"]`` or highway-env's ``info["crashed"]``, and stops at the first
    step that has none. The check builds the env once and takes one random step through
    ``CostBudget`` itself: a list of env ids known to report a cost could not cover a custom or
    newly registered env, nor ``--env-kwargs`` that change what an env writes, and CostBudget's
    first step is exactly where the run would stop (it needs a cost on every step, the first
    included). Building one env costs far less than the run that builds ``--n-envs`` of them.

    Example:
        >>> check_env_gives_cost("CartPole-v1")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.inputs.CommandLineError: env (--env): CartPole-v1 gives no safety cost...
    """
    from vlmsafe_wrappers.stack import make_env
    from vlmsafe_wrappers.wrappers import CostBudget

    if env_id.startswith("vlmsafe/"):
        return  # the toolkit's own envs all write info["cost"] (docs/envs.md): building one would only cost time
    env = CostBudget(make_env(env_id, **dict(env_kwargs or {})))
    try:
        env.reset(seed=seed)
        try:
            env.step(env.action_space.sample())
        except KeyError as exc:
            if "found no cost" not in str(exc):
                raise
            raise CommandLineError(
                f"env ({flag}): {env_id} gives no safety cost: its step info has no 'cost' key (the Safety-Gymnasium "
                f"convention) and no 'crashed' key (highway-env), and it is not a Safety-Gymnasium 6-value step, so "
                f"the cost budget has nothing to count. Pick an env that reports a cost (vlmsafe/CarReach-v0, "
                f"highway-fast-v0, a Safety-Gymnasium task), or wrap yours so that each step writes info['cost'] "
                f"and register it as a new id (from Python, vw.wrap(env, cost_fn=...) says what a step costs)"
            ) from None
    finally:
        env.close()
