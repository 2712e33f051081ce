"""Files that survive a kill: atomic writes, and readers that say which file is broken and how.

A training run that is killed (SIGKILL, a preempted node, a full disk) must never leave a state
file half written. Every writer here writes a temporary file in the destination's folder, flushes
and fsyncs it, then ``os.replace``s it over the destination (atomic on POSIX), and fsyncs the
folder so the rename itself is durable. A reader of a missing, empty or truncated JSON file raises
``StateFileError`` naming the file and what was found, instead of a bare ``JSONDecodeError``.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

from vlmsafe_wrappers.validation import UserFacingError


class StateFileError(UserFacingError, ValueError):
    """A state file (JSON config, seeds, multiplier, gate, checkpoint manifest) is missing or unreadable.

    A ``ValueError``, so code that already catches bad values catches it too; a ``UserFacingError``,
    so the ``vlmsafe`` command prints it in one line.

    Example:
        >>> issubclass(StateFileError, ValueError)
        True
    """


def fsync_dir(folder: str | os.PathLike) -> None:
    """fsync a folder so that a rename or a new file in it survives a power loss (no-op where unsupported).

    Example:
        >>> import tempfile
        >>> fsync_dir(tempfile.mkdtemp())
    """
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def current_umask() -> int:
    """The process's umask, read without changing it where Linux shows it (``/proc/self/status``).

    Example:
        >>> 0 <= current_umask() <= 0o777
        True
    """
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    # Elsewhere the only way to read it is to set it: set it back at once.
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _mode_for(path: Path) -> int:
    """The mode ``open(path, "w")`` would leave: an existing file keeps its own, a new one 0666 less the umask."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        return 0o666 & ~current_umask()


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: readers see the old file or the new one, never a part.

    The file gets the mode ``open(path, "w")`` would give it (0644 under the usual umask 022; an
    existing file keeps its mode), not ``mkstemp``'s private 0600, so collaborators who can read
    the folder can read the run.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "state.bin"
        >>> atomic_write_bytes(p, b"abc"); p.read_bytes()
        b'abc'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = _mode_for(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    fsync_dir(path.parent)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """``atomic_write_bytes`` for UTF-8 text.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "note.txt"
        >>> atomic_write_text(p, "λ = 0.5"); p.read_text(encoding="utf-8")
        'λ = 0.5'
    """
    atomic_write_bytes(path, text.encode("utf-8"))


def _numpy_to_python(value: Any) -> Any:
    if hasattr(value, "tolist"):  # numpy scalars and arrays
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serializable")


def write_json(path: str | os.PathLike, data: Any) -> None:
    """Write ``data`` as indented JSON (numpy values included) atomically, creating parent folders.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "a" / "x.json"
        >>> write_json(p, {"lambda": 0.5}); read_json(p)
        {'lambda': 0.5}
    """
    atomic_write_text(path, json.dumps(data, indent=2, sort_keys=True, default=_numpy_to_python))


def read_json(path: str | os.PathLike, what: str = "state file") -> Any:
    """Read a JSON file; a missing, empty, binary (not UTF-8) or corrupt file raises ``StateFileError`` naming it.

    ``what`` says what the file is for ("the run's config", "the multiplier state"), so the error
    tells the user which part of a run is damaged.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "seeds.json"
        >>> _ = p.write_text('{"train": [0, 1')
        >>> read_json(p, "the seed pools")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.fileio.StateFileError: ...seeds.json (the seed pools) is not valid JSON...
        >>> _ = p.write_bytes(b"\\xff\\x00garbage")
        >>> read_json(p, "the seed pools")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.fileio.StateFileError: ...seeds.json (the seed pools) is not a JSON text file: byte 0 of 9 (0xff)...
    """
    path = Path(path)
    if path.is_dir():
        raise StateFileError(f"{path} ({what}) is a folder, not a JSON file")
    if not path.is_file():
        raise StateFileError(f"{path} ({what}) does not exist")
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        # Binary garbage (a disk error, a file copied over it, the wrong file): say so, not "codec can't decode".
        raise StateFileError(f"{path} ({what}) is not a JSON text file: byte {e.start} of {len(data)} "
                             f"(0x{data[e.start]:02x}) is not UTF-8 ({e.reason}); it was overwritten or damaged; "
                             f"restore it from a checkpoint or rerun the step that writes it") from None
    if not text.strip():
        raise StateFileError(f"{path} ({what}) is empty: it was probably cut off by a kill during a write; "
                             f"restore it from a checkpoint or rerun the step that writes it")
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise StateFileError(f"{path} ({what}) is not valid JSON ({e.msg} at line {e.lineno}, column {e.colno}; "
                             f"{len(text)} bytes): it is truncated or was edited by hand") from None
