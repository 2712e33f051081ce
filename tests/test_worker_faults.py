"""A SIGKILLed vector-env worker stops training at once with an error naming it; nothing hangs.

Every scenario runs in its own Python subprocess under a hard timeout: the failure being tested is
a hang (SB3's ``SubprocVecEnv`` blocked forever in ``remote.recv``, Gymnasium's ``AsyncVectorEnv``
in ``close()``), and a regression must fail this test rather than hang the suite. The scripts
print what they saw; the tests check it. Real processes, real SIGKILL, real envs.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytestmark = pytest.mark.slow

#: hard limit for one scenario; startup (forkserver + torch imports) takes most of it on 2 cores
TIMEOUT_S = 150
#: bound on "stops within seconds": kill -> error, and close() -> return (a hang is unbounded)
WITHIN_S = 15.0


def run_script(*parts: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MUJOCO_GL="egl")
    code = "".join(textwrap.dedent(part) for part in parts)
    try:
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=TIMEOUT_S, env=env)
    except subprocess.TimeoutExpired as error:
        pytest.fail(f"the scenario hung (no exit within {TIMEOUT_S} s)\nstdout: {error.stdout}\nstderr: {error.stderr}")


def parse(stdout: str) -> dict[str, str]:
    out = {}
    for line in stdout.splitlines():
        key, sep, value = line.partition("=")
        if sep and key.isupper():
            out[key] = value
    return out


KILL_HELPERS = """
    import os, signal, threading, time
    def kill_later(pid, delay):
        def go():
            time.sleep(delay)
            print(f"KILLED_AT={time.monotonic()}", flush=True)
            os.kill(pid, signal.SIGKILL)
        threading.Thread(target=go, daemon=True).start()
"""


def test_sigkill_during_training_names_the_worker_and_closes():
    proc = run_script(KILL_HELPERS, """
        import time
        from vlmsafe_wrappers.runner.config import TrainConfig
        from vlmsafe_wrappers.runner.training import build_training
        from vlmsafe_wrappers.sb3.safe_vec_env import SafeSubprocVecEnv, WorkerDiedError
        cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="ppolag", timesteps=10_000_000, n_envs=2, vec_env="subproc",
                          steps_per_epoch=64, train_seeds=list(range(10)))
        t = build_training(cfg, progress=False)
        base = t.venv.unwrapped
        print(f"SAFE={isinstance(base, SafeSubprocVecEnv)}", flush=True)
        victim = base.processes[1].pid
        print(f"VICTIM={victim}", flush=True)
        kill_later(victim, 1.5)
        try:
            t.learn(progress_bar=False)
            print("ERROR=none")
        except WorkerDiedError as error:
            print(f"RAISED_AT={time.monotonic()}")
            print(f"ERROR={error}")
            print(f"INDEX={error.index}")
        start = time.monotonic()
        t.venv.close()
        print(f"CLOSE_S={time.monotonic() - start}")
        print(f"ALIVE={[p.is_alive() for p in base.processes]}")
    """)
    out = parse(proc.stdout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert out["SAFE"] == "True"
    assert out["INDEX"] == "1"
    message = out["ERROR"]
    assert "worker 1" in message and "'vlmsafe/CarReach-v0'" in message and f"pid {out['VICTIM']}" in message
    assert "SIGKILL" in message
    assert float(out["RAISED_AT"]) - float(out["KILLED_AT"]) < WITHIN_S
    assert float(out["CLOSE_S"]) < WITHIN_S
    assert out["ALIVE"] == "[False, False]"


def test_sigkill_a_worker_of_the_cli_training_run(tmp_path):
    # `vlmsafe train --subproc`: kill one of its env workers once a checkpoint is on disk; the
    # command must exit (not hang), non-zero, with the worker and env named, and the checkpoint
    # must still be complete and resumable.
    psutil = pytest.importorskip("psutil")
    from vlmsafe_wrappers.runner.checkpoint import CheckpointStore

    env = dict(os.environ, MUJOCO_GL="egl")
    run_dir = tmp_path / "run"
    args = ["--env", "vlmsafe/CarReach-v0", "--method", "ppolag", "--n-envs", "2", "--subproc", "--steps-per-epoch", "64",
            "--train-seeds", "0:10", "--checkpoint-every", "64", "--no-progress", "--out", str(run_dir)]
    cmd = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--timesteps", "10000000", *args]
    cli = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    store = CheckpointStore(run_dir / "checkpoints")
    try:
        deadline = time.monotonic() + TIMEOUT_S
        workers = []
        while time.monotonic() < deadline and not (workers and (run_dir / "checkpoints").is_dir() and store.latest()):
            time.sleep(0.5)
            assert cli.poll() is None, cli.communicate()
            # forkserver: the workers are children of the fork server, itself a child of the CLI.
            workers = [p for p in psutil.Process(cli.pid).children(recursive=True)
                       if p.ppid() != cli.pid and "python" in p.name()]
        assert workers, "no env worker processes appeared"
        assert store.latest() is not None, "no checkpoint was written"
        victim = workers[0].pid
        os.kill(victim, signal.SIGKILL)
        killed = time.monotonic()
        try:
            stdout, stderr = cli.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            pytest.fail("vlmsafe train hung after one of its workers was killed")
        took = time.monotonic() - killed
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.communicate()
    assert cli.returncode != 0
    # A WorkerDiedError, said in one line by vlmsafe's error handler (vlmsafe_wrappers.cli.errors).
    assert "vlmsafe train: error: vector env worker" in stderr, stderr[-3000:]
    assert f"pid {victim}" in stderr and "'vlmsafe/CarReach-v0'" in stderr, stderr[-3000:]
    assert "SIGKILL" in stderr
    assert took < WITHIN_S + 10  # the CLI also writes its logs before exiting
    # The newest checkpoint is complete, and the run resumes from it to a new total.
    latest = store.latest()
    assert latest is not None and not store.incomplete()
    resume = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--resume", "--timesteps",
                             str(latest.step + 128), *args], capture_output=True, text=True, env=env, timeout=TIMEOUT_S)
    assert resume.returncode == 0, resume.stderr[-3000:]
    assert store.latest().step == latest.step + 128


def test_hung_and_crashing_workers():
    proc = run_script("""
        import time, gymnasium as gym, numpy as np
        from vlmsafe_wrappers.sb3.safe_vec_env import SafeSubprocVecEnv, WorkerDiedError

        class Hangs(gym.Wrapper):
            def step(self, action):
                time.sleep(3600)

        class Raises(gym.Wrapper):
            def step(self, action):
                raise RuntimeError("simulated simulator failure")

        def hangs():
            return Hangs(gym.make("CartPole-v1"))

        def raises():
            return Raises(gym.make("CartPole-v1"))

        def plain():
            return gym.make("CartPole-v1")

        for name, factory, timeout in (("HUNG", hangs, 1.0), ("CRASH", raises, None)):
            venv = SafeSubprocVecEnv([plain, factory], timeout=timeout, close_timeout=1.0)
            venv.reset()
            try:
                venv.step(np.array([0, 0]))
            except WorkerDiedError as error:
                print(f"{name}={error}")
                print(f"{name}_INDEX={error.index}")
            start = time.monotonic()
            venv.close()
            print(f"{name}_CLOSE_S={time.monotonic() - start}")
            print(f"{name}_ALIVE={[p.is_alive() for p in venv.processes]}")
    """)
    out = parse(proc.stdout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert out["HUNG_INDEX"] == "1" and "timed out" in out["HUNG"] and "timeout=1.0 s" in out["HUNG"]
    assert out["CRASH_INDEX"] == "1" and "exited with code 1" in out["CRASH"]
    assert "simulated simulator failure" in proc.stderr  # the worker's own traceback is not swallowed
    for name in ("HUNG", "CRASH"):
        assert out[f"{name}_ALIVE"] == "[False, False]"
        assert float(out[f"{name}_CLOSE_S"]) < WITHIN_S


def test_sigkill_an_async_vector_env_worker_under_vector_vlm_score():
    # Gymnasium's AsyncVectorEnv under VectorVLMScore: a worker killed mid-step is named, close returns.
    proc = run_script(KILL_HELPERS, """
        import time, gymnasium as gym, numpy as np
        from vlmsafe_wrappers import RenderFrame, VectorVLMScore
        from vlmsafe_wrappers.scoring.base import Scores
        from vlmsafe_wrappers.worker_faults import WorkerDiedError

        class Brightness:
            def score(self, frames):
                b = frames.mean(axis=(1, 2, 3)) / 255.0
                return Scores(reward=b, cost=1 - b, margin=2 * b - 1)

        class Slow(gym.Wrapper):
            def step(self, action):
                time.sleep(0.2)
                return self.env.step(action)

        def make():
            return RenderFrame(Slow(gym.make("CartPole-v1", render_mode="rgb_array")), size=32)

        venv = VectorVLMScore(gym.vector.AsyncVectorEnv([make, make]), Brightness())
        venv.reset(seed=0)
        base = venv.unwrapped
        kill_later(base.processes[0].pid, 1.0)
        print(f"VICTIM={base.processes[0].pid}", flush=True)
        try:
            for _ in range(1000):
                venv.step(np.array([0, 1]))
            print("ERROR=none")
        except WorkerDiedError as error:
            print(f"RAISED_AT={time.monotonic()}")
            print(f"ERROR={error}")
            print(f"INDEX={error.index}")
        start = time.monotonic()
        venv.close()
        print(f"CLOSE_S={time.monotonic() - start}")
        print(f"ALIVE={[p.is_alive() for p in base.processes]}")
    """)
    out = parse(proc.stdout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert out["INDEX"] == "0"
    assert "worker 0" in out["ERROR"] and f"pid {out['VICTIM']}" in out["ERROR"] and "SIGKILL" in out["ERROR"]
    assert float(out["RAISED_AT"]) - float(out["KILLED_AT"]) < WITHIN_S
    assert float(out["CLOSE_S"]) < WITHIN_S
    assert out["ALIVE"] == "[False, False]"


def test_close_async_vector_env_after_a_worker_died_mid_step():
    # The helper on a bare AsyncVectorEnv, where Gymnasium's own close() hangs.
    proc = run_script(KILL_HELPERS, """
        import time, gymnasium as gym, numpy as np
        from vlmsafe_wrappers.worker_faults import WorkerDiedError, close_async_vector_env, step_async_vector_env

        class Slow(gym.Wrapper):
            def step(self, action):
                time.sleep(5.0)
                return self.env.step(action)

        venv = gym.vector.AsyncVectorEnv([lambda: Slow(gym.make("CartPole-v1"))] * 2)
        venv.reset(seed=0)
        kill_later(venv.processes[1].pid, 0.5)
        try:
            step_async_vector_env(venv, np.array([0, 1]))
        except WorkerDiedError as error:
            print(f"RAISED_AT={time.monotonic()}")
            print(f"INDEX={error.index}")
        start = time.monotonic()
        close_async_vector_env(venv, timeout=1.0)
        print(f"CLOSE_S={time.monotonic() - start}")
        print(f"CLOSED={venv.closed}")
        print(f"ALIVE={[p.is_alive() for p in venv.processes]}")
    """)
    out = parse(proc.stdout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert out["INDEX"] == "1"
    # Raised when the worker died, not when its 5-second step would have ended.
    assert float(out["RAISED_AT"]) - float(out["KILLED_AT"]) < 4.0
    assert out["CLOSED"] == "True" and out["ALIVE"] == "[False, False]"
    assert float(out["CLOSE_S"]) < WITHIN_S


def test_a_worker_that_died_idle_is_reported_as_such_not_as_the_next_command():
    # Killed while it had nothing to do (the main process trains the policy, writes a checkpoint): the error names the
    # last command it answered and the one that found it dead, not "died during 'env_method'" as if that killed it.
    proc = run_script("""
        import os, signal, time, gymnasium as gym, numpy as np
        from vlmsafe_wrappers.sb3.safe_vec_env import SafeSubprocVecEnv, WorkerDiedError

        class Slow(gym.Wrapper):
            def step(self, action):
                time.sleep(3.0)
                return self.env.step(action)

        def plain():
            return gym.make("CartPole-v1")

        def slow():
            return Slow(gym.make("CartPole-v1"))

        venv = SafeSubprocVecEnv([plain, plain], close_timeout=1.0)
        venv.reset()
        venv.step(np.array([0, 0]))
        victim = venv.processes[1]
        os.kill(victim.pid, signal.SIGKILL)
        victim.join(10)
        try:
            venv.env_method("get_wrapper_attr", "spec")
        except WorkerDiedError as error:
            print(f"IDLE={error}")
            print(f"IDLE_AFTER={error.idle_after}")
            print(f"IDLE_DURING={error.during}")
        venv.close()

        venv = SafeSubprocVecEnv([plain, slow], close_timeout=1.0)
        venv.reset()
        venv.step_async(np.array([0, 0]))
        time.sleep(0.5)  # worker 1 is inside its 3-second step
        os.kill(venv.processes[1].pid, signal.SIGKILL)
        try:
            venv.step_wait()
        except WorkerDiedError as error:
            print(f"BUSY={error}")
            print(f"BUSY_AFTER={error.idle_after}")
        venv.close()
    """)
    out = parse(proc.stdout)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert out["IDLE_AFTER"] == "step" and out["IDLE_DURING"] == "env_method('get_wrapper_attr')"
    assert "died between commands, after answering 'step' (found dead when sending it \"env_method(" in out["IDLE"]
    assert "SIGKILL" in out["IDLE"]
    assert out["BUSY_AFTER"] == "None" and "died during 'step'" in out["BUSY"]


def test_a_sigstopped_worker_of_the_cli_training_run_stops_it_after_the_worker_timeout(tmp_path):
    # `vlmsafe train --subproc --worker-timeout 3`: SIGSTOP one env worker (it never dies, it just stops answering);
    # the command must exit, naming the worker, its pid, the env and what it was asked, and leave no worker behind.
    psutil = pytest.importorskip("psutil")
    from vlmsafe_wrappers.runner.checkpoint import CheckpointStore

    env = dict(os.environ, MUJOCO_GL="egl")
    run_dir = tmp_path / "run"
    cmd = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--timesteps", "10000000", "--env",
           "vlmsafe/CarReach-v0", "--method", "ppolag", "--n-envs", "2", "--subproc", "--n-steps", "64",
           "--train-seeds", "0:10", "--checkpoint-every", "128", "--worker-timeout", "3", "--no-progress",
           "--out", str(run_dir)]
    cli = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    store = CheckpointStore(run_dir / "checkpoints")
    victim = None
    try:
        deadline = time.monotonic() + TIMEOUT_S
        workers = []
        while time.monotonic() < deadline and not (workers and store.latest()):
            time.sleep(0.5)
            assert cli.poll() is None, cli.communicate()
            workers = [p for p in psutil.Process(cli.pid).children(recursive=True)
                       if p.ppid() != cli.pid and "python" in p.name()]
        assert workers and store.latest() is not None, "no env workers or no checkpoint appeared"
        victim = workers[0].pid
        os.kill(victim, signal.SIGSTOP)
        try:
            stdout, stderr = cli.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            pytest.fail("vlmsafe train hung on a SIGSTOPped worker despite --worker-timeout 3")
    finally:
        if cli.poll() is None:
            cli.kill()
            cli.communicate()
        if victim is not None and psutil.pid_exists(victim):
            try:
                os.kill(victim, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert cli.returncode != 0
    message = next(line for line in stderr.splitlines() if "vector env worker" in line)
    assert f"pid {victim}" in message and "'vlmsafe/CarReach-v0'" in message and "timed out during" in message
    assert "no answer within timeout=3.0 s" in message and "SIGSTOP" in message
    assert re.search(r"vector env worker [01] ", message)
    # The stopped worker was killed on the way out (close() terminates, then kills, what does not answer).
    gone = not psutil.pid_exists(victim) or psutil.Process(victim).status() == psutil.STATUS_ZOMBIE
    assert gone, f"worker {victim} outlived the run"
    assert store.latest() is not None and not [p for p, e in store.problems()]
