"""One writer per run or sweep directory: an exclusive lock held for the life of the writing process.

Two ``vlmsafe train --resume`` on one ``--out`` would both append to ``progress.csv`` and both write
checkpoints; each can exit 0 while the directory ends up mixing their steps. ``DirLock`` takes
``fcntl.flock(LOCK_EX | LOCK_NB)`` on ``DIR/.lock`` and writes the holder's pid, host, start time
and command into it, so a second writer is refused at once with a ``RunDirLocked`` naming the
holder. The kernel drops a flock when the holding process dies (kill -9 included), so a lock
left by a dead process is free: the next writer takes it over, and says whose it was. The file
itself is never deleted (deleting it would let two processes lock two different files); a clean
release empties it, so a non-empty file found free means its holder died without releasing it.

``train()`` holds the lock of its run directory, ``run_sweep()`` that of its sweep directory.
``vlmsafe eval`` takes none: it reads the atomic copies a training writes and writes only
``RUN/eval/``, which training never touches.

Example:
    >>> import tempfile
    >>> folder = tempfile.mkdtemp()
    >>> with DirLock(folder) as lock:
    ...     try:
    ...         DirLock(folder).acquire()
    ...     except RunDirLocked as refused:
    ...         print(refused.holder["pid"] == os.getpid())
    True
"""

from __future__ import annotations

import fcntl
import functools
import inspect
import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Any, Callable, TypeVar

from vlmsafe_wrappers.validation import UserFacingError

__all__ = ["LOCK_FILE", "DirLock", "RunDirLocked", "holding_dir_lock"]

#: The lock file's name inside a run or sweep directory.
LOCK_FILE = ".lock"

F = TypeVar("F", bound=Callable[..., Any])


def _pid_running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, as another user's
        return True
    return True


def _describe_holder(holder: dict[str, Any] | None) -> str:
    if holder is None:
        return "a process that has not written its name into the lock file yet (it is just starting)"
    parts = [f"pid {holder.get('pid')}", f"on host {holder.get('host')}"]
    if holder.get("started"):
        parts.append(f"since {holder['started']}")
    text = " ".join(parts)
    if holder.get("command"):
        text += f" (`{holder['command']}`)"
    return text


class RunDirLocked(UserFacingError, OSError):
    """Another process (or another call in this one) is writing the run or sweep directory.

    An ``OSError``: the directory is busy, nothing is wrong with its contents; a ``UserFacingError``:
    the ``vlmsafe`` command says it in one line.

    Attributes:
        folder: the locked directory.
        holder: what the holder wrote into the lock file (``pid``, ``host``, ``started``,
            ``command``), or None when it had not written it yet.

    Example:
        >>> e = RunDirLocked(Path("runs/a"), {"pid": 42, "host": "h", "started": "t", "command": "vlmsafe train"})
        >>> "pid 42" in str(e)
        True
    """

    def __init__(self, folder: Path, holder: dict[str, Any] | None, what: str = "run directory") -> None:
        self.folder, self.holder = folder, holder
        advice = "wait for it to finish, or stop it first (its checkpoints let it be resumed)"
        if holder is not None and holder.get("pid") == os.getpid() and holder.get("host") == socket.gethostname():
            advice = ("it is held by this very process: another call writing the same directory has not returned "
                      "yet (two trainings into one directory at once)")
        elif holder is not None and holder.get("host") == socket.gethostname() and isinstance(holder.get("pid"), int) \
                and not _pid_running(holder["pid"]):
            advice = (f"pid {holder['pid']} is no longer running, but a process it started (an env worker it forked) "
                      f"still holds the lock; it is released when that process exits")
        super().__init__(
            f"{folder} is in use: {what} locked by {_describe_holder(holder)}. Two processes writing one {what} "
            f"would interleave its checkpoints and logs, so this one stops here; {advice}, or use another --out"
        )
        self.what = what

    def __reduce__(self):  # picklable (Ray carries a trial's exception to the driver)
        return (type(self), (self.folder, self.holder, self.what), {"args": self.args})


class DirLock:
    """``flock`` on ``folder/.lock`` with the holder's name in it; a context manager.

    ``acquire()`` creates ``folder`` if needed and raises ``RunDirLocked`` at once (no waiting)
    when another process holds the lock. ``previous`` is the holder a dead process left in the
    file (it was killed while holding the lock), or None; ``takeover_note()`` words it.
    ``release()`` (also on exit of the ``with`` block, and when the object is collected) empties
    the file and unlocks it. The kernel releases the lock of a process that dies.

    Args:
        folder: the run or sweep directory.
        what: how messages name it ("run directory", "sweep directory").

    Example:
        >>> import tempfile
        >>> lock = DirLock(tempfile.mkdtemp()).acquire()
        >>> json.loads(lock.path.read_text())["pid"] == os.getpid()
        True
        >>> lock.release(); lock.path.read_text()
        ''
    """

    def __init__(self, folder: str | os.PathLike, what: str = "run directory") -> None:
        self.folder = Path(folder)
        self.what = what
        self.path = self.folder / LOCK_FILE
        self.previous: dict[str, Any] | None = None
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock now."""
        return self._fd is not None

    def acquire(self) -> "DirLock":
        if self._fd is not None:
            raise RuntimeError(f"{self.path} is already held by this DirLock; release it first")
        self.folder.mkdir(parents=True, exist_ok=True)
        # O_CREAT without O_TRUNC: the holder's name must stay readable until the lock is ours.
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_holder(fd)
            os.close(fd)
            raise RunDirLocked(self.folder, holder, self.what) from None
        except OSError as error:
            os.close(fd)
            raise OSError(error.errno, f"cannot lock {self.path} ({error.strerror}): the filesystem of {self.folder} "
                                       f"does not support flock; use a local disk for --out") from None
        try:
            self.previous = _read_holder(fd)
            me = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                  "command": " ".join(sys.argv)[:500]}
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(me) + "\n").encode("utf-8"), 0)
            os.fsync(fd)
        except BaseException:
            os.close(fd)  # closing drops the lock
            raise
        self._fd = fd
        return self

    def takeover_note(self) -> str | None:
        """A line saying whose stale lock was taken over, or None when the lock was left clean."""
        if self.previous is None:
            return None
        return (f"note: {self.path} named {_describe_holder(self.previous)}, which ended without releasing it "
                f"(killed?); the lock was free and this process (pid {os.getpid()}) holds it now")

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            os.ftruncate(fd, 0)  # emptied while still held: a free lock with a name in it means its holder died
        except OSError:
            pass
        finally:
            os.close(fd)  # drops the flock

    def __enter__(self) -> "DirLock":
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()

    def __del__(self) -> None:
        self.release()


def _read_holder(fd: int) -> dict[str, Any] | None:
    try:
        data = os.pread(fd, 4096, 0)
    except OSError:
        return None
    if not data.strip():
        return None
    try:
        holder = json.loads(data)
    except ValueError:
        return {"pid": None, "host": None, "started": None, "command": None,
                "unreadable": data[:200].decode("utf-8", "replace")}
    return holder if isinstance(holder, dict) else None


def holding_dir_lock(argument: str, what: str) -> Callable[[F], F]:
    """Decorate a function so that it holds the ``DirLock`` of its ``argument`` (a folder) while it runs.

    Example:
        >>> import tempfile
        >>> @holding_dir_lock("out", what="sweep directory")
        ... def work(out):
        ...     return (Path(out) / LOCK_FILE).read_text() != ""
        >>> work(tempfile.mkdtemp())
        True
    """

    def decorate(function: F) -> F:
        signature = inspect.signature(function)

        @functools.wraps(function)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            bound = signature.bind(*args, **kwargs)
            bound.apply_defaults()
            folder = bound.arguments[argument]
            with DirLock(Path(folder).resolve(), what=what) as lock:
                note = lock.takeover_note()
                if note:
                    print(note, flush=True)
                return function(*args, **kwargs)

        return wrapper  # type: ignore[return-value]

    return decorate
