"""Subprocess vector envs whose dead workers stop training at once, by name, and never hang ``close``.

SB3's ``SubprocVecEnv`` waits for a worker's reply with a bare ``remote.recv()``. When the worker
is killed (SIGKILL, the OOM killer, a segfault in a simulator), that call can block forever (the
pipe's other end stays open in another process) or raise a bare ``ConnectionResetError`` /
``EOFError`` that names no worker; ``close()`` then blocks in ``recv`` or ``join`` for good.
(Gymnasium's ``AsyncVectorEnv`` has the same problem: see ``vlmsafe_wrappers.worker_faults``.)

Here every wait is a ``multiprocessing.connection.wait`` on the worker's pipe *and* its process
sentinel, so a death is seen the moment it happens and raised as ``WorkerDiedError`` (worker
index, env id, pid, exit code or signal); ``close()`` drains what it can within a timeout, then
terminates and finally kills what is left, and never raises.

Example:
    >>> import gymnasium as gym
    >>> venv = SafeSubprocVecEnv([lambda: gym.make("CartPole-v1")] * 2)  # doctest: +SKIP
    >>> venv.reset().shape  # doctest: +SKIP
    (2, 4)
    >>> venv.close()  # doctest: +SKIP
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import wait as wait_for
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.common.vec_env.base_vec_env import CloudpickleWrapper, VecEnvIndices, VecEnvObs, VecEnvStepReturn
from stable_baselines3.common.vec_env.subproc_vec_env import SubprocVecEnv, _stack_obs, _worker

from vlmsafe_wrappers.worker_faults import (
    DEFAULT_CLOSE_TIMEOUT_S,
    PIPE_ERRORS,
    EnvHungError,
    StepWatchdog,
    WorkerDiedError,
    describe_factory,
    reap_process,
    wait_until_readable,
)

__all__ = ["SafeSubprocVecEnv", "WatchedDummyVecEnv", "WorkerDiedError", "EnvHungError"]


class SafeSubprocVecEnv(SubprocVecEnv):
    """``SubprocVecEnv`` that raises ``WorkerDiedError`` the moment a worker dies and closes without hanging.

    Same constructor as SB3's, plus:

    Args:
        env_fns: env factories, one per worker.
        start_method: as SB3's (default forkserver where available).
        env_ids: names for the error messages; default each factory's ``env_id`` attribute, else
            the worker env's ``spec.id``.
        timeout: seconds a worker may take to answer one command before it counts as hung
            (``WorkerDiedError`` with exitcode None); None (default) waits as long as the worker lives.
        start_timeout: the same for building the envs in the constructor (imports, simulators,
            assets take longer than a step); None (default) waits as long as the workers live.
        close_timeout: seconds ``close()`` gives the live workers before terminating them.

    A worker found dead when a command is sent (it died while it had nothing to do, e.g. while
    the main process trained the policy) is reported as such: ``WorkerDiedError.idle_after``
    names the last command it answered, ``during`` the one that found it dead.

    Example:
        >>> import gymnasium as gym
        >>> venv = SafeSubprocVecEnv([lambda: gym.make("CartPole-v1")] * 2, env_ids=["CartPole-v1"] * 2)  # doctest: +SKIP
        >>> venv.env_ids  # doctest: +SKIP
        ['CartPole-v1', 'CartPole-v1']
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]], start_method: str | None = None,
                 env_ids: Sequence[str] | None = None, timeout: float | None = None,
                 close_timeout: float = DEFAULT_CLOSE_TIMEOUT_S, start_timeout: float | None = None) -> None:
        for name, value in (("timeout", timeout), ("start_timeout", start_timeout)):
            if value is not None and not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite number of seconds > 0, or None to wait for live workers, "
                                 f"got {value!r}")
        if not (np.isfinite(close_timeout) and close_timeout >= 0):
            raise ValueError(f"close_timeout must be a finite number of seconds >= 0, got {close_timeout!r}")
        if env_ids is not None and len(env_ids) != len(env_fns):
            raise ValueError(f"env_ids has {len(env_ids)} names for {len(env_fns)} env factories")
        self.timeout, self.close_timeout, self.start_timeout = timeout, float(close_timeout), start_timeout
        self._starting = True  # building the envs (imports, simulators) may take longer than one command
        self.env_ids: list[str | None] = list(env_ids) if env_ids is not None else [describe_factory(f) for f in env_fns]
        self.waiting = False
        self.closed = False
        if start_method is None:
            start_method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
        ctx = mp.get_context(start_method)
        self.remotes, self.work_remotes = zip(*[ctx.Pipe() for _ in env_fns], strict=True)
        self.processes = []
        self._pending = [False] * len(env_fns)  # a command was sent whose reply is not read yet
        self._answered: list[str | None] = [None] * len(env_fns)  # the last command each worker answered
        self._dead: set[int] = set()
        try:
            for work_remote, remote, env_fn in zip(self.work_remotes, self.remotes, env_fns, strict=True):
                process = ctx.Process(target=_worker, args=(work_remote, remote, CloudpickleWrapper(env_fn)), daemon=True)
                process.start()
                self.processes.append(process)
                work_remote.close()
            self._send(0, "get_spaces", None)
            observation_space, action_space = self._recv(0, "get_spaces (building the env)")
            # Every worker answers once here, so that each has built its env under start_timeout before the
            # per-command timeout applies (SB3 asks worker 0 only).
            # (With names given, a bool comes back rather than the spec, which need not pickle.)
            cmd = "get_attr" if env_ids is None else "has_attr"
            label = f"{cmd}('spec') (building the env)"
            for i in range(len(env_fns)):
                self._send(i, cmd, "spec", label)
            for i in range(len(env_fns)):
                spec = self._recv(i, label)
                if env_ids is None and getattr(spec, "id", None):
                    self.env_ids[i] = spec.id
        except BaseException:
            self.close()
            raise
        self._starting = False
        super(SubprocVecEnv, self).__init__(len(env_fns), observation_space, action_space)

    # ------------------------------------------------------------------ the two primitives
    def _died(self, index: int, during: str, idle: bool = False) -> WorkerDiedError:
        process = self.processes[index]
        process.join(1.0)  # the sentinel fires a moment before the exit status can be read
        exitcode = process.exitcode
        self._dead.add(index)
        self._pending[index] = False
        idle_after = (self._answered[index] or "nothing yet") if idle else None
        return WorkerDiedError(index, self.env_ids[index], process.pid, exitcode, during, idle_after=idle_after)

    def _send(self, index: int, cmd: str, data: Any, label: str | None = None) -> None:
        label = label or cmd
        if index in self._dead:
            raise self._died(index, label)
        # A worker that died while it had nothing to do (the main process was training the policy or writing a
        # checkpoint) would otherwise be reported as dying during whatever command comes next.
        if not self._pending[index] and not self.processes[index].is_alive():
            raise self._died(index, label, idle=True)
        try:
            self.remotes[index].send((cmd, data))
        except PIPE_ERRORS as error:
            raise self._died(index, label, idle=not self._pending[index]) from error
        self._pending[index] = True

    def _await(self, indices: Sequence[int], during: str) -> None:
        """Wait until every listed worker has a reply to read; a death or a timeout raises at once."""
        indices = list(indices)
        timeout = self.start_timeout if self._starting else self.timeout
        outcome = wait_until_readable([self.remotes[i] for i in indices], [self.processes[i] for i in indices], timeout)
        if outcome is None:
            return
        kind, j = outcome
        if kind == "died":
            raise self._died(indices[j], during)
        index = indices[j]
        self._dead.add(index)
        raise WorkerDiedError(index, self.env_ids[index], self.processes[index].pid, None,
                              f"{during} (no answer within timeout={timeout} s)")

    def _recv(self, index: int, during: str = "a reply") -> Any:
        self._await([index], during)
        try:
            reply = self.remotes[index].recv()
        except PIPE_ERRORS as error:
            raise self._died(index, during) from error
        self._pending[index] = False
        self._answered[index] = during
        return reply

    def _call_all(self, indices: Sequence[int], cmd: str, data: Any, label: str | None = None) -> list[Any]:
        indices = list(indices)
        label = label or cmd
        for i in indices:
            self._send(i, cmd, data, label)
        self._await(indices, label)
        return [self._recv(i, label) for i in indices]

    # ------------------------------------------------------------------ SubprocVecEnv API
    def step_async(self, actions: np.ndarray) -> None:
        for i, action in enumerate(actions):
            self._send(i, "step", action)
        self.waiting = True

    def step_wait(self) -> VecEnvStepReturn:
        self._await(range(self.num_envs), "step")
        results = [self._recv(i, "step") for i in range(self.num_envs)]
        self.waiting = False
        obs, rews, dones, infos, self.reset_infos = zip(*results, strict=True)  # type: ignore[assignment]
        return _stack_obs(obs, self.observation_space), np.stack(rews), np.stack(dones), infos  # type: ignore[return-value]

    def reset(self) -> VecEnvObs:
        for i in range(self.num_envs):
            self._send(i, "reset", (self._seeds[i], self._options[i]))
        self._await(range(self.num_envs), "reset")
        results = [self._recv(i, "reset") for i in range(self.num_envs)]
        obs, self.reset_infos = zip(*results, strict=True)  # type: ignore[assignment]
        self._reset_seeds()
        self._reset_options()
        return _stack_obs(obs, self.observation_space)

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return super().get_images()
        return self._call_all(range(self.num_envs), "render", None)

    def has_attr(self, attr_name: str) -> bool:
        return all(self._call_all(range(self.num_envs), "has_attr", attr_name, f"has_attr({attr_name!r})"))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return self._call_all(self._get_indices(indices), "get_attr", attr_name, f"get_attr({attr_name!r})")

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._call_all(self._get_indices(indices), "set_attr", (attr_name, value), f"set_attr({attr_name!r})")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        # The method's name in the label: every env_method call looks alike otherwise.
        return self._call_all(self._get_indices(indices), "env_method", (method_name, method_args, method_kwargs),
                              f"env_method({method_name!r})")

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return self._call_all(self._get_indices(indices), "is_wrapped", wrapper_class)

    @property
    def dead_workers(self) -> list[int]:
        """Indices of the workers seen dead (or hung past ``timeout``) so far, sorted."""
        return sorted(self._dead)

    def close(self) -> None:
        """Close every worker within about ``close_timeout`` + 2 s, skipping dead ones; never raises."""
        if self.closed:
            return
        self.closed = True
        deadline = time.monotonic() + self.close_timeout
        alive = [i for i, p in enumerate(self.processes) if i not in self._dead and p.is_alive()]
        for i in alive:
            # Drain replies still owed (a large one blocks the worker in send until it is read).
            try:
                remote = self.remotes[i]
                while self._pending[i] and wait_for([remote, self.processes[i].sentinel],
                                                    timeout=max(0.0, deadline - time.monotonic())):
                    if not remote.poll(0):
                        break
                    remote.recv()
                    self._pending[i] = False
                remote.send(("close", None))
            except Exception:  # noqa: BLE001 - a worker that cannot be told to close is terminated below
                pass
        for i in self._dead:
            # A worker that timed out will not answer a close either (SIGSTOPped, stuck): no grace period for it.
            if self.processes[i].is_alive():
                self.processes[i].kill()
        for process in self.processes:
            reap_process(process, max(0.0, deadline - time.monotonic()))
        for remote in self.remotes:
            try:
                remote.close()
            except Exception:  # noqa: BLE001
                pass


class _WatchedCalls:
    """What ``DummyVecEnv.step_wait`` / ``reset`` call of one sub-env (``step``, ``reset``), each under the watchdog."""

    __slots__ = ("env", "index", "owner", "steps", "episode_step", "reset_once")

    def __init__(self, env: gym.Env, index: int, owner: "WatchedDummyVecEnv") -> None:
        self.env, self.index, self.owner = env, index, owner
        self.steps, self.episode_step, self.reset_once = 0, 0, False

    def step(self, action: Any):
        owner = self.owner
        with owner.watchdog.watching(self.index, owner.env_ids[self.index], "step", self.steps, self.episode_step):
            result = self.env.step(action)
        self.steps += 1
        self.episode_step += 1
        return result

    def reset(self, **kwargs: Any):
        owner = self.owner
        with owner.watchdog.watching(self.index, owner.env_ids[self.index], "reset", self.steps,
                                     first=not self.reset_once):
            result = self.env.reset(**kwargs)
        self.reset_once = True
        self.episode_step = 0
        return result


class WatchedDummyVecEnv(DummyVecEnv):
    """SB3's ``DummyVecEnv`` whose envs' ``step`` and ``reset`` may each take at most ``timeout`` seconds.

    The envs run in this process, as in ``DummyVecEnv``; a call that hangs past ``timeout`` raises
    ``EnvHungError`` naming the env, whether it was a step or a reset, and which step
    (``vlmsafe_wrappers.worker_faults.StepWatchdog``: a thread that interrupts the main thread).
    ``SafeSubprocVecEnv`` does the same for envs in subprocesses, with the same ``timeout``.

    Args:
        env_fns: env factories, as ``DummyVecEnv``'s.
        env_ids: names for the error message; default each factory's ``env_id`` attribute.
        timeout: seconds one ``step`` or ``reset`` may take; None: no watchdog (plain ``DummyVecEnv``).
        start_timeout: the same for each env's first reset (a simulator loads its assets then);
            default ``timeout``.

    Example:
        >>> import gymnasium as gym
        >>> venv = WatchedDummyVecEnv([lambda: gym.make("CartPole-v1")], env_ids=["CartPole-v1"], timeout=60.0)
        >>> venv.reset().shape
        (1, 4)
        >>> venv.close()
    """

    def __init__(self, env_fns: list[Callable[[], gym.Env]], env_ids: Sequence[str | None] | None = None,
                 timeout: float | None = None, start_timeout: float | None = None) -> None:
        if env_ids is not None and len(env_ids) != len(env_fns):
            raise ValueError(f"env_ids has {len(env_ids)} names for {len(env_fns)} env factories")
        names = list(env_ids) if env_ids is not None else [describe_factory(f) for f in env_fns]
        super().__init__(env_fns)
        self.env_ids = [name or getattr(getattr(env, "spec", None), "id", None) for name, env in zip(names, self.envs)]
        self.timeout = timeout
        self.watchdog = None if timeout is None else StepWatchdog(timeout, first_timeout=start_timeout)
        self._watched = [_WatchedCalls(env, i, self) for i, env in enumerate(self.envs)]

    def _with_watched_envs(self, call: Callable[[], Any]) -> Any:
        if self.watchdog is None:
            return call()
        envs = self.envs
        self.envs = self._watched  # only step and reset are called on them, each watched
        try:
            return call()
        finally:
            self.envs = envs

    def step_wait(self) -> VecEnvStepReturn:
        return self._with_watched_envs(super().step_wait)

    def reset(self) -> VecEnvObs:
        return self._with_watched_envs(super().reset)

    def close(self) -> None:
        if self.watchdog is not None:
            self.watchdog.close()
        super().close()
