"""Worker faults of subprocess vector envs: a clear error naming the dead worker, closing that never hangs.

SB3's ``SubprocVecEnv`` and Gymnasium's ``AsyncVectorEnv`` wait for a worker's reply with a bare
``recv()``. When the worker is killed (SIGKILL, the OOM killer, a segfault in a simulator), that
call can block forever (the pipe's other end stays open in another process) or raise a bare
``EOFError`` / ``ConnectionResetError`` that names no worker, and ``close()`` then blocks for good.

This module has no SB3 dependency (``vlmsafe_wrappers.sb3.safe_vec_env`` builds the SB3 side on
it): ``WorkerDiedError``, and for Gymnasium's ``AsyncVectorEnv`` a step that watches each
worker's process sentinel (``step_async_vector_env``) and a close that skips dead workers and
terminates, then kills, what lingers (``close_async_vector_env``).

Example:
    >>> import gymnasium as gym, numpy as np
    >>> venv = gym.vector.AsyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)  # doctest: +SKIP
    >>> _ = venv.reset(seed=0); obs = step_async_vector_env(venv, np.array([0, 1]))[0]  # doctest: +SKIP
    >>> close_async_vector_env(venv)  # doctest: +SKIP
"""

from __future__ import annotations

import functools
import signal
import time
import warnings
from multiprocessing.connection import wait as wait_for
from typing import Any

import gymnasium as gym

from vlmsafe_wrappers.validation import UserFacingError

#: seconds ``close()`` gives the workers to answer and exit before terminating them
DEFAULT_CLOSE_TIMEOUT_S = 5.0

PIPE_ERRORS = (EOFError, ConnectionError, BrokenPipeError, OSError)


#: ``/proc/PID/stat`` process states, in words.
_PROC_STATES = {
    "R": "running (busy computing: a slow or endless step)",
    "S": "sleeping (waiting for something: a lock, a socket, a child process)",
    "D": "in uninterruptible disk sleep (blocked on I/O: a full or hung disk, a network filesystem)",
    "T": "stopped by a signal (SIGSTOP or SIGTSTP: `kill -CONT PID` resumes it)",
    "t": "stopped by a debugger",
    "Z": "a zombie (it exited; its parent has not reaped it)",
    "X": "dead",
}


def process_state(pid: int | None) -> str | None:
    """What a live process is doing, from ``/proc/PID/stat`` (None where that cannot be read).

    Example:
        >>> import os
        >>> process_state(os.getpid()).startswith("running")
        True
    """
    if pid is None:
        return None
    try:
        with open(f"/proc/{int(pid)}/stat", "rb") as f:
            stat = f.read().decode("ascii", "replace")
    except OSError:
        return None
    # The command name (2nd field) may hold spaces and parentheses: the state follows the last ")".
    fields = stat[stat.rfind(")") + 1:].split()
    if not fields:
        return None
    return _PROC_STATES.get(fields[0], f"in state {fields[0]!r}")


def describe_exit(exitcode: int | None, pid: int | None = None) -> str:
    """Words for a ``multiprocessing.Process.exitcode`` (and, for a live process, what ``pid`` is doing).

    Example:
        >>> describe_exit(-9), describe_exit(1)
        ('killed by signal SIGKILL (exit code -9)', 'exited with code 1 (an uncaught exception in the worker: its traceback is in stderr above)')
    """
    if exitcode is None:
        state = process_state(pid)
        if state is None:
            return "stopped answering (the process is still running)"
        return f"stopped answering (the process is still running; it is {state})"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"killed by signal {name} (exit code {exitcode})"
    if exitcode == 0:
        return "exited with code 0 (it stopped without being asked to close)"
    return f"exited with code {exitcode} (an uncaught exception in the worker: its traceback is in stderr above)"


class WorkerDiedError(UserFacingError, RuntimeError):
    """A vector env's worker process died (or stopped answering): training cannot go on without it.

    Attributes:
        index: the worker's (sub-env's) index.
        env_id: the Gymnasium id of its env, or a description of its factory.
        pid: the worker's process id.
        exitcode: ``Process.exitcode`` (negative: killed by that signal), None if still running.
        during: the command the worker was running when it died or hung ("step", "reset",
            "env_method('get_schedule_state')", ...); with ``idle_after``, the command the main
            process was sending when it found the worker already dead.
        idle_after: set when the worker died while it had no command to run (the main process was
            training the policy or writing a checkpoint): the last command it had answered.

    Example:
        >>> e = WorkerDiedError(1, "CartPole-v1", 4242, -9, "step")
        >>> str(e).split(":")[0]
        "vector env worker 1 (env 'CartPole-v1', pid 4242) died during 'step'"
        >>> idle = WorkerDiedError(1, "CartPole-v1", 4242, -9, "reset", idle_after="step")
        >>> "died between commands, after answering 'step' (found dead when sending it 'reset')" in str(idle)
        True
    """

    def __init__(self, index: int, env_id: str | None, pid: int | None, exitcode: int | None, during: str,
                 idle_after: str | None = None) -> None:
        self.index, self.env_id, self.pid, self.exitcode, self.during = index, env_id, pid, exitcode, during
        self.idle_after = idle_after
        if exitcode is None:
            what = f"timed out during {during!r}"
        elif idle_after is not None:
            what = f"died between commands, after answering {idle_after!r} (found dead when sending it {during!r})"
        else:
            what = f"died during {during!r}"
        super().__init__(
            f"vector env worker {index} (env {env_id!r}, pid {pid}) {what}: {describe_exit(exitcode, pid)}. "
            f"Training cannot continue without it; close the vector env (close() skips dead workers) and restart "
            f"the run, or resume it from its last complete checkpoint."
        )

    def __reduce__(self):  # picklable with its fields (Ray carries a trial's exception to the driver)
        # The message as written here: the worker's state is read where it died, not where it is unpickled.
        return (type(self), (self.index, self.env_id, self.pid, self.exitcode, self.during, self.idle_after),
                {"args": self.args})


def describe_factory(env_fn: Any) -> str | None:
    """A name for an env factory: its ``env_id`` attribute, a ``gym.make`` partial's id, or its qualified name.

    Example:
        >>> import functools, gymnasium as gym
        >>> describe_factory(functools.partial(gym.make, "CartPole-v1"))
        'CartPole-v1'
    """
    if type(env_fn).__name__ == "CloudpickleWrapper":  # SB3's, without importing SB3
        env_fn = env_fn.var
    for attr in ("env_id", "id"):
        value = getattr(env_fn, attr, None)
        if isinstance(value, str):
            return value
    if isinstance(env_fn, functools.partial) and env_fn.args and isinstance(env_fn.args[0], (str, gym.envs.registration.EnvSpec)):
        first = env_fn.args[0]
        return first if isinstance(first, str) else first.id
    name = getattr(env_fn, "__qualname__", None) or type(env_fn).__qualname__
    return f"<factory {name}>"


def reap_process(process: Any, grace_s: float) -> None:
    """Join, then terminate, then kill: a process that is gone after at most ~grace_s + 2 s.

    Example:
        >>> import multiprocessing as mp, time
        >>> p = mp.get_context("fork").Process(target=time.sleep, args=(60,)); p.start()
        >>> reap_process(p, grace_s=0.1); p.is_alive()
        False
    """
    try:
        process.join(grace_s)
        if process.is_alive():
            process.terminate()
            process.join(1.0)
        if process.is_alive():
            process.kill()
            process.join(1.0)
    except Exception:  # noqa: BLE001 - close must not raise; the process is daemonic anyway
        pass


# ---------------------------------------------------------------------- Gymnasium's AsyncVectorEnv
def wait_until_readable(pipes: list[Any], processes: list[Any], timeout: float | None) -> tuple[str, int] | None:
    """Block until every pipe has something to read; stop early when a worker ends or time runs out.

    Waits on all pipes and all process sentinels at once, so a worker that dies while another is
    still busy is seen the moment it dies. Returns None when every pipe is readable (a reply, or
    EOF, which ``recv`` then raises), ``("died", i)`` when process i ended with nothing to read,
    ``("timeout", i)`` for the first pipe still silent after ``timeout`` seconds (None: no limit).

    Example:
        >>> import multiprocessing as mp
        >>> a, b = mp.Pipe(); b.send("hi")
        >>> class Running:  # a live worker: its sentinel stays silent while the other end is open
        ...     ends = mp.Pipe(); sentinel = ends[0]
        ...     def is_alive(self): return True
        >>> wait_until_readable([a], [Running()], timeout=1.0) is None
        True
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    waiting = list(range(len(pipes)))
    while waiting:
        left = None if deadline is None else max(0.0, deadline - time.monotonic())
        ready = set(wait_for([pipes[i] for i in waiting] + [processes[i].sentinel for i in waiting], timeout=left))
        if not ready:
            return ("timeout", waiting[0])
        for i in list(waiting):
            # A killed worker's pipe turns readable too (EOF), often in the same wake-up as its
            # sentinel: check the process first, or the death would only surface once every other
            # worker has answered. A worker that ends mid-command is dead whatever it sent last.
            if processes[i].sentinel in ready or (pipes[i] in ready and not processes[i].is_alive()):
                return ("died", i)
            if pipes[i] in ready:
                waiting.remove(i)
    return None


def async_worker_error(env: gym.vector.AsyncVectorEnv, during: str, index: int | None = None) -> WorkerDiedError | None:
    """A ``WorkerDiedError`` for a dead worker of a Gymnasium ``AsyncVectorEnv``, or None if all live.

    ``index``: the worker known to have ended (its sentinel fired); it is waited for briefly so
    that its exit code is known. Otherwise the first worker found dead is reported.

    Example:
        >>> async_worker_error(gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")]), "step") is None
        True
    """
    processes = getattr(env, "processes", None)
    if not processes:
        return None
    if index is not None:
        processes[index].join(1.0)  # the sentinel fires a moment before the exit status can be read
    found = index if index is not None else next((i for i, p in enumerate(processes) if not p.is_alive()), None)
    if found is None:
        return None
    process = processes[found]
    process.join(0.5)
    fns = getattr(env, "env_fns", None)
    name = getattr(getattr(env, "spec", None), "id", None) or (describe_factory(fns[found]) if fns else None)
    return WorkerDiedError(found, name, process.pid, process.exitcode, during)


def _raise_named(env: gym.vector.AsyncVectorEnv, error: BaseException) -> None:
    """Re-raise a pipe error as the ``WorkerDiedError`` of the dead worker behind it (the error itself if none died)."""
    named = async_worker_error(env, "step")
    if named is None:
        raise error
    raise named from error


def close_async_vector_env(env: gym.vector.VectorEnv, timeout: float = DEFAULT_CLOSE_TIMEOUT_S) -> None:
    """Close a Gymnasium vector env (or wrapper stack) without hanging on dead workers; never raises for async.

    A plain ``AsyncVectorEnv.close()`` waits forever for a dead worker's pending step. Where every
    worker lives and nothing is pending, this is its ordinary ``close(timeout=...)``; otherwise the
    workers are terminated (Gymnasium's ``terminate=True``), then killed if they linger. The
    wrappers around it are closed afterwards (their ``close`` stops at the closed env); other
    vector envs are closed with their own ``close()``.

    Example:
        >>> venv = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")])
        >>> close_async_vector_env(venv); venv.closed
        True
    """
    base = getattr(env, "unwrapped", env)
    if isinstance(base, gym.vector.AsyncVectorEnv) and not getattr(base, "closed", True):
        processes = list(getattr(base, "processes", []))
        healthy = all(p.is_alive() for p in processes) and all(p is not None for p in base.parent_pipes)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "close while waiting for a pending call": expected here
                if healthy:
                    base.close(timeout=timeout)
                else:
                    for process in processes:
                        if process.is_alive():
                            process.terminate()
                    base.closed = True
                    for pipe in base.parent_pipes:
                        if pipe is not None:
                            pipe.close()
        except Exception:  # noqa: BLE001 - closing must not raise or hang; the workers are reaped below
            base.closed = True
        for process in processes:
            reap_process(process, timeout)
        if env is base:
            return
        try:
            env.close()
        except Exception as error:  # noqa: BLE001
            warnings.warn(f"closing the wrappers around the AsyncVectorEnv raised {error!r}; the workers are closed")
        return
    env.close()


def step_async_vector_env(env: gym.vector.AsyncVectorEnv, actions: Any, timeout: float | None = None):
    """``env.step(actions)`` for a Gymnasium ``AsyncVectorEnv`` that raises ``WorkerDiedError`` on a dead worker.

    The wait polls each worker's pipe together with its process sentinel, so a worker killed
    mid-step is seen at once instead of blocking ``recv``.

    Example:
        >>> venv = gym.vector.AsyncVectorEnv([lambda: gym.make("CartPole-v1")] * 2)  # doctest: +SKIP
        >>> _ = venv.reset(seed=0); step_async_vector_env(venv, np.array([0, 1]))[0].shape  # doctest: +SKIP
        (2, 4)
    """
    try:
        env.step_async(actions)
    except PIPE_ERRORS as error:
        _raise_named(env, error)
    for index, pipe in enumerate(env.parent_pipes):
        if pipe is None:  # Gymnasium dropped this worker after an error it raised earlier
            raise async_worker_error(env, "step", index)
    outcome = wait_until_readable(list(env.parent_pipes), list(env.processes), timeout)
    if outcome is not None:
        kind, index = outcome
        if kind == "died":
            raise async_worker_error(env, "step", index)
        raise WorkerDiedError(index, getattr(getattr(env, "spec", None), "id", None), env.processes[index].pid, None,
                              f"step (no answer within timeout={timeout} s)")
    try:
        return env.step_wait()
    except PIPE_ERRORS as error:
        _raise_named(env, error)


def step_vector_env(env: gym.vector.VectorEnv, actions: Any):
    """``env.step(actions)``, with a dead ``AsyncVectorEnv`` worker raised as ``WorkerDiedError``.

    A bare ``AsyncVectorEnv`` is stepped with ``step_async_vector_env`` (the death is seen at
    once); a wrapper stack over one is stepped as usual and a pipe error is renamed after the
    dead worker. Any other vector env is simply stepped.

    Example:
        >>> import numpy as np
        >>> venv = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")]); _ = venv.reset(seed=0)
        >>> step_vector_env(venv, np.array([1]))[0].shape
        (1, 4)
    """
    base = getattr(env, "unwrapped", env)
    if not isinstance(base, gym.vector.AsyncVectorEnv):
        return env.step(actions)
    if env is base:
        return step_async_vector_env(env, actions)
    try:
        return env.step(actions)
    except PIPE_ERRORS as error:
        _raise_named(base, error)


# ---------------------------------------------------------------------- envs stepped in this process
class EnvHungError(UserFacingError, RuntimeError):
    """One ``step`` or ``reset`` of an env run in this process (SB3's ``DummyVecEnv``) took longer than its timeout.

    The in-process counterpart of ``WorkerDiedError``'s timeout: without a watchdog a hung env
    (a simulator that deadlocks, a socket that never answers) hangs the run for ever.

    Attributes:
        index: the sub-env's index; env_id: its Gymnasium id (or a description of its factory).
        during: ``"step"`` or ``"reset"``; timeout: the seconds it was given.
        steps: the env's steps before the one that hung (over all its episodes); episode_step:
            the same within the current episode (None for a reset).

    Example:
        >>> e = EnvHungError(0, "vlmsafe/CarReach-v0", "step", 60.0, steps=1234, episode_step=17)
        >>> str(e).split(";")[0]
        "env 0 ('vlmsafe/CarReach-v0', run in this process) hung: its step 1235 (step 18 of the episode) did not return within worker_timeout = 60 s"
    """

    def __init__(self, index: int, env_id: str | None, during: str, timeout: float, steps: int = 0,
                 episode_step: int | None = None) -> None:
        self.index, self.env_id, self.during, self.timeout = index, env_id, during, timeout
        self.steps, self.episode_step = steps, episode_step
        if during == "step":
            which = f"its step {steps + 1}" + ("" if episode_step is None else f" (step {episode_step + 1} of the episode)")
        else:
            which = f"its {during} (after {steps} steps)"
        super().__init__(
            f"env {index} ({env_id!r}, run in this process) hung: {which} did not return within worker_timeout = "
            f"{timeout:g} s; the run was stopped (resume it from its last checkpoint with --resume). Find what blocks "
            f"in the env (a simulator, a lock, a socket, an input()), or raise --worker-timeout if one {during} "
            f"really takes that long")

    def __reduce__(self):
        return (type(self), (self.index, self.env_id, self.during, self.timeout, self.steps, self.episode_step),
                {"args": self.args})


#: the C function: signal.getsignal wraps its answer in an enum, which costs more than the rest of a watch
_getsignal = getattr(signal, "_signal", signal).getsignal


class StepWatchdog:
    """A thread that stops the main thread when one watched call (an env's step or reset) runs past ``timeout``.

    ``with watchdog.watching(index, env_id, "step", steps, episode_step): env.step(a)`` arms it; a
    call that does not return in time makes the main thread raise ``EnvHungError`` (a real
    signal, ``SIGUSR2``, is sent to it, so a ``time.sleep``, a lock or a blocking read returns at
    once). A call stuck in C code that ignores signals (a deadlocked simulator) cannot be
    interrupted: after ``grace_s`` more seconds the watchdog prints the error on stderr and ends
    the process with exit status 2 (``hard_exit``; else it only prints). Calls made outside the
    main thread cannot be interrupted either and get the same treatment at once.

    One thread serves every call; arming and disarming cost a lock each, not a thread.

    Example:
        >>> dog = StepWatchdog(timeout=5.0)
        >>> with dog.watching(0, "CartPole-v1", "step", steps=0):
        ...     pass
        >>> dog.close()
    """

    SIGNAL = getattr(signal, "SIGUSR2", None)

    def __init__(self, timeout: float, first_timeout: float | None = None, grace_s: float | None = None,
                 hard_exit: bool = True) -> None:
        import math
        import threading

        for name, value in (("timeout", timeout), ("first_timeout", first_timeout), ("grace_s", grace_s)):
            if value is not None and not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number of seconds > 0, got {value!r}")
        self.timeout = float(timeout)
        self.first_timeout = self.timeout if first_timeout is None else float(first_timeout)
        self.grace_s = max(10.0, self.timeout) if grace_s is None else float(grace_s)
        self.hard_exit = hard_exit
        self._cond = threading.Condition()
        self._token = 0
        # (token, deadline, the EnvHungError's arguments or the error, in the main thread)
        self._job: tuple[int, float, Any, bool] | None = None
        self._fired: tuple[int, EnvHungError] | None = None
        self._closed = False
        self._waiting_until = float("inf")  # the deadline the thread sleeps until: an earlier job must wake it
        self._handler = self._on_signal
        self._previous_handler: Any = None
        self._main_ident = threading.main_thread().ident
        self._thread: Any = None

    def _start(self) -> None:
        import threading

        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="vlmsafe-env-watchdog", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        import os
        import sys

        with self._cond:
            while not self._closed:
                if self._job is None:
                    self._waiting_until = float("inf")
                    self._cond.wait()
                    continue
                token, deadline, error, in_main = self._job
                left = deadline - time.monotonic()
                if left > 0:
                    self._waiting_until = deadline
                    self._cond.wait(left)
                    continue
                if not isinstance(error, EnvHungError):
                    error = EnvHungError(*error)
                if in_main and self.SIGNAL is not None and self._fired is None:
                    self._fired = (token, error)
                    signal.pthread_kill(self._main_ident, self.SIGNAL)
                    self._job = (token, time.monotonic() + self.grace_s, error, False)  # then the hard way
                    continue
                # Not interruptible: a call outside the main thread, or one that ignored the signal for grace_s.
                print(f"error: {error} (the {error.during} did not return when interrupted, so the process is "
                      f"stopped)", file=sys.stderr, flush=True)
                self._job = None
                if self.hard_exit:
                    os._exit(2)

    def _on_signal(self, signum: int, frame: Any) -> None:
        fired, job = self._fired, self._job
        if fired is None or job is None or job[0] != fired[0]:
            return  # the call returned before the signal was handled: nothing hangs now
        raise fired[1]

    class _Watch:
        __slots__ = ("dog", "args", "old", "token")

        def __init__(self, dog: "StepWatchdog", args: tuple) -> None:
            self.dog, self.args, self.old, self.token = dog, args, None, None

        def __enter__(self) -> None:
            import threading

            dog = self.dog
            index, env_id, during, steps, episode_step, first = self.args
            in_main = threading.get_ident() == dog._main_ident and dog.SIGNAL is not None
            if in_main and _getsignal(dog.SIGNAL) is not dog._handler:
                # Installed once (close() restores the one before): re-installing it per call would cost more than
                # the watch itself. A signal that comes while no call is watched is ignored.
                previous = signal.signal(dog.SIGNAL, dog._handler)
                if dog._previous_handler is None:
                    dog._previous_handler = previous
            timeout = dog.first_timeout if first else dog.timeout
            if dog._thread is None:
                dog._start()
            deadline = time.monotonic() + timeout
            with dog._cond:
                dog._token += 1
                self.token = dog._token
                dog._fired = None
                dog._job = (self.token, deadline, (index, env_id, during, timeout, steps, episode_step), in_main)
                if deadline < dog._waiting_until:  # else it wakes at an earlier deadline by itself and sees this one
                    dog._cond.notify()

        def __exit__(self, *exc: Any) -> None:
            dog = self.dog
            job = dog._job  # no lock: one assignment, and the token keeps a newer job
            if job is not None and job[0] == self.token:
                dog._job = None

    def watching(self, index: int, env_id: str | None, during: str, steps: int = 0, episode_step: int | None = None,
                 first: bool = False) -> "StepWatchdog._Watch":
        """A context manager that watches one call; ``first`` gives it ``first_timeout`` (an env's first reset)."""
        return StepWatchdog._Watch(self, (index, env_id, during, steps, episode_step, first))

    def close(self) -> None:
        """Stop the thread (calls are no longer watched) and give the signal back its handler from before."""
        import threading

        with self._cond:
            self._closed = True
            self._job = None
            self._cond.notify()
        if (self._previous_handler is not None and threading.get_ident() == self._main_ident
                and signal.getsignal(self.SIGNAL) is self._handler):
            signal.signal(self.SIGNAL, self._previous_handler)
            self._previous_handler = None
