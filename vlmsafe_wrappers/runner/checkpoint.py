"""Complete, atomic training checkpoints, and a resume that continues the run exactly.

A checkpoint is one folder ``RUN/checkpoints/step-000000012345/`` holding:

================== =======================================================================
``model.zip``      the SB3 model with its optimizer state (``model.save``)
``replay.pkl``     the replay buffer (off-policy algorithms only)
``lagrange.json``  ``VLMLagrangeCallback.state_dict()``: the multiplier rule and its counters
``gate.json``      the confidence gate (gated methods)
``config.json``    the run's resolved configuration
``state.json``     the step count, RNG states (Python, numpy, torch, the action space's),
                   every worker's ``SeedSchedule`` position, SB3's episode buffers and
                   counters, the logger's values not yet written, the iteration count
``venv-*.bin``     the state of every VecEnv wrapper with ``state_bytes()`` / ``load_bytes()``
                   (e.g. ``VecRNDCost``'s novelty network)
``progress.csv``,  the run's logs up to the checkpoint's step, so that a resume can check the
``episodes.csv``   run's own logs against them and repair a cut or emptied one
``manifest.json``  written last: every file's size and sha256
================== =======================================================================

Every file is written atomically (``vlmsafe_wrappers.fileio``), and a checkpoint counts only
once its manifest is in place and every file matches it, so a kill at any instant leaves the
previous complete checkpoint loadable; loading takes the newest folder whose manifest verifies.
A folder without its manifest is *incomplete* (``CheckpointIncomplete``: a kill during its
write); one whose manifest is there but a file does not match it is *damaged*
(``CheckpointDamaged``: changed after it was written). The newest ``keep`` complete checkpoints
stay, older ones are pruned once a new one is complete.

On-policy algorithms (PPO, A2C) are checkpointed at a rollout boundary: a light snapshot of the
state is taken at every rollout start (the policy does not change while a rollout is collected),
so a stop request (SIGINT/SIGTERM) ends training at the next step and writes the state of the
rollout start; the partial rollout is dropped as if it never ran. Off-policy algorithms are
checkpointed at the start of the next ``train_freq`` collection.

Environments cannot be saved mid-episode. A resumed run resets every env, and each worker's
``SeedSchedule`` restarts the episode that was in progress from that episode's own seed, then
goes on through the pool where it stopped: no finished episode's seed is replayed. Where every
episode ends exactly at the checkpoint (fixed-length episodes equal to the rollout length),
the resumed run is the uninterrupted run, number for number.

Importing this module imports stable_baselines3 and torch.
"""

from __future__ import annotations

import base64
import hashlib
import io
import json
import os
import random
import re
import shutil
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

from vlmsafe_wrappers.fileio import StateFileError, atomic_write_bytes, fsync_dir, read_json, write_json
from vlmsafe_wrappers.runner.rundir import disk_errors

__all__ = [
    "CHECKPOINT_VERSION",
    "Checkpoint",
    "CheckpointCallback",
    "CheckpointDamaged",
    "CheckpointIncomplete",
    "CheckpointStore",
    "StopSignals",
    "TrainingInterrupted",
    "capture_state",
    "get_rng_state",
    "restore_state",
    "set_rng_state",
]

#: Version of the checkpoint layout; loading refuses any other.
CHECKPOINT_VERSION = 1
MANIFEST = "manifest.json"
_STEP_DIR = re.compile(r"^step-(\d{12})$")
#: Test-only: seconds to sleep after each file of a checkpoint, so a test's kill lands mid-write.
WRITE_DELAY_ENV = "VLMSAFE_TEST_CHECKPOINT_WRITE_DELAY"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _json_bytes(data: Any) -> bytes:
    def default(value: Any) -> Any:
        if hasattr(value, "tolist"):
            return value.tolist()
        raise TypeError(f"{type(value).__name__} is not JSON serializable")

    return json.dumps(data, indent=2, sort_keys=True, allow_nan=False, default=default).encode("utf-8")


# ----------------------------------------------------------------------------- the store


class CheckpointIncomplete(StateFileError):
    """A checkpoint folder without its manifest: the process was stopped while writing it.

    Example:
        >>> issubclass(CheckpointIncomplete, StateFileError)
        True
    """


class CheckpointDamaged(StateFileError):
    """A checkpoint whose manifest is there but does not verify: a file was cut, changed or removed later.

    Example:
        >>> issubclass(CheckpointDamaged, StateFileError)
        True
    """


@dataclass(frozen=True)
class Checkpoint:
    """One complete checkpoint folder (its manifest verified).

    Example:
        >>> store = CheckpointStore("runs/ppo-0/checkpoints")  # doctest: +SKIP
        >>> store.latest().read_json("state.json")["num_timesteps"]  # doctest: +SKIP
        50000
    """

    path: Path
    step: int
    files: dict[str, dict[str, Any]] = field(compare=False)

    def read_bytes(self, name: str) -> bytes:
        if name not in self.files:
            raise StateFileError(f"checkpoint {self.path} has no {name} (it holds {sorted(self.files)})")
        return (self.path / name).read_bytes()

    def read_json(self, name: str) -> Any:
        return json.loads(self.read_bytes(name))

    def has(self, name: str) -> bool:
        return name in self.files


class CheckpointStore:
    """The checkpoint folders of one run: write atomically, find the newest complete one, prune.

    Args:
        folder: where the ``step-*`` folders live (``RUN/checkpoints``).
        keep: how many complete checkpoints to keep (>= 1); older ones are deleted once a newer one
            is complete.

    Example:
        >>> import tempfile
        >>> store = CheckpointStore(tempfile.mkdtemp(), keep=2)
        >>> for step in (100, 200, 300):
        ...     _ = store.write(step, {"state.json": b"{}"})
        >>> [c.step for c in store.complete()]
        [300, 200]
    """

    def __init__(self, folder: str | os.PathLike, keep: int = 2) -> None:
        if isinstance(keep, bool) or not isinstance(keep, int) or keep < 1:
            raise ValueError(f"keep must be an integer >= 1 (complete checkpoints to keep), got {keep!r}")
        self.folder = Path(folder)
        self.keep = keep

    def path_of(self, step: int) -> Path:
        return self.folder / f"step-{int(step):012d}"

    def _manifest(self, path: Path) -> tuple[int, dict[str, dict[str, Any]]]:
        match = _STEP_DIR.match(path.name)
        if not match:
            raise StateFileError(f"{path} is not a checkpoint folder (expected step-<12 digits>)")
        if not (path / MANIFEST).is_file():
            raise CheckpointIncomplete(f"checkpoint {path} has no {MANIFEST}: it was being written when the process "
                                       f"stopped")
        try:
            manifest = read_json(path / MANIFEST, "a checkpoint's manifest")
        except StateFileError as error:  # written atomically: a broken manifest was damaged afterwards
            raise CheckpointDamaged(str(error)) from None
        if not isinstance(manifest, dict) or manifest.get("version") != CHECKPOINT_VERSION:
            raise CheckpointDamaged(f"{path / MANIFEST} is not a version-{CHECKPOINT_VERSION} checkpoint manifest")
        if manifest.get("step") != int(match.group(1)):
            raise CheckpointDamaged(f"{path / MANIFEST} is for step {manifest.get('step')}, the folder for "
                                    f"{match.group(1)}")
        files = manifest.get("files")
        if not isinstance(files, dict) or not files:
            raise CheckpointDamaged(f"{path / MANIFEST} lists no files")
        return manifest["step"], files

    @staticmethod
    def _check_file(path: Path, name: str, expected: dict[str, Any]) -> bytes:
        file = path / name
        if not file.is_file():
            raise CheckpointDamaged(f"checkpoint {path}: {name} is missing (the manifest lists it)")
        size = file.stat().st_size
        if size != expected["size"]:
            raise CheckpointDamaged(f"checkpoint {path}: {name} has {size} bytes, the manifest says {expected['size']} "
                                    f"(the file was {'cut' if size < expected['size'] else 'changed'} after it was "
                                    f"written)")
        data = file.read_bytes()
        if _sha256(data) != expected["sha256"]:
            raise CheckpointDamaged(f"checkpoint {path}: {name} does not match its sha256 in the manifest (its bytes "
                                    f"changed after it was written)")
        return data

    def verify(self, path: Path) -> Checkpoint:
        """The checkpoint in ``path``; ``CheckpointIncomplete`` or ``CheckpointDamaged`` saying what is wrong."""
        step, files = self._manifest(path)
        for name, expected in files.items():
            self._check_file(path, name, expected)
        return Checkpoint(path=path, step=step, files=files)

    def newest_file(self, name: str) -> tuple[Checkpoint, bytes] | None:
        """``name`` (e.g. ``model.zip``) from the newest checkpoint whose manifest lists it and whose copy verifies.

        Only that file is checked against the manifest (a large ``replay.pkl`` is not read); the
        returned ``Checkpoint`` is for naming where the file came from. None if no checkpoint has it.
        """
        for path in self._step_dirs():
            try:
                step, files = self._manifest(path)
                if name not in files:
                    continue
                data = self._check_file(path, name, files[name])
            except StateFileError:
                continue
            return Checkpoint(path=path, step=step, files=files), data
        return None

    def problems(self) -> list[tuple[Path, StateFileError]]:
        """Checkpoint folders that do not verify, newest first, with the error saying why.

        ``CheckpointIncomplete``: a kill during the write; ``CheckpointDamaged``: changed afterwards.
        """
        out = []
        for path in self._step_dirs():
            try:
                self.verify(path)
            except StateFileError as e:
                out.append((path, e))
        return out

    def _step_dirs(self) -> list[Path]:
        if not self.folder.is_dir():
            return []
        dirs = [p for p in self.folder.iterdir() if p.is_dir() and _STEP_DIR.match(p.name)]
        return sorted(dirs, key=lambda p: p.name, reverse=True)

    def complete(self) -> list[Checkpoint]:
        """Every checkpoint whose manifest verifies, newest first."""
        out = []
        for path in self._step_dirs():
            try:
                out.append(self.verify(path))
            except StateFileError:
                continue
        return out

    def incomplete(self) -> list[tuple[Path, str]]:
        """Checkpoint folders that do not verify, with the reason (``problems()`` with the reasons as text)."""
        return [(path, str(error)) for path, error in self.problems()]

    def latest(self) -> Checkpoint | None:
        """The newest complete checkpoint, or None."""
        for path in self._step_dirs():
            try:
                return self.verify(path)
            except StateFileError:
                continue
        return None

    def write(self, step: int, files: dict[str, bytes]) -> Checkpoint:
        """Write ``files`` as the checkpoint of ``step`` (each atomically, the manifest last), then prune.

        A complete checkpoint of the same step is kept as it is (a run's state at a step is one
        state); an incomplete folder of that step (a kill during its write) is replaced.
        """
        if MANIFEST in files:
            raise ValueError(f"{MANIFEST} is written by the store; pass the other files")
        path = self.path_of(step)
        if path.is_dir():
            try:
                return self.verify(path)
            except StateFileError:
                shutil.rmtree(path)
        with disk_errors(path):
            path.mkdir(parents=True)
        fsync_dir(self.folder)
        delay = float(os.environ.get(WRITE_DELAY_ENV, "0") or 0)
        listed = {}
        for name, data in files.items():
            with disk_errors(path / name):
                atomic_write_bytes(path / name, data)
            listed[name] = {"size": len(data), "sha256": _sha256(data)}
            if delay:
                time.sleep(delay)
        with disk_errors(path / MANIFEST):
            write_json(path / MANIFEST, {"version": CHECKPOINT_VERSION, "step": int(step), "files": listed,
                                         "written_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        checkpoint = self.verify(path)
        self.prune(newest=checkpoint)
        return checkpoint

    def prune(self, newest: Checkpoint) -> None:
        """Delete complete checkpoints beyond ``keep`` and incomplete folders (never ``newest``)."""
        kept = 1
        for path in self._step_dirs():
            if path == newest.path:
                continue
            try:
                self.verify(path)
            except StateFileError:
                shutil.rmtree(path, ignore_errors=True)
                continue
            if int(_STEP_DIR.match(path.name).group(1)) < newest.step and kept < self.keep:
                kept += 1
                continue
            shutil.rmtree(path, ignore_errors=True)


# ----------------------------------------------------------------------------- state capture


def get_rng_state() -> dict[str, Any]:
    """The global RNG states SB3 training draws from (Python, numpy, torch, CUDA), as JSON types.

    Example:
        >>> state = get_rng_state(); a = np.random.rand()
        >>> set_rng_state(state); a == np.random.rand()
        True
    """
    np_state = np.random.get_state()
    out: dict[str, Any] = {
        "python": [random.getstate()[0], list(random.getstate()[1]), random.getstate()[2]],
        "numpy": {"kind": np_state[0], "keys": np_state[1].tolist(), "pos": int(np_state[2]),
                  "has_gauss": int(np_state[3]), "cached_gaussian": float(np_state[4])},
        "torch": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode("ascii"),
        "cuda": None,
    }
    if torch.cuda.is_available():
        out["cuda"] = [base64.b64encode(s.numpy().tobytes()).decode("ascii") for s in torch.cuda.get_rng_state_all()]
    return out


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore a ``get_rng_state()``.

    Example:
        >>> state = get_rng_state(); a = random.random()
        >>> set_rng_state(state); a == random.random()
        True
    """
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    np_state = state["numpy"]
    np.random.set_state((np_state["kind"], np.array(np_state["keys"], dtype=np.uint32), np_state["pos"],
                         np_state["has_gauss"], np_state["cached_gaussian"]))
    torch.set_rng_state(torch.from_numpy(np.frombuffer(base64.b64decode(state["torch"]), dtype=np.uint8).copy()))
    if state.get("cuda") and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(
            [torch.from_numpy(np.frombuffer(base64.b64decode(s), dtype=np.uint8).copy()) for s in state["cuda"]]
        )


def _schedule_states(venv: Any) -> list[dict[str, Any]]:
    try:
        return list(venv.env_method("get_schedule_state"))
    except AttributeError:
        raise AttributeError(
            "a checkpoint records where every worker's SeedSchedule is, but the envs have none: wrap each env with "
            "vlmsafe_wrappers.SeedSchedule (build_training does)"
        ) from None


def _stateful_wrappers(venv: Any) -> dict[str, Any]:
    """The VecEnv wrappers that carry state of their own (``state_bytes`` / ``load_bytes``), by file name."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    out, depth = {}, 0
    while venv is not None:
        if callable(getattr(venv, "state_bytes", None)) and callable(getattr(type(venv), "load_bytes", None)):
            out[f"venv-{depth}-{type(venv).__name__}.bin"] = venv
        venv = venv.venv if isinstance(venv, VecEnvWrapper) else None
        depth += 1
    return out


def capture_state(model: BaseAlgorithm, lagrange: Any, iterations: int, elapsed_s: float) -> dict[str, Any]:
    """Everything of a running training that ``model.save`` does not hold (JSON types but ``wrapper_files``).

    ``lagrange`` is the ``VLMLagrangeCallback`` (its ``state_dict()`` is taken), ``iterations``
    the rollouts done, ``elapsed_s`` the training time so far over every segment of the run.
    ``wrapper_files`` holds the bytes of the stateful VecEnv wrappers.
    """
    logger = model.logger
    pending = logger.pending() if hasattr(logger, "pending") else []
    action_rng = model.action_space.np_random.bit_generator.state
    return {
        "version": CHECKPOINT_VERSION,
        "num_timesteps": int(model.num_timesteps),
        "iterations": int(iterations),
        "elapsed_s": float(elapsed_s),
        "rng": get_rng_state(),
        "action_space_rng": action_rng,
        "seed_schedules": _schedule_states(model.get_env()),
        "lagrange": json.loads(_json_bytes(lagrange.state_dict())),
        "sb3": {
            "episode_num": int(model._episode_num),
            "n_updates": int(getattr(model, "_n_updates", 0)),
            "ep_info_buffer": [dict(e) for e in (model.ep_info_buffer or [])],
            "ep_success_buffer": [bool(s) for s in (model.ep_success_buffer or [])],
        },
        "logger_pending": pending,
        "wrapper_files": {name: w.state_bytes() for name, w in _stateful_wrappers(model.get_env()).items()},
    }


#: The run's logs a checkpoint keeps a copy of (their rows up to its step).
LOG_FILES = ("progress.csv", "episodes.csv")


def checkpoint_files(model: BaseAlgorithm, state: dict[str, Any], gate: Any, config: dict[str, Any],
                     logs: dict[str, bytes] | None = None) -> dict[str, bytes]:
    """The files of a checkpoint of ``model`` in the captured ``state``.

    ``logs``: the run's ``progress.csv`` / ``episodes.csv`` up to the state's step (``LOG_FILES``),
    kept so that a resume can check and repair the run's own logs.

    Example:
        >>> state = capture_state(model, callback, iterations=3, elapsed_s=12.0)  # doctest: +SKIP
        >>> files = checkpoint_files(model, state, gate=None, config={"method": "ppolag"})  # doctest: +SKIP
        >>> CheckpointStore("runs/ppolag-0/checkpoints").write(model.num_timesteps, files)  # doctest: +SKIP
    """
    buffer = io.BytesIO()
    model.save(buffer)
    files = {"model.zip": buffer.getvalue()}
    if isinstance(model, OffPolicyAlgorithm) and model.replay_buffer is not None:
        replay = io.BytesIO()
        model.save_replay_buffer(replay)
        files["replay.pkl"] = replay.getvalue()
    files["lagrange.json"] = _json_bytes(state["lagrange"])
    if gate is not None:
        files["gate.json"] = _json_bytes(gate.to_dict())
    files["config.json"] = _json_bytes(config)
    for name, data in (logs or {}).items():
        if name not in LOG_FILES:
            raise ValueError(f"logs holds {name!r}; a checkpoint keeps copies of {LOG_FILES} only")
        files[name] = data
    files.update(state["wrapper_files"])
    saved = {k: v for k, v in state.items() if k not in ("lagrange", "wrapper_files")}
    saved["wrapper_files"] = sorted(state["wrapper_files"])
    files["state.json"] = _json_bytes(saved)
    return files


def restore_state(model_cls: type[BaseAlgorithm], checkpoint: Checkpoint, venv: Any, lagrange: Any,
                  device: str = "cpu") -> tuple[BaseAlgorithm, dict[str, Any]]:
    """Load the checkpoint's model onto ``venv`` and put every other piece of state back.

    Returns the model and the checkpoint's ``state.json``; the caller gives the model its
    logger and calls ``restore_pending`` on it with ``state["logger_pending"]``. Call it last,
    right before ``learn(..., reset_num_timesteps=False)``: it sets the global RNG states.
    """
    state = checkpoint.read_json("state.json")
    if state.get("version") != CHECKPOINT_VERSION:
        raise StateFileError(f"{checkpoint.path}/state.json has version {state.get('version')!r}, "
                             f"this vlmsafe_wrappers reads {CHECKPOINT_VERSION}")
    model = model_cls.load(io.BytesIO(checkpoint.read_bytes("model.zip")), env=venv, device=device)
    # SB3's load seeds the VecEnv again (reset(seed=seed + i) queued for the first reset), which would
    # replay the pools from their start; every reset seed comes from the restored schedules instead.
    model.get_env().unwrapped._reset_seeds()
    if checkpoint.has("replay.pkl"):
        model.load_replay_buffer(io.BytesIO(checkpoint.read_bytes("replay.pkl")))
    lagrange.load_state_dict(checkpoint.read_json("lagrange.json"))
    env = model.get_env()
    wrappers = _stateful_wrappers(env)
    if sorted(wrappers) != state["wrapper_files"]:
        raise StateFileError(f"{checkpoint.path} holds the VecEnv wrapper states {state['wrapper_files']}, the run's "
                             f"VecEnv has {sorted(wrappers)}")
    for name, wrapper in wrappers.items():
        wrapper.load_bytes(checkpoint.read_bytes(name), name=str(checkpoint.path / name))
    schedules = state["seed_schedules"]
    if len(schedules) != env.num_envs:
        raise StateFileError(f"{checkpoint.path} has seed schedules of {len(schedules)} envs, the run has {env.num_envs}")
    for i, schedule in enumerate(schedules):
        env.env_method("set_schedule_state", schedule, restart_episode=True, indices=[i])
    sb3 = state["sb3"]
    # The model.zip of a stop checkpoint was saved after the snapshot; the snapshot's counters win.
    model.num_timesteps = state["num_timesteps"]
    model._episode_num = sb3["episode_num"]
    if hasattr(model, "_n_updates"):
        model._n_updates = sb3["n_updates"]
    model.ep_info_buffer = deque(sb3["ep_info_buffer"], maxlen=model._stats_window_size)
    model.ep_success_buffer = deque(sb3["ep_success_buffer"], maxlen=model._stats_window_size)
    model._last_obs = None  # learn() resets the envs, and each SeedSchedule restarts its episode
    model.action_space.np_random.bit_generator.state = state["action_space_rng"]
    set_rng_state(state["rng"])
    return model, state


# ----------------------------------------------------------------------------- stopping


class TrainingInterrupted(Exception):
    """Training stopped on SIGINT/SIGTERM after writing a checkpoint; ``exit_code`` is 128 + signal.

    Example:
        >>> TrainingInterrupted(signal.SIGTERM, "runs/x", 4000).exit_code
        143
    """

    def __init__(self, signum: int, run_dir: Any, step: int | None) -> None:
        name = signal.Signals(signum).name
        where = f"a checkpoint at step {step}" if step is not None else "no checkpoint (nothing was trained)"
        super().__init__(f"{name} received: training stopped with {where} in {run_dir}; "
                         f"continue it with `vlmsafe train --resume --out {run_dir}`")
        self.signum = int(signum)
        self.step = step
        self.exit_code = 128 + int(signum)


class StopSignals:
    """While active, SIGINT and SIGTERM ask training to stop (``requested``) instead of killing it.

    A second signal while the first is being handled raises ``KeyboardInterrupt`` (a stuck stop
    can still be broken); the handlers of before are restored on exit. Outside the main thread,
    where Python cannot install handlers, it does nothing.

    Example:
        >>> with StopSignals() as stop:
        ...     os.kill(os.getpid(), signal.SIGTERM); time.sleep(0.01)
        >>> stop.requested == signal.SIGTERM
        True
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested: int | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested is not None:
            raise KeyboardInterrupt(f"second stop signal ({signal.Signals(signum).name}) while stopping")
        self.requested = signum

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


# ----------------------------------------------------------------------------- the callback


class CheckpointCallback(BaseCallback):
    """Checkpoint every ``every`` steps at a rollout boundary, and stop cleanly on a stop request.

    ``write(state)`` is called with a ``capture_state`` dict to write a checkpoint (the run's
    ``train()`` writes the files, the top-level copies and syncs the logs); this callback decides
    when. A periodic checkpoint is written at the first rollout start at or after each multiple
    of ``every`` steps (``every=0``: none; the end and stop checkpoints are the caller's). With a
    stop request (``stop.requested``) the on-policy step returns False at once and ``stop_state``
    holds the snapshot of the rollout start for the caller to write; off-policy, the checkpoint is
    written at the next collection start and training stops there.

    Args:
        write: ``(state) -> None``.
        every: steps between periodic checkpoints; 0 disables them.
        lagrange: the ``VLMLagrangeCallback`` whose state goes into each checkpoint.
        stop: anything with a ``requested`` attribute (``StopSignals``), or None.
        iterations, elapsed_s, last_step: where a resumed run is (0, 0.0, None for a fresh one).

    Example:
        >>> cb = CheckpointCallback(write=print, every=50_000, lagrange=None)  # doctest: +SKIP
    """

    def __init__(self, write: Callable[[dict[str, Any]], None], every: int, lagrange: Any, stop: Any = None,
                 iterations: int = 0, elapsed_s: float = 0.0, last_step: int | None = None, verbose: int = 0) -> None:
        super().__init__(verbose=verbose)
        if isinstance(every, bool) or not isinstance(every, int) or every < 0:
            raise ValueError(f"every must be an integer >= 0 (steps between checkpoints; 0 disables them), got {every!r}")
        self.write = write
        self.every = every
        self.lagrange = lagrange
        self.stop = stop
        self.iterations = int(iterations)
        self._elapsed_before = float(elapsed_s)
        self._segment_start = time.monotonic()
        #: the step of the newest checkpoint written (or resumed from).
        self.last_step = last_step
        #: the on-policy snapshot of the current rollout's start.
        self.snapshot: dict[str, Any] | None = None
        #: set when training stopped on a request: the state the caller must write (None: written).
        self.stop_state: dict[str, Any] | None = None
        self.stopped = False
        self._off_policy = False

    def elapsed_s(self) -> float:
        return self._elapsed_before + (time.monotonic() - self._segment_start)

    def _init_callback(self) -> None:
        self._off_policy = isinstance(self.model, OffPolicyAlgorithm)

    def _on_training_start(self) -> None:
        self._segment_start = time.monotonic()

    def capture(self) -> dict[str, Any]:
        return capture_state(self.model, self.lagrange, self.iterations, self.elapsed_s())

    def _due(self, step: int) -> bool:
        if self.every == 0:
            return False
        if self.last_step is None:
            return step >= self.every
        return step // self.every > self.last_step // self.every

    def _write(self, state: dict[str, Any]) -> None:
        if state["num_timesteps"] != self.last_step:
            self.write(state)
            self.last_step = state["num_timesteps"]

    def _on_rollout_start(self) -> None:
        step = int(self.model.num_timesteps)
        if self._off_policy:
            if self._due(step) or self.stop_requested:
                self._write(self.capture())
                if self.stop_requested:
                    self.stopped = True
            return
        self.snapshot = self.capture()
        if self._due(step) or self.stop_requested:
            self._write(self.snapshot)

    def _on_rollout_end(self) -> None:
        self.iterations += 1

    @property
    def stop_requested(self) -> bool:
        return self.stop is not None and self.stop.requested is not None

    def _on_step(self) -> bool:
        if not self.stop_requested:
            return True
        if self._off_policy:
            return not self.stopped  # stops right after the collection-start checkpoint
        self.stopped = True
        if self.snapshot is not None and self.snapshot["num_timesteps"] != self.last_step:
            self.stop_state = self.snapshot
        return False
