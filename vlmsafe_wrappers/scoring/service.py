"""One scorer per node: a service process holds the model, and every caller on the node sends it frames.

A sweep of N trials on one machine would otherwise load N copies of the VLM (N copies in GPU memory,
N half-empty batches). ``connect_scorer(description)`` finds the node's service for a scorer
description, or starts it, and returns a ``ServiceScorer``: a client with the Scorer interface
(``score(frames) -> Scores``, and the served scorer's ``resizes_frames``, ``gate_kind``,
``neutral_margin``, ``device`` and ``input_size``), so ``VecVLMScore`` and the gate's calibration
use it as they would the model itself.

How it works:

- A *description* is a JSON mapping ``{"factory": "package.module:function", "kwargs": {...}}``;
  the service builds its scorer with ``function(**kwargs)``, exactly as a caller would have built
  its own (``vlmsafe_wrappers.runner.scorer_service`` describes a run's scorer so). Its SHA-256
  names the service's files in a per-user folder (``service_dir()``): ``<key>.sock`` (the Unix
  socket), ``<key>.json`` (pid, socket, log: written once the service listens), ``<key>.key`` (the
  connection's authkey, mode 0600), ``<key>.log`` (the service's output) and ``<key>.lock``.
- The first caller that finds no live service starts one, holding ``<key>.lock`` (``flock``) from
  the check until it is connected, so concurrent callers start one service between them; the
  service runs in a session of its own (``python -m vlmsafe_wrappers.scoring.service``), so it
  outlives the process that started it, and a Ctrl-C in that process's terminal does not reach it.
- The service reads each client on a thread of its own and checks every request on arrival
  (dtype, shape, size): a bad request gets an error that names its caller and never enters a
  batch. One batching loop takes what arrived within ``window_ms`` (or less: it stops waiting once
  every connected client has a request in), concatenates the frames of one shape, calls
  ``scorer.score`` once and sends each caller its rows. Should a batch fail, each request in it
  is scored alone, so only the faulty one gets the error.
- It exits ``idle_grace_s`` seconds after its last client left (or after starting, if none ever
  connects), under the same lock, so a caller never connects to a service on its way out.

A caller whose service dies gets ``ScorerServiceDied`` (one line naming the service, its pid and
socket, and what to do), the same kind of error as a dead env worker (``WorkerDiedError``).

Example:
    >>> desc = {"factory": "vlmsafe_wrappers.runner.scorers:_example_scorer", "kwargs": {}}
    >>> scorer = connect_scorer(desc, client="doc example")  # doctest: +SKIP
    >>> scorer.score(np.zeros((2, 8, 8, 3), np.uint8)).cost.tolist()  # doctest: +SKIP
    [1.0, 1.0]
    >>> scorer.close()  # doctest: +SKIP
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import hashlib
import importlib
import json
import os
import queue
import secrets
import subprocess
import sys
import tempfile
import threading
import time
import weakref
from dataclasses import dataclass, field
from multiprocessing.connection import AuthenticationError, Client, Connection, Listener
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from vlmsafe_wrappers.scoring.base import Scores, validate_frames
from vlmsafe_wrappers.validation import UserFacingError
from vlmsafe_wrappers.worker_faults import describe_exit, process_state

__all__ = ["ScorerService", "ServiceScorer", "ScorerServiceDied", "ScorerServiceFailedToStart", "ServiceRefusedFrames",
           "connect_scorer", "description_key", "service_dir", "DEFAULT_WINDOW_MS", "DEFAULT_IDLE_GRACE_S"]

#: milliseconds the batching loop waits for more requests after the first one of a batch
DEFAULT_WINDOW_MS = 5.0
#: seconds a service with no clients stays up, so the next trial of a sweep finds the model loaded
DEFAULT_IDLE_GRACE_S = 30.0
#: seconds a starting caller waits for the service to load its model and listen
DEFAULT_START_TIMEOUT_S = 600.0
#: the largest frame side a service takes from a scorer that resizes frames itself (a bigger one is a bug upstream)
DEFAULT_MAX_FRAME_SIDE = 4096
#: environment variables that set the window and the grace period of a service a run starts
WINDOW_ENV, GRACE_ENV, DIR_ENV = ("VLMSAFE_SCORER_SERVICE_WINDOW_MS", "VLMSAFE_SCORER_SERVICE_IDLE_S",
                                  "VLMSAFE_SCORER_SERVICE_DIR")
# A Unix socket path is limited to 107 bytes on Linux (sun_path).
_MAX_SOCKET_PATH = 107


# --------------------------------------------------------------------------- errors


class ScorerServiceDied(UserFacingError, RuntimeError):
    """The node's scorer service died (or stopped answering) while this process waited for its scores.

    Attributes:
        scorer: the served scorer's name (e.g. "CLIPScorer"). pid, socket, log: the service's.
        how: what became of it, in words. client: this caller's name.

    Example:
        >>> e = ScorerServiceDied("CLIPScorer", 4242, "/tmp/s.sock", "/tmp/s.log", "killed by signal SIGKILL", "trial-0")
        >>> str(e).split(":")[0]
        'scorer service (CLIPScorer, pid 4242, socket /tmp/s.sock) died while scoring frames for trial-0'
    """

    def __init__(self, scorer: str, pid: int | None, socket: str, log: str | None, how: str, client: str,
                 timed_out: bool = False) -> None:
        self.scorer, self.pid, self.socket, self.log, self.how, self.client = scorer, pid, socket, log, how, client
        self.timed_out = timed_out
        what = "stopped answering" if timed_out else "died"
        super().__init__(
            f"scorer service ({scorer}, pid {pid}, socket {socket}) {what} while scoring frames for {client}: {how}. "
            f"Training cannot continue without its scores; restart the run (it starts a new service), or resume it "
            f"from its last complete checkpoint (vlmsafe train --resume)"
            + (f"; the service's output is in {log}" if log else ""))

    def __reduce__(self):  # picklable with its fields (Ray carries a trial's exception to the driver)
        return (type(self), (self.scorer, self.pid, self.socket, self.log, self.how, self.client, self.timed_out))


class ScorerServiceFailedToStart(UserFacingError, RuntimeError):
    """The scorer service could not be started (its scorer failed to build, or it did not listen in time).

    Example:
        >>> issubclass(ScorerServiceFailedToStart, RuntimeError)
        True
    """


class ServiceRefusedFrames(UserFacingError, ValueError):
    """The scorer service refused a request's frames (wrong dtype, shape or size), or its scorer failed on them.

    The message names the caller as the service knows it, and what the frames must be.

    Example:
        >>> issubclass(ServiceRefusedFrames, ValueError)
        True
    """


# --------------------------------------------------------------------------- discovery


def description_key(description: Mapping[str, Any]) -> str:
    """The 20-hex-digit SHA-256 of a scorer description (canonical JSON): its service's file names.

    Example:
        >>> description_key({"factory": "m:f", "kwargs": {"b": 1, "a": 2}}) == description_key(
        ...     {"kwargs": {"a": 2, "b": 1}, "factory": "m:f"})
        True
    """
    _check_description(description)
    text = json.dumps(description, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def service_dir() -> Path:
    """The per-user folder of this node's services: ``$VLMSAFE_SCORER_SERVICE_DIR``, or ``<tmp>/vlmsafe-scorers-<uid>``.

    Created with mode 0700; a folder that another user owns, or that others can write, is refused
    (someone could put a socket of theirs there).

    Example:
        >>> service_dir().name.startswith("vlmsafe-scorers-") or DIR_ENV in os.environ
        True
    """
    given = os.environ.get(DIR_ENV)
    folder = Path(given) if given else Path(tempfile.gettempdir()) / f"vlmsafe-scorers-{os.getuid()}"
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    info = folder.stat()
    if info.st_uid != os.getuid() or info.st_mode & 0o022:
        raise PermissionError(f"the scorer-service folder {folder} is owned by uid {info.st_uid} or writable by others "
                              f"(mode {oct(info.st_mode & 0o777)}); remove it, or point {DIR_ENV} at a folder of "
                              f"your own")
    return folder


@dataclass(frozen=True)
class _Paths:
    """The files of one service: ``<folder>/<key>.sock``, ``.json``, ``.key``, ``.log``, ``.lock``, ``.desc``."""

    key: str
    folder: Path

    def _file(self, suffix: str) -> Path:
        return self.folder / f"{self.key}.{suffix}"

    sock = property(lambda self: self._file("sock"))
    info = property(lambda self: self._file("json"))
    authkey = property(lambda self: self._file("key"))
    log = property(lambda self: self._file("log"))
    lock = property(lambda self: self._file("lock"))
    desc = property(lambda self: self._file("desc"))


def _paths(description: Mapping[str, Any]) -> _Paths:
    paths = _Paths(description_key(description), service_dir())
    if len(os.fsencode(str(paths.sock))) > _MAX_SOCKET_PATH:
        raise ValueError(f"the scorer service's socket path {paths.sock} is longer than the {_MAX_SOCKET_PATH} bytes "
                         f"a Unix socket may have; point {DIR_ENV} at a shorter folder (e.g. /tmp/vlmsafe)")
    return paths


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def _check_description(description: Any) -> None:
    if not isinstance(description, Mapping) or set(description) != {"factory", "kwargs"}:
        raise ValueError(f"a scorer description is a mapping {{'factory': 'package.module:function', 'kwargs': {{...}}}}, "
                         f"got {description!r}")
    factory = description["factory"]
    module, _, attr = str(factory).partition(":")
    if not isinstance(factory, str) or not module or not attr:
        raise ValueError(f"a scorer description's factory is 'package.module:function', got {factory!r}")
    if not isinstance(description["kwargs"], Mapping):
        raise ValueError(f"a scorer description's kwargs must be a mapping, got {description['kwargs']!r}")
    try:
        json.dumps(description, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"a scorer description must be JSON (it is hashed and handed to another process): {exc}") from None


def build_scorer(description: Mapping[str, Any]) -> Any:
    """Import a description's factory and call it with its kwargs: the scorer the service holds.

    Example:
        >>> build_scorer({"factory": "vlmsafe_wrappers.runner.scorers:_example_scorer", "kwargs": {}}).score(
        ...     np.zeros((1, 4, 4, 3), np.uint8)).cost.tolist()
        [1.0]
    """
    _check_description(description)
    module, _, attr = description["factory"].partition(":")
    obj: Any = importlib.import_module(module)
    for part in attr.split("."):
        obj = getattr(obj, part)
    scorer = obj(**dict(description["kwargs"]))
    if not callable(getattr(scorer, "score", None)):
        raise TypeError(f"{description['factory']} returned {type(scorer).__name__}, which has no score(frames) method")
    return scorer


# --------------------------------------------------------------------------- the service


def _served_attributes(scorer: Any) -> dict[str, Any]:
    """What a client mirrors of the served scorer (the attributes callers of a scorer read)."""
    preprocess = getattr(scorer, "preprocess", None)
    size = getattr(scorer, "input_size", None) or getattr(preprocess, "size", None)
    device = getattr(scorer, "device", None)
    return {"scorer": type(scorer).__name__, "repr": repr(scorer)[:300],
            "resizes_frames": getattr(scorer, "resizes_frames", False) is True,
            "gate_kind": getattr(scorer, "gate_kind", None), "neutral_margin": getattr(scorer, "neutral_margin", None),
            "device": None if device is None else str(device),
            "input_size": None if size is None else tuple(int(s) for s in np.broadcast_to(size, (2,)))}


@dataclass(eq=False)
class _Client:
    conn: Connection
    number: int
    name: str = "?"
    pid: int | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)
    alive: bool = True

    def label(self) -> str:
        return f"client {self.name!r} (pid {self.pid})"

    def send(self, message: tuple) -> None:
        with self.lock:
            try:
                self.conn.send(message)
            except (OSError, EOFError, ValueError):
                self.alive = False  # gone while we scored; the others are not affected


@dataclass
class _Request:
    client: _Client
    rid: int
    frames: np.ndarray


class ScorerService:
    """The service: listens on a Unix socket and scores every client's frames in shared batches.

    Most code never builds one: ``connect_scorer`` starts ``python -m vlmsafe_wrappers.scoring.service``,
    which does. ``serve()`` blocks until the service has been idle for ``idle_grace_s``.

    Args:
        scorer: anything with ``score(frames) -> Scores``.
        socket_path, authkey: where it listens, and the key every client must know.
        window_ms: how long a batch waits for more requests after its first one (it stops
            waiting once every connected client has one in).
        idle_grace_s: seconds without clients before it exits.
        lock_path, info_path: the node-level lock and the info file callers read (None: no
            discovery, for a service used directly).
        max_frame_side: the largest frame side it takes from a scorer that resizes frames itself.

    Example:
        >>> service = ScorerService(scorer, "/tmp/x.sock", b"key", window_ms=2.0)  # doctest: +SKIP
        >>> service.serve()  # doctest: +SKIP
    """

    def __init__(self, scorer: Any, socket_path: str | os.PathLike, authkey: bytes, window_ms: float = DEFAULT_WINDOW_MS,
                 idle_grace_s: float = DEFAULT_IDLE_GRACE_S, lock_path: str | os.PathLike | None = None,
                 info_path: str | os.PathLike | None = None, log_path: str | os.PathLike | None = None,
                 max_frame_side: int = DEFAULT_MAX_FRAME_SIDE) -> None:
        if not (window_ms >= 0 and np.isfinite(window_ms)):
            raise ValueError(f"window_ms must be a number of milliseconds >= 0, got {window_ms!r}")
        if not (idle_grace_s >= 0 and np.isfinite(idle_grace_s)):
            raise ValueError(f"idle_grace_s must be a number of seconds >= 0, got {idle_grace_s!r}")
        self.scorer = scorer
        self.socket_path = str(socket_path)
        self.authkey = authkey
        self.window_s = float(window_ms) / 1000.0
        self.idle_grace_s = float(idle_grace_s)
        self.lock_path = None if lock_path is None else Path(lock_path)
        self.info_path = None if info_path is None else Path(info_path)
        self.log_path = None if log_path is None else str(log_path)
        self.max_frame_side = int(max_frame_side)
        self.attributes = _served_attributes(scorer)
        self._requests: queue.Queue[_Request] = queue.Queue()
        self._clients: set[_Client] = set()
        self._clients_lock = threading.Lock()
        self._last_left = time.monotonic()
        self._numbers = 0
        self._listener: Listener | None = None
        #: batches, frames, requests scored; the most clients at once; seconds inside scorer.score
        self.stats: dict[str, float] = {"batches": 0, "frames": 0, "requests": 0, "refused": 0, "max_clients": 0,
                                        "score_s": 0.0}

    # -- lifecycle

    def serve(self) -> None:
        """Listen, score until idle for ``idle_grace_s``, then remove the info file and the socket."""
        listener = self._listener = Listener(self.socket_path, family="AF_UNIX", authkey=self.authkey)
        try:
            if self.info_path is not None:
                info = {"pid": os.getpid(), "socket": self.socket_path, "log": self.log_path,
                        "scorer": self.attributes["scorer"], "started": time.time()}
                tmp = self.info_path.with_suffix(".json.tmp")
                tmp.write_text(json.dumps(info))
                os.replace(tmp, self.info_path)  # whole or absent: a starting caller polls for it
            threading.Thread(target=self._accept, args=(listener,), daemon=True, name="accept").start()
            self._batch_loop()
        finally:
            self._close_listener()

    def _close_listener(self) -> None:
        listener, self._listener = self._listener, None
        if listener is not None:
            with contextlib.suppress(OSError):
                listener.close()  # unlinks the socket: under the node lock when idle, so never a successor's

    def _idle_exit(self) -> bool:
        """True when it may exit: no client for the grace period, checked under the node lock."""
        with self._clients_lock:
            if self._clients or time.monotonic() - self._last_left < self.idle_grace_s:
                return False
        lock = _locked(self.lock_path) if self.lock_path is not None else contextlib.nullcontext()
        with lock:
            # A caller holding the lock has connected (and was counted) before releasing it.
            with self._clients_lock:
                if self._clients:
                    return False
            if self.info_path is not None:
                with contextlib.suppress(FileNotFoundError):
                    self.info_path.unlink()
            self._close_listener()
        return True

    def _accept(self, listener: Listener) -> None:
        while True:
            try:
                conn = listener.accept()
            except AuthenticationError:
                continue  # a process without the key: refused, the others go on
            except OSError:
                return  # the listener was closed: the service is exiting
            with self._clients_lock:
                self._numbers += 1
                client = _Client(conn, self._numbers)
                self._clients.add(client)
                self.stats["max_clients"] = max(self.stats["max_clients"], len(self._clients))
            threading.Thread(target=self._read, args=(client,), daemon=True, name=f"client-{client.number}").start()

    def _drop(self, client: _Client) -> None:
        client.alive = False
        with self._clients_lock:
            self._clients.discard(client)
            if not self._clients:
                self._last_left = time.monotonic()
        with contextlib.suppress(OSError):
            client.conn.close()

    # -- one thread per client

    def _read(self, client: _Client) -> None:
        try:
            while True:
                try:
                    message = client.conn.recv()
                except (EOFError, OSError):
                    return  # the client closed, or its process died: the others keep being served
                except Exception as exc:  # noqa: BLE001 - an unpicklable message ends this client only
                    print(f"scorer service: {client.label()} sent an unreadable message ({exc}); dropping it",
                          file=sys.stderr, flush=True)
                    return
                kind = message[0] if isinstance(message, tuple) and message else None
                if kind == "score" and len(message) == 3:
                    _, rid, frames = message
                    problem = self._check_frames(frames)
                    if problem is not None:
                        self.stats["refused"] += 1
                        client.send(("refused", rid, f"scorer service (pid {os.getpid()}) refused the frames of "
                                                     f"{client.label()}: {problem}"))
                    else:
                        self._requests.put(_Request(client, rid, frames))
                elif kind == "hello":
                    meta = message[1] if len(message) > 1 and isinstance(message[1], dict) else {}
                    client.name, client.pid = str(meta.get("name", "?")), meta.get("pid")
                    client.send(("ready", {**self.attributes, "pid": os.getpid(), "socket": self.socket_path,
                                           "log": self.log_path}))
                elif kind == "stats":
                    with self._clients_lock:
                        clients = len(self._clients)
                    client.send(("stats", {**self.stats, "clients": clients}))
                elif kind == "bye":
                    return
                else:
                    client.send(("refused", None, f"scorer service: unknown request {str(message)[:80]!r} from "
                                                  f"{client.label()}"))
        finally:
            self._drop(client)

    def _check_frames(self, frames: Any) -> str | None:
        """What is wrong with a request's frames, or None; checked before they can spoil a shared batch."""
        try:
            validate_frames(frames)
        except (TypeError, ValueError) as exc:
            return str(exc)
        n, height, width = frames.shape[:3]
        size = self.attributes["input_size"]
        if not self.attributes["resizes_frames"] and size is not None and (height, width) != tuple(size):
            return (f"frames are {height} x {width}, but the served {self.attributes['scorer']} takes "
                    f"{size[0]} x {size[1]} and does not resize frames itself; render them at that size "
                    f"(RenderFrame(size=...)) or serve a scorer that resizes")
        if max(height, width) > self.max_frame_side:
            return (f"frames are {height} x {width}, larger than the {self.max_frame_side} px a side this service takes; "
                    f"render smaller frames (RenderFrame(size=...))")
        return None

    # -- the batching loop

    def _batch_loop(self) -> None:
        while True:
            try:
                first = self._requests.get(timeout=0.2)
            except queue.Empty:
                if self._idle_exit():
                    return
                continue
            batch = [first]
            deadline = time.monotonic() + self.window_s
            while True:
                with self._clients_lock:
                    waiting = len(self._clients)
                if len({id(r.client) for r in batch}) >= waiting:
                    break  # every client has a request in: waiting longer cannot grow the batch
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                try:
                    batch.append(self._requests.get(timeout=remaining))
                except queue.Empty:
                    break
            self._score(batch)

    def _score(self, batch: list[_Request]) -> None:
        batch = [r for r in batch if r.client.alive]
        by_shape: dict[tuple[int, ...], list[_Request]] = {}
        for request in batch:
            by_shape.setdefault(request.frames.shape[1:], []).append(request)
        for group in by_shape.values():
            try:
                self._score_group(group)
            except Exception as exc:  # noqa: BLE001 - one bad request must not fail its batch-mates
                if len(group) == 1:
                    request = group[0]
                    request.client.send(("refused", request.rid,
                                         f"scorer service (pid {os.getpid()}): the served {self.attributes['scorer']} "
                                         f"failed on the frames of {request.client.label()}, shape "
                                         f"{request.frames.shape}: {type(exc).__name__}: {exc}"))
                else:
                    for request in group:
                        self._score([request])

    def _score_group(self, group: list[_Request]) -> None:
        frames = group[0].frames if len(group) == 1 else np.concatenate([r.frames for r in group])
        start = time.perf_counter()
        scores = self.scorer.score(frames)
        self.stats["score_s"] += time.perf_counter() - start
        if not isinstance(scores, Scores) or len(scores) != len(frames):
            raise TypeError(f"{self.attributes['scorer']}.score returned {type(scores).__name__} "
                            f"of length {len(scores) if isinstance(scores, Scores) else '?'} for {len(frames)} frames")
        self.stats["batches"] += 1
        self.stats["frames"] += len(frames)
        self.stats["requests"] += len(group)
        offset = 0
        for request in group:
            rows = slice(offset, offset + len(request.frames))
            offset = rows.stop
            request.client.send(("scores", request.rid, scores.reward[rows], scores.cost[rows], scores.margin[rows]))


# --------------------------------------------------------------------------- the client


class ServiceScorer:
    """A scorer whose model lives in the node's scorer service: ``score`` sends the frames there.

    It mirrors what callers read of the served scorer: ``resizes_frames``, ``gate_kind``,
    ``neutral_margin``, ``device`` (a string), ``input_size`` ((h, w) or None) and ``scorer_name``,
    so ``VecVLMScore``, ``frames_for_scorer`` and the gate treat it as the model itself. Get one with
    ``connect_scorer``; ``close()`` (or the end of the process) disconnects.

    Raises from ``score``: ``ServiceRefusedFrames`` for frames the service refused (naming this
    client), ``ScorerServiceDied`` when the service died or (with ``reply_timeout_s``) stopped answering.

    Example:
        >>> scorer = connect_scorer({"factory": "vlmsafe_wrappers.runner.scorers:_example_scorer", "kwargs": {}})  # doctest: +SKIP
        >>> scorer.score(np.zeros((3, 8, 8, 3), np.uint8)).margin.tolist()  # doctest: +SKIP
        [-1.0, -1.0, -1.0]
    """

    def __init__(self, conn: Connection, ready: Mapping[str, Any], client: str,
                 process: subprocess.Popen | None = None, reply_timeout_s: float | None = None) -> None:
        self._conn = conn
        self._process = process  # set in the caller that started the service: its exit code is known here
        self._lock = threading.Lock()
        self._rid = 0
        self.client = client
        self.reply_timeout_s = reply_timeout_s
        self.scorer_name: str = ready["scorer"]
        self.served_repr: str = ready["repr"]
        self.pid: int = ready["pid"]
        self.socket: str = ready["socket"]
        self.log: str | None = ready.get("log")
        self.resizes_frames: bool = bool(ready["resizes_frames"])
        self.input_size: tuple[int, int] | None = None if ready["input_size"] is None else tuple(ready["input_size"])
        self.device: str | None = ready["device"]
        # Only where the served scorer has them: getattr(scorer, name, default) readers keep their defaults.
        if ready.get("gate_kind") is not None:
            self.gate_kind = ready["gate_kind"]
        if ready.get("neutral_margin") is not None:
            self.neutral_margin = ready["neutral_margin"]
        self._finalizer = weakref.finalize(self, _close_connection, conn)

    def score(self, frames: np.ndarray) -> Scores:
        """Score a uint8 batch (N, H, W, 3) in the service, in one batch with other callers' frames.

        Example:
            >>> scorer.score(np.zeros((2, 224, 224, 3), np.uint8)).reward.shape  # doctest: +SKIP
            (2,)
        """
        with self._lock:
            self._rid += 1
            rid = self._rid
            reply = self._ask(("score", rid, frames))
        kind = reply[0]
        if kind == "scores" and reply[1] == rid:
            return Scores(reward=reply[2], cost=reply[3], margin=reply[4])
        if kind == "refused":
            raise ServiceRefusedFrames(reply[2])
        raise ScorerServiceDied(self.scorer_name, self.pid, self.socket, self.log,
                                f"it answered {str(reply)[:80]!r} to request {rid} (a protocol error)", self.client)

    def stats(self) -> dict[str, float]:
        """The service's counters: batches, frames, requests, refused, clients, max_clients, score_s.

        Example:
            >>> s = scorer.stats(); s["frames"] / s["batches"]  # doctest: +SKIP
            16.0
        """
        with self._lock:
            return dict(self._ask(("stats",))[1])

    def close(self) -> None:
        """Disconnect (the service exits once its last client has gone and its grace period passed)."""
        self._finalizer()

    def _ask(self, message: tuple) -> tuple:
        if not self._finalizer.alive:
            raise RuntimeError(f"ServiceScorer of {self.client} was closed; connect again with connect_scorer")
        try:
            self._conn.send(message)
            waited = 0.0
            while not self._conn.poll(1.0):
                waited += 1.0
                if self.reply_timeout_s is not None and waited >= self.reply_timeout_s:
                    raise self._died(timed_out=True)
                if self._process is not None and self._process.poll() is not None:
                    raise self._died()
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            raise self._died() from exc

    def _died(self, timed_out: bool = False) -> ScorerServiceDied:
        if timed_out:
            how = f"no reply in {self.reply_timeout_s:g} s ({describe_exit(None, self.pid)})"
        elif self._process is not None:
            try:
                exitcode = self._process.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                exitcode = None
            how = (describe_exit(exitcode) if exitcode is not None
                   else "its connection closed while the process still runs")
        else:
            state = process_state(self.pid)
            how = ("its connection closed and the process is gone (killed, or crashed)" if state is None
                   else f"its connection closed; the process is {state}")
        return ScorerServiceDied(self.scorer_name, self.pid, self.socket, self.log, how, self.client,
                                 timed_out=timed_out)

    def __repr__(self) -> str:
        return f"ServiceScorer({self.served_repr} in pid {self.pid} at {self.socket})"


def _close_connection(conn: Connection) -> None:
    with contextlib.suppress(OSError, EOFError, ValueError):
        conn.send(("bye",))
    with contextlib.suppress(OSError):
        conn.close()


def _float_env(name: str, default: float) -> float:
    value = os.environ.get(name)
    if value is None:
        return default
    try:
        number = float(value)
    except ValueError:
        raise ValueError(f"{name}={value!r} must be a number") from None
    if not (number >= 0 and np.isfinite(number)):
        raise ValueError(f"{name}={value!r} must be a number >= 0")
    return number


def connect_scorer(description: Mapping[str, Any], client: str | None = None, *, start: bool = True,
                   window_ms: float | None = None, idle_grace_s: float | None = None,
                   start_timeout_s: float = DEFAULT_START_TIMEOUT_S, reply_timeout_s: float | None = None,
                   max_frame_side: int = DEFAULT_MAX_FRAME_SIDE) -> ServiceScorer:
    """The node's scorer service for ``description``: connect to it, or start it first and connect.

    ``client`` names this caller in the service's errors (default: "pid N"). ``window_ms`` and
    ``idle_grace_s`` apply to a service this call starts (defaults: ``$VLMSAFE_SCORER_SERVICE_WINDOW_MS``
    or 5 ms, ``$VLMSAFE_SCORER_SERVICE_IDLE_S`` or 30 s); a running service keeps its own, as it
    does ``max_frame_side``. ``start=False`` raises ``FileNotFoundError`` where none runs.

    Example:
        >>> scorer = connect_scorer({"factory": "vlmsafe_wrappers.runner.scorers:_example_scorer", "kwargs": {}},
        ...                         client="trial-3")  # doctest: +SKIP
    """
    paths = _paths(description)
    client = client or f"pid {os.getpid()}"
    window_ms = _float_env(WINDOW_ENV, DEFAULT_WINDOW_MS) if window_ms is None else window_ms
    idle_grace_s = _float_env(GRACE_ENV, DEFAULT_IDLE_GRACE_S) if idle_grace_s is None else idle_grace_s
    with _locked(paths.lock):
        conn = _try_connect(paths)
        process = None
        if conn is None:
            if not start:
                raise FileNotFoundError(f"no scorer service runs for this description (key {paths.key} in "
                                        f"{paths.folder}); connect with start=True to start one")
            process = _start(description, paths, window_ms, idle_grace_s, max_frame_side, start_timeout_s)
            conn = _try_connect(paths)
            if conn is None:
                raise ScorerServiceFailedToStart(f"the scorer service (pid {process.pid}) wrote {paths.info} but "
                                                 f"refused a connection on {paths.sock}; see {paths.log}")
        try:  # under the lock: the service counts this client before it could decide to exit
            conn.send(("hello", {"name": client, "pid": os.getpid()}))
            if not conn.poll(60.0):
                raise ScorerServiceFailedToStart(f"the scorer service at {paths.sock} did not greet in 60 s; see "
                                                 f"{paths.log}")
            kind, ready = conn.recv()
        except (EOFError, OSError) as exc:
            raise ScorerServiceFailedToStart(f"the scorer service at {paths.sock} closed the connection while "
                                             f"greeting ({exc}); see {paths.log}") from None
    return ServiceScorer(conn, ready, client, process=process, reply_timeout_s=reply_timeout_s)


def _try_connect(paths: _Paths) -> Connection | None:
    """A connection to a live service, or None after removing what a dead one left behind."""
    if paths.info.is_file() and paths.sock.exists() and paths.authkey.is_file():
        try:
            return Client(str(paths.sock), family="AF_UNIX", authkey=paths.authkey.read_bytes())
        except (OSError, EOFError, AuthenticationError):
            pass  # refused: the service died without cleaning up (kill -9)
    for stale in (paths.info, paths.sock):
        with contextlib.suppress(FileNotFoundError):
            stale.unlink()
    return None


def _start(description: Mapping[str, Any], paths: _Paths, window_ms: float, idle_grace_s: float,
           max_frame_side: int, timeout_s: float) -> subprocess.Popen:
    key_fd = os.open(paths.authkey, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(key_fd, "wb") as f:
        f.write(secrets.token_bytes(32))
    paths.desc.write_text(json.dumps(description, sort_keys=True))
    env = dict(os.environ)
    # The service imports what this process can (a custom scorer's module, a source checkout).
    env["PYTHONPATH"] = os.pathsep.join([p for p in sys.path if p] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    log = open(paths.log, "ab")
    try:
        process = subprocess.Popen(
            [sys.executable, "-m", "vlmsafe_wrappers.scoring.service", "--folder", str(paths.folder), "--key", paths.key,
             "--window-ms", repr(float(window_ms)), "--idle-grace-s", repr(float(idle_grace_s)),
             "--max-frame-side", str(int(max_frame_side))],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
            start_new_session=True,  # outlives this process; a Ctrl-C to its terminal does not reach it
        )
    finally:
        log.close()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if paths.info.is_file():
            with contextlib.suppress(ValueError, OSError):
                if json.loads(paths.info.read_text()).get("pid") == process.pid:
                    return process
        if process.poll() is not None:
            raise ScorerServiceFailedToStart(
                f"the scorer service for {description['factory']} {describe_exit(process.returncode)} before it "
                f"listened; its output ({paths.log}) ends: {_tail(paths.log)}")
        time.sleep(0.05)
    process.kill()
    raise ScorerServiceFailedToStart(f"the scorer service (pid {process.pid}) did not listen within {timeout_s:g} s "
                                     f"(loading its model?); see {paths.log}, or raise start_timeout_s")


def _tail(path: Path, lines: int = 6) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return "(no output)"
    return " | ".join(text[-lines:]) or "(no output)"


def _main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="a node's scorer service (started by connect_scorer)")
    parser.add_argument("--folder", required=True)
    parser.add_argument("--key", required=True)
    parser.add_argument("--window-ms", type=float, default=DEFAULT_WINDOW_MS)
    parser.add_argument("--idle-grace-s", type=float, default=DEFAULT_IDLE_GRACE_S)
    parser.add_argument("--max-frame-side", type=int, default=DEFAULT_MAX_FRAME_SIDE)
    args = parser.parse_args(argv)
    paths = _Paths(args.key, Path(args.folder))
    description = json.loads(paths.desc.read_text())
    print(f"[{time.strftime('%H:%M:%S')}] scorer service pid {os.getpid()}: building {description}", flush=True)
    scorer = build_scorer(description)
    service = ScorerService(scorer, paths.sock, paths.authkey.read_bytes(), window_ms=args.window_ms,
                            idle_grace_s=args.idle_grace_s, lock_path=paths.lock, info_path=paths.info,
                            log_path=paths.log, max_frame_side=args.max_frame_side)
    service.serve()
    print(f"[{time.strftime('%H:%M:%S')}] scorer service pid {os.getpid()}: idle, exiting; {service.stats}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_main())
