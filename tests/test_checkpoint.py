"""Checkpoints survive kills: the store, the logs, the RNG states, and `vlmsafe train` killed for real.

The process tests run the real CLI in a subprocess on CarReach (pybullet) with SB3's PPO, kill it
with SIGKILL at random moments (some while a checkpoint is being written, slowed down by the
test-only VLMSAFE_TEST_CHECKPOINT_WRITE_DELAY), resume until done, and compare the result with an
uninterrupted run: episodes end exactly at rollout boundaries there, so it must be the same run.
"""

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from vlmsafe_wrappers.fileio import StateFileError  # noqa: E402
from vlmsafe_wrappers.runner.checkpoint import (WRITE_DELAY_ENV, CheckpointStore, StopSignals, get_rng_state,  # noqa: E402
                                             set_rng_state)
from vlmsafe_wrappers.runner.logs import AppendCSVOutputFormat, truncate_csv  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- the store


def test_a_checkpoint_counts_only_once_its_manifest_verifies(tmp_path):
    store = CheckpointStore(tmp_path, keep=2)
    store.write(100, {"model.zip": b"m" * 10, "state.json": b"{}"})
    # A kill during the next write: some files there, no manifest.
    partial = store.path_of(200)
    partial.mkdir()
    (partial / "model.zip").write_bytes(b"half")
    assert store.latest().step == 100
    assert [p.name for p, _ in store.incomplete()] == ["step-000000000200"]
    # A manifest whose file was cut or altered afterwards does not verify either.
    store.write(300, {"model.zip": b"x" * 10, "state.json": b"{}"})
    (store.path_of(300) / "model.zip").write_bytes(b"x" * 9)
    with pytest.raises(StateFileError, match="has 9 bytes"):
        store.verify(store.path_of(300))
    (store.path_of(300) / "model.zip").write_bytes(b"y" * 10)
    with pytest.raises(StateFileError, match="sha256"):
        store.verify(store.path_of(300))
    assert store.latest().step == 100
    assert store.latest().read_bytes("model.zip") == b"m" * 10


def test_old_checkpoints_are_pruned_only_after_a_new_one_is_complete(tmp_path):
    store = CheckpointStore(tmp_path, keep=2)
    for step in (1, 2, 3):
        store.write(step, {"state.json": json.dumps({"step": step}).encode()})
    assert [c.step for c in store.complete()] == [3, 2]
    store.path_of(4).mkdir()  # an incomplete folder is removed by the next complete write
    store.write(5, {"state.json": b"{}"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step-000000000003", "step-000000000005"]
    # Writing a step that is already complete keeps it (one state per step).
    before = (store.path_of(5) / "manifest.json").read_bytes()
    store.write(5, {"state.json": b"{}"})
    assert (store.path_of(5) / "manifest.json").read_bytes() == before
    with pytest.raises(ValueError, match="keep must be"):
        CheckpointStore(tmp_path, keep=0)


def test_rng_states_round_trip_through_json():
    import random as pyrandom

    state = json.loads(json.dumps(get_rng_state()))
    expected = (pyrandom.random(), np.random.rand(3), torch.rand(3))
    np.random.rand(7)  # move everything on
    torch.rand(5)
    pyrandom.random()
    set_rng_state(state)
    got = (pyrandom.random(), np.random.rand(3), torch.rand(3))
    assert got[0] == expected[0] and np.array_equal(got[1], expected[1]) and torch.equal(got[2], expected[2])


def test_stop_signals_record_the_signal_and_restore_the_handlers():
    before = signal.getsignal(signal.SIGINT)
    with StopSignals() as stop:
        assert stop.requested is None
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
        assert stop.requested == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):  # a second signal breaks a stuck stop
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
    assert signal.getsignal(signal.SIGINT) is before


# ----------------------------------------------------------------------------- the logs


def test_append_csv_keeps_earlier_rows_and_widens_its_header(tmp_path):
    path = tmp_path / "progress.csv"
    first = AppendCSVOutputFormat(path)
    first.write({"time/total_timesteps": 50, "safety/lambda": 0.5}, {})
    first.close()
    second = AppendCSVOutputFormat(path)  # a resumed run: SB3's own writer would start the file again
    second.write({"time/total_timesteps": 100, "safety/lambda": 0.25, "train/loss": np.float32(0.1), "note": 'a"b'}, {})
    second.close()
    rows = list(csv.DictReader(open(path)))
    assert rows == [
        {"time/total_timesteps": "50", "safety/lambda": "0.5", "train/loss": "", "note": ""},
        {"time/total_timesteps": "100", "safety/lambda": "0.25", "train/loss": "0.1", "note": 'a"b'},
    ]


def test_truncate_drops_rows_after_the_checkpoint_and_a_cut_off_row(tmp_path):
    path = tmp_path / "episodes.csv"
    path.write_text("timesteps,env,seed\n50,0,0\n50,1,1\n100,0,2\n100,1,3\n150,0,4\n15")
    assert truncate_csv(path, "timesteps", 100) == 4
    assert path.read_text() == "timesteps,env,seed\n50,0,0\n50,1,1\n100,0,2\n100,1,3\n"
    assert truncate_csv(path, "timesteps", None) == 0 and path.read_text() == "timesteps,env,seed\n"
    with pytest.raises(ValueError, match="no column 'steps'"):
        truncate_csv(path, "steps", 10)
    assert truncate_csv(tmp_path / "missing.csv", "timesteps", 10) == 0


# ----------------------------------------------------------------------------- real processes

TOTAL, N_STEPS = 300, 50
TRAIN = ["-m", "vlmsafe_wrappers.cli.main", "train", "--env", "vlmsafe/CarReach-v0", "--method", "ppolag",
         "--timesteps", str(TOTAL), "--steps-per-epoch", str(N_STEPS), "--n-envs", "2", "--seed", "2",
         "--env-kwargs", '{"max_episode_steps": 25}', "--hyper", '{"lambda_init": 10.0}',
         "--checkpoint-every", "50", "--no-progress"]
CLOCK = {"time/fps", "time/time_elapsed"}


def _start(run: Path, resume: bool, delay: float = 0.0, extra: tuple[str, ...] = (),
           new_session: bool = False) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT / "tests"), MUJOCO_GL="egl")
    env[WRITE_DELAY_ENV] = str(delay)
    args = [sys.executable, *TRAIN, *extra, "--out", str(run)] + (["--resume"] if resume else [])
    return subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=new_session)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if v != "" and k not in CLOCK} for row in csv.DictReader(f)]


def _step_dirs(run: Path) -> set[str]:
    folder = run / "checkpoints"
    return {p.name for p in folder.iterdir()} if folder.is_dir() else set()


def _wait_for(condition, proc: subprocess.Popen, timeout: float = 120.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        if condition():
            return True
        time.sleep(0.005)
    raise AssertionError("the training process made no progress in time")


def _check_complete_run(run: Path, reference: Path | None, total: int = TOTAL) -> None:
    from vlmsafe_wrappers.runner.training import load_policy

    steps = [int(r["time/total_timesteps"]) for r in _rows(run / "progress.csv")]
    assert steps == list(range(N_STEPS, total + 1, N_STEPS))  # strictly increasing, unique, no gap
    episodes = _rows(run / "episodes.csv")
    pool = list(range(1000))
    for env in (0, 1):
        seeds = [int(r["seed"]) for r in episodes if r["env"] == str(env)]
        assert seeds == pool[env::2][: total // 25 // 2]  # each worker's pool in order: none replayed, none skipped
    assert [int(r["timesteps"]) for r in episodes] == sorted(int(r["timesteps"]) for r in episodes)
    assert CheckpointStore(run / "checkpoints").latest().step == total
    if reference is None:
        return
    # Every episode ends at a rollout boundary, so the killed-and-resumed run is the uninterrupted run.
    assert _rows(run / "progress.csv") == _rows(reference / "progress.csv")
    assert episodes == _rows(reference / "episodes.csv")
    a, b = load_policy(run).policy.state_dict(), load_policy(reference).policy.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert json.loads((run / "lagrange.json").read_text()) == json.loads((reference / "lagrange.json").read_text())
    # TensorBoard, across one events file per segment: each step once, the uninterrupted run's values.
    for tag in ("safety/lambda", "safety/ep_cost_mean", "train/value_loss"):
        assert _tensorboard_scalars(run, tag) == _tensorboard_scalars(reference, tag), tag


def _tensorboard_scalars(run, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    return [(e.step, e.value) for e in events.Scalars(tag)]


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("reference") / "run"
    proc = _start(run, resume=False)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    return run


@pytest.mark.slow
def test_killed_and_stopped_at_any_moment_then_resumed_gives_the_uninterrupted_run(tmp_path, reference_run):
    rng = random.Random(0)
    run = tmp_path / "run"
    interruptions = []
    # SIGKILL: once while a checkpoint is being written (a new step folder without its manifest yet), once at a
    # random instant. SIGTERM: a checkpoint and exit 143 (SIGINT takes the same path: test_stop_signals_...).
    for attempt, (sig, when) in enumerate([(signal.SIGKILL, "mid-write"), (signal.SIGKILL, "random"),
                                           (signal.SIGTERM, "after")]):
        proc = _start(run, resume=attempt > 0, delay=0.05)
        seen = _step_dirs(run)
        if when == "mid-write":
            def writing():
                return any(not (run / "checkpoints" / name / "manifest.json").exists()
                           for name in _step_dirs(run) - seen)
            alive = _wait_for(writing, proc)
        else:
            alive = _wait_for(lambda: len(_step_dirs(run) - seen) > 0, proc)
            if when == "random":
                time.sleep(rng.uniform(0.0, 0.5))
        if not (alive and proc.poll() is None):
            proc.communicate(timeout=60)
            continue
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
        interruptions.append(sig)
        latest = CheckpointStore(run / "checkpoints").latest()
        # Whatever instant the kill hit, the newest complete checkpoint loads and says its step.
        assert latest is None or latest.read_json("state.json")["num_timesteps"] == latest.step
        if sig != signal.SIGKILL:
            assert proc.returncode == 128 + sig, err[-3000:]
            assert f"stopped: {signal.Signals(sig).name} received" in err and "--resume" in err
            # The logs end where the checkpoint is: the resumed run appends right after it.
            assert int(_rows(run / "progress.csv")[-1]["time/total_timesteps"]) == latest.step
            assert int(_rows(run / "episodes.csv")[-1]["timesteps"]) == latest.step
    assert len(interruptions) == 3
    proc = _start(run, resume=True)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    _check_complete_run(run, reference_run)


@pytest.mark.slow
def test_ctrl_c_to_the_process_group_stops_subprocess_workers_cleanly(tmp_path):
    # A terminal's Ctrl-C sends SIGINT to every process of the group, SubprocVecEnv workers included: they ignore
    # it, and the main process stops with a checkpoint (a killed worker would have broken the stop).
    run = tmp_path / "run"
    extra = ("--subproc", "--timesteps", "150")
    proc = _start(run, resume=False, extra=extra, new_session=True)
    assert _wait_for(lambda: len(_step_dirs(run)) > 0, proc)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    assert "stopped: SIGINT received" in err and "WorkerDiedError" not in err
    proc = _start(run, resume=True, extra=extra)
    out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    # Complete, no row or seed twice or missing; not compared number for number with the in-process reference:
    # pybullet in a worker process differs from in the main process in the last digits (returns ~1e-11 apart).
    _check_complete_run(run, None, total=150)
