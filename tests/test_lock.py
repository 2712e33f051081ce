"""One writer per run or sweep directory: real processes hold the lock, a second writer is refused by name,
and the lock of a process killed with SIGKILL is taken over (and said so)."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from vlmsafe_wrappers.runner.lock import LOCK_FILE, DirLock, RunDirLocked

ROOT = Path(__file__).resolve().parents[1]


def _hold(folder: Path) -> subprocess.Popen:
    """A real process that takes ``folder``'s lock and keeps it until killed."""
    code = textwrap.dedent(f"""
        import sys, time
        from vlmsafe_wrappers.runner.lock import DirLock
        lock = DirLock({str(folder)!r}).acquire()
        print("HELD", flush=True)
        time.sleep(600)
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "HELD"
    return proc


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def test_a_second_writer_is_refused_naming_the_holder_and_a_killed_holders_lock_is_taken_over(tmp_path):
    holder = _hold(tmp_path / "run")
    try:
        with pytest.raises(RunDirLocked, match=rf"run directory locked by pid {holder.pid} on host "
                                               rf"{os.uname().nodename} since .*(-c)") as refused:
            DirLock(tmp_path / "run").acquire()
        assert refused.value.holder["pid"] == holder.pid and isinstance(refused.value, OSError)
        assert "wait for it to finish, or stop it first" in str(refused.value)
    finally:
        _kill(holder)
    # SIGKILL: the kernel dropped the flock; the holder's name is still in the file.
    assert json.loads((tmp_path / "run" / LOCK_FILE).read_text())["pid"] == holder.pid
    lock = DirLock(tmp_path / "run").acquire()
    assert lock.previous["pid"] == holder.pid
    note = lock.takeover_note()
    assert f"named pid {holder.pid}" in note and "ended without releasing it" in note and str(os.getpid()) in note
    assert json.loads(lock.path.read_text())["pid"] == os.getpid()
    lock.release()
    # A clean release empties the file: the next holder has nothing to take over.
    assert lock.path.read_text() == ""
    with DirLock(tmp_path / "run") as again:
        assert again.previous is None and again.takeover_note() is None


def test_a_second_lock_in_the_same_process_is_refused_as_such(tmp_path):
    with DirLock(tmp_path):
        with pytest.raises(RunDirLocked, match="held by this very process"):
            DirLock(tmp_path).acquire()
    DirLock(tmp_path).acquire().release()  # free again once the first is released


def test_a_lock_whose_holder_died_but_whose_child_holds_it_says_so(tmp_path):
    # A forked child inherits the open lock: the lock outlives the pid named in it.
    code = textwrap.dedent(f"""
        import os, sys, time
        from vlmsafe_wrappers.runner.lock import DirLock
        lock = DirLock({str(tmp_path)!r}).acquire()
        child = os.fork()
        if child == 0:
            time.sleep(600)
            os._exit(0)
        print(child, flush=True)
        os._exit(0)  # the parent dies; the child keeps the lock
    """)
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    parent.wait(timeout=30)
    try:
        with pytest.raises(RunDirLocked, match=rf"pid {parent.pid} is no longer running, but a process it started"):
            DirLock(tmp_path).acquire()
    finally:
        os.kill(child, signal.SIGKILL)


def test_a_sweep_directory_is_locked_before_anything_starts(tmp_path):
    from vlmsafe_wrappers.runner.sweep import run_sweep

    holder = _hold(tmp_path / "sweep")
    try:
        with pytest.raises(RunDirLocked, match=rf"sweep directory locked by pid {holder.pid}"):
            run_sweep({"no": "sweep file is read before the lock"}, tmp_path / "sweep")
    finally:
        _kill(holder)
    assert sorted(p.name for p in (tmp_path / "sweep").iterdir()) == [LOCK_FILE]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory) -> Path:
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("pybullet")
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import train

    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="ppolag", timesteps=50, steps_per_epoch=50, n_envs=1,
                      env_kwargs={"max_episode_steps": 25}, checkpoint_every=0)
    return train(cfg, tmp_path_factory.mktemp("small") / "run", progress_bar=False).root


def test_eval_reads_a_run_that_is_being_written_and_train_is_refused(small_run):
    # `vlmsafe eval` takes no lock: it reads the atomic copies and writes RUN/eval/ only.
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import load_policy, train

    holder = _hold(small_run)
    try:
        assert load_policy(small_run) is not None
        saved = TrainConfig.from_dict(json.loads((small_run / "config.json").read_text())["train_config"])
        before = (small_run / "progress.csv").read_bytes()
        with pytest.raises(RunDirLocked, match=rf"locked by pid {holder.pid}"):
            train(saved, small_run, progress_bar=False, resume=True)
        assert (small_run / "progress.csv").read_bytes() == before
    finally:
        _kill(holder)


# ----------------------------------------------------------------------------- two real `vlmsafe train`

TRAIN = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--env", "vlmsafe/CarReach-v0", "--method",
         "ppolag", "--steps-per-epoch", "50", "--n-envs", "2", "--env-kwargs", '{"max_episode_steps": 25}',
         "--checkpoint-every", "50", "--no-progress"]


def _steps(run: Path) -> list[int]:
    with open(run / "progress.csv", newline="") as f:
        return [int(r["time/total_timesteps"]) for r in csv.DictReader(f)]


@pytest.mark.slow
def test_two_vlmsafe_train_on_one_out_the_second_is_refused_and_a_killed_ones_run_resumes(tmp_path):
    from vlmsafe_wrappers.runner.checkpoint import CheckpointStore

    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    run = tmp_path / "run"
    first = subprocess.Popen([*TRAIN, "--timesteps", "1000000", "--out", str(run)], cwd=ROOT, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    store = CheckpointStore(run / "checkpoints")
    try:
        deadline = time.monotonic() + 180
        while store.latest() is None:
            assert first.poll() is None and time.monotonic() < deadline, "the first run wrote no checkpoint"
            time.sleep(0.2)
        second = subprocess.run([*TRAIN, "--timesteps", "1000000", "--out", str(run), "--resume"], cwd=ROOT, env=env,
                                capture_output=True, text=True, timeout=180)
        assert second.returncode != 0
        assert f"locked by pid {first.pid}" in second.stderr, second.stderr[-3000:]
        assert first.poll() is None  # the first goes on, untouched
        os.kill(first.pid, signal.SIGKILL)
        first.communicate(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
            first.communicate()
    latest = store.latest().step
    third = subprocess.run([*TRAIN, "--timesteps", str(latest + 100), "--out", str(run), "--resume"], cwd=ROOT,
                           env=env, capture_output=True, text=True, timeout=300)
    assert third.returncode == 0, third.stderr[-3000:]
    assert f"named pid {first.pid}" in third.stdout and "ended without releasing it" in third.stdout
    assert _steps(run) == list(range(50, latest + 101, 50))  # one writer: every rollout once, none missing
    assert store.latest().step == latest + 100
