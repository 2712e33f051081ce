"""Which code a stored file may make a command import: the rule behind ``--trust-code``.

A run directory's ``config.json``, a ``vlmsafe train --config`` file and a sweep file can name
code by import path: a custom scorer ``package.module:factory`` (imported, then called with
``scorer_kwargs``) and a Gymnasium id ``module:EnvName-v0`` (gym imports ``module`` to register
it). Importing a module runs it, so such a file is code, like a Hugging Face repository with
custom modeling code. The same rule as Hugging Face's ``trust_remote_code`` applies: a path that a
file names is imported only when

- the same path is also given on the command line, with the flag that names that kind of code
  (``--scorer package.module:factory``, ``--env module:EnvName-v0``): the user typed it, so it
  is theirs; or
- ``--trust-code`` is given: the user vouches for the whole file (a run directory they trained,
  a sweep file they wrote).

Otherwise ``check_trusted`` refuses in one line (``UntrustedCode``, exit status 2) that names the
file, each path, and both ways to accept it, before anything is imported.

What the rule does not cover: SB3's ``model.zip`` and an off-policy run's ``replay.pkl`` are
pickles, and unpickling one runs whatever code it names. ``--trust-code`` does not make them
safe, and no flag can: load only run directories you trust (docs/training.md, "Security").

Example:
    >>> check_trusted([CodePath("scorer", "subprocess:getoutput", "--scorer")], where="runs/a/config.json")
    Traceback (most recent call last):
    ...
    vlmsafe_wrappers.runner.trust.UntrustedCode: runs/a/config.json names code to import: scorer 'subprocess:getoutput'; it is imported only if you trust this run directory: pass --trust-code, or give --scorer subprocess:getoutput yourself
    >>> check_trusted([CodePath("scorer", "mypkg.scorers:make", "--scorer")], given={"scorer": "mypkg.scorers:make"})
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from vlmsafe_wrappers.runner.inputs import CommandLineError

#: the flag of ``vlmsafe train`` (and ``probe``) that gives each kind of code on the command line
TRAIN_FLAGS = {"scorer": "--scorer", "env": "--env"}

#: the flag that vouches for every path a file names
TRUST_FLAG = "--trust-code"


class UntrustedCode(CommandLineError):
    """A file names code to import that the command line neither gave nor trusted (``--trust-code``).

    Example:
        >>> issubclass(UntrustedCode, CommandLineError)
        True
    """


@dataclass(frozen=True)
class CodePath:
    """An import path that a file names: its kind, the path, and the flag that would give it instead.

    ``flag`` is the option of the command at hand that names this kind of code (``--scorer``),
    or None where the command has none (``vlmsafe eval`` takes no ``--env``). A flag that ends in
    ``=`` is a Python keyword (``scorer=``), shown as ``scorer='pkg.mod:f'``.

    Example:
        >>> CodePath("scorer", "mypkg.scorers:make", "--scorer").given_as()
        '--scorer mypkg.scorers:make'
        >>> CodePath("scorer", "mypkg.scorers:make", "scorer=").given_as()
        "scorer='mypkg.scorers:make'"
    """

    kind: str
    path: str
    flag: str | None = None

    def given_as(self) -> str | None:
        """How a user gives this path themselves, or None where the command has no flag for it."""
        if self.flag is None:
            return None
        return f"{self.flag}{self.path!r}" if self.flag.endswith("=") else f"{self.flag} {self.path}"


def is_import_path_env(env_id: Any) -> bool:
    """Whether a Gymnasium id is ``module:EnvName``: making it imports ``module`` first.

    Example:
        >>> is_import_path_env("mypkg.envs:Maze-v0"), is_import_path_env("vlmsafe/CarReach-v0")
        (True, False)
    """
    return isinstance(env_id, str) and ":" in env_id


def code_paths(config: Any, flags: Mapping[str, str] | None = None, kinds: Iterable[str] = ("scorer", "env")
               ) -> list[CodePath]:
    """The import paths that a train block, a ``TrainConfig`` or a saved ``train_config`` names.

    A custom ``scorer`` (``package.module:factory``) and an ``env`` id ``module:EnvName``; a
    value of another type (a damaged file) names nothing here, and is refused by the code that
    reads it. ``flags`` maps each kind to the command's flag for it (default: ``vlmsafe train``'s).

    Example:
        >>> code_paths({"env": "mypkg.envs:Maze-v0", "scorer": "oracle"})
        [CodePath(kind='env', path='mypkg.envs:Maze-v0', flag='--env')]
        >>> code_paths({"env": "vlmsafe/CarReach-v0", "scorer": "mypkg.scorers:make"}, flags={})
        [CodePath(kind='scorer', path='mypkg.scorers:make', flag=None)]
    """
    from vlmsafe_wrappers.runner.scorers import is_custom_scorer

    flags = TRAIN_FLAGS if flags is None else flags
    get = config.get if isinstance(config, Mapping) else (lambda key: getattr(config, key, None))
    found = []
    for kind in kinds:
        value = get(kind)
        if (kind == "scorer" and is_custom_scorer(value)) or (kind == "env" and is_import_path_env(value)):
            found.append(CodePath(kind, value, flags.get(kind)))
    return found


def sweep_code_paths(data: Any) -> list[CodePath]:
    """The import paths a sweep file's mapping names: its ``scorer`` and the ``module:EnvName`` ids of ``envs``.

    A sweep file's train block cannot name either (``SweepConfig`` refuses ``train.scorer`` and
    ``train.env``), nor can its grid. ``vlmsafe sweep`` has no flag that gives them, so each
    path's ``flag`` is None.

    Example:
        >>> sweep_code_paths({"envs": ["CartPole-v1", "mypkg.envs:Maze-v0"], "scorer": "mypkg.scorers:make"})
        [CodePath(kind='scorer', path='mypkg.scorers:make', flag=None), CodePath(kind='env', path='mypkg.envs:Maze-v0', flag=None)]
    """
    if not isinstance(data, Mapping):
        return []
    found = code_paths({"scorer": data.get("scorer")}, flags={}, kinds=("scorer",))
    envs = data.get("envs")
    for env in [envs] if isinstance(envs, str) else envs if isinstance(envs, list) else []:
        found += code_paths({"env": env}, flags={}, kinds=("env",))
    return found


def check_trusted(named: Iterable[CodePath], given: Mapping[str, Any] | None = None, trust_code: bool = False,
                  where: str = "the run directory's config.json", what: str = "run directory",
                  trust_flag: str = TRUST_FLAG) -> None:
    """Refuse to import what a file names unless the command line gives the same path, or trusts the file.

    Args:
        named: the import paths that the file ``where`` names (``code_paths``, ``sweep_code_paths``).
        given: each kind's value on the command line (``{"scorer": args.scorer, "env": args.env}``;
            None: not given). A path counts as given only as its own kind (``--scorer P`` does
            not vouch for an env ``P``) and only as the same string.
        trust_code: ``--trust-code``: every path that ``where`` names is accepted.
        where: the file, as the message names it (``RUN/config.json``, ``sweep.yaml``).
        what: what the user trusts by passing ``trust_flag`` ("run directory", "sweep file").
        trust_flag: how the message says to trust it (``--trust-code``; ``trust_code=True`` in Python).

    Raises ``UntrustedCode`` naming every path that is neither given nor trusted.

    Example:
        >>> check_trusted([CodePath("env", "mypkg.envs:Maze-v0")], where="sweep.yaml", what="sweep file")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.trust.UntrustedCode: sweep.yaml names code to import: env 'mypkg.envs:Maze-v0'; it is imported only if you trust this sweep file: pass --trust-code
        >>> check_trusted([CodePath("env", "mypkg.envs:Maze-v0")], trust_code=True)
    """
    if isinstance(trust_code, bool) and trust_code:
        return
    if not isinstance(trust_code, bool):
        raise TypeError(f"trust_code must be True or False, got {trust_code!r}")
    given = dict(given or {})
    untrusted = [p for p in named if given.get(p.kind) != p.path]
    if not untrusted:
        return
    listed = ", ".join(f"{p.kind} {p.path!r}" for p in dict.fromkeys(untrusted))
    yourself = [p.given_as() for p in dict.fromkeys(untrusted)]
    # Offered only where the flags can give every path: giving some of them would still be refused.
    alternative = f", or give {' '.join(yourself)} yourself" if all(yourself) else ""
    raise UntrustedCode(f"{where} names code to import: {listed}; it is imported only if you trust this {what}: "
                        f"pass {trust_flag}{alternative}")
