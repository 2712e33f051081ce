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


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically: readers see the old file or the new one, never a part.

    Example:
        >>> import tempfile, pathlib
        >>> p = pathlib.Path(tempfile.mkdtemp()) / "state.bin"
        >>> atomic_write_bytes(p, b"abc"); p.read_bytes()
        b'abc'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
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
