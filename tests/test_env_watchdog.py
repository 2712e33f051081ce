"""The watchdog of envs run in this process (issue 34): a hung step or reset stops the run, naming the env.

`vlmsafe train` without `--subproc` steps its envs in SB3's DummyVecEnv; one that hangs used to
hang the run for ever. ``WatchedDummyVecEnv`` gives every ``step`` and ``reset`` ``--worker-timeout``
seconds (tests/test_cli_errors.py runs it as a process: ``train-env-hangs-in-this-process``).
"""

from __future__ import annotations

import signal
import time

import pytest

pytest.importorskip("stable_baselines3")

from helpers_cli_errors import HangingEnv  # noqa: E402

from vlmsafe_wrappers.sb3.safe_vec_env import WatchedDummyVecEnv  # noqa: E402
from vlmsafe_wrappers.worker_faults import EnvHungError, StepWatchdog  # noqa: E402


def _venv(timeout=0.5, start_timeout=None, **kwargs):
    return WatchedDummyVecEnv([lambda: HangingEnv(**kwargs)], env_ids=["HangingEnv-v0"], timeout=timeout,
                              start_timeout=start_timeout)


def test_a_step_that_hangs_raises_naming_the_env_and_the_step():
    venv = _venv(hang_at=6)
    venv.reset()
    started = time.monotonic()
    with pytest.raises(EnvHungError) as info:
        for _ in range(10):
            venv.step([0])
    assert time.monotonic() - started < 5
    error = info.value
    assert (error.index, error.env_id, error.during, error.steps, error.episode_step) == (0, "HangingEnv-v0", "step",
                                                                                         5, 1)
    assert "env 0 ('HangingEnv-v0', run in this process) hung: its step 6 (step 2 of the episode)" in str(error)
    assert venv.envs[0].__class__.__name__ != "_WatchedCalls"  # the real envs are back after the error
    venv.close()


def test_a_reset_that_hangs_raises_and_the_first_reset_gets_the_start_timeout():
    # Episodes of 4 steps: the 2nd reset happens inside the 4th step_wait (SB3 resets a finished env there).
    venv = _venv(timeout=0.3, start_timeout=30.0, hang_at=2, hang_in="reset")
    venv.reset()
    with pytest.raises(EnvHungError, match=r"its reset \(after 4 steps\) did not return within worker_timeout = 0.3 s"):
        for _ in range(4):
            venv.step([0])
    venv.close()
    first = _venv(timeout=0.3, start_timeout=1.0, hang_at=1, hang_in="reset")
    with pytest.raises(EnvHungError, match=r"within worker_timeout = 1 s"):
        first.reset()
    first.close()


def test_steps_that_return_in_time_are_never_interrupted_later():
    venv = _venv(timeout=0.2, hang_at=10**9)
    venv.reset()
    for _ in range(50):
        venv.step([1])
        time.sleep(0.01)  # between steps the time runs on, yet nothing is watched
    time.sleep(0.5)  # no stale interrupt arrives after the last step
    venv.close()
    assert signal.getsignal(signal.SIGUSR2) in (signal.SIG_DFL, None)  # close() gave the signal its handler back


def test_without_a_timeout_it_is_a_plain_dummy_vec_env():
    venv = _venv(timeout=None, hang_at=10**9)
    assert venv.watchdog is None
    venv.reset()
    venv.step([0])
    venv.close()


def test_a_watched_call_costs_microseconds():
    dog = StepWatchdog(timeout=60.0)
    n = 5000
    started = time.perf_counter()
    for i in range(n):
        with dog.watching(0, "X", "step", steps=i):
            pass
    per_call = (time.perf_counter() - started) / n
    dog.close()
    assert per_call < 100e-6, per_call  # ~2 us here; generous for a busy machine
