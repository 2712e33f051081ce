"""Resume when the run directory is not as a clean stop leaves it.

A kill in the first second (before config.json), a full disk (a real EFBIG from RLIMIT_FSIZE in
a real `vlmsafe train`), logs cut, emptied or truncated by hand, a damaged only checkpoint, and
top-level copies older than the newest checkpoint. Each resumed run is compared with the
uninterrupted run number for number (CarReach, 25-step episodes, 2 envs x 25 steps per rollout:
every episode ends at a rollout boundary, as in tests/test_resume.py).
"""

from __future__ import annotations

import csv
import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("pybullet")

from vlmsafe_wrappers.fileio import StateFileError  # noqa: E402
from vlmsafe_wrappers.runner.checkpoint import CheckpointDamaged, CheckpointStore  # noqa: E402
from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402
from vlmsafe_wrappers.runner.training import load_policy, train  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CLOCK = {"time/fps", "time/time_elapsed"}
FLAGS = ["--env", "vlmsafe/CarReach-v0", "--method", "ppolag", "--steps-per-epoch", "50", "--n-envs", "2",
         "--seed", "2", "--env-kwargs", '{"max_episode_steps": 25}', "--hyper", '{"lambda_init": 10.0}',
         "--checkpoint-every", "50", "--no-progress"]
TOTAL = 150


def _config(**overrides) -> TrainConfig:
    """The TrainConfig of ``FLAGS`` (lambda_init 10: lambda moves at every rollout, so a replayed one shows)."""
    values = dict(env="vlmsafe/CarReach-v0", method="ppolag", timesteps=TOTAL, steps_per_epoch=50, n_envs=2, seed=2,
                  env_kwargs={"max_episode_steps": 25}, hyper={"lambda_init": 10.0}, checkpoint_every=50)
    values.update(overrides)
    return TrainConfig(**values)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if v != "" and k not in CLOCK} for row in csv.DictReader(f)]


def _assert_same_run(run: Path, reference: Path) -> None:
    assert [int(r["time/total_timesteps"]) for r in _rows(run / "progress.csv")] == list(range(50, TOTAL + 1, 50))
    assert _rows(run / "progress.csv") == _rows(reference / "progress.csv")
    assert _rows(run / "episodes.csv") == _rows(reference / "episodes.csv")
    lam = [json.loads((r / "lagrange.json").read_text())["rule"]["state"]["lambda"] for r in (run, reference)]
    assert lam[0] == lam[1] and lam[0] != 10.0
    a, b = load_policy(run).policy.state_dict(), load_policy(reference).policy.state_dict()
    assert a.keys() == b.keys() and all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)


def _cli(out: Path, *extra: str, preexec_fn=None) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="egl", OMP_NUM_THREADS="1")
    return subprocess.Popen([sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", *FLAGS, "--out", str(out),
                             *extra], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec_fn)


def _finish(proc: subprocess.Popen, timeout: float = 600) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"vlmsafe train did not exit within {timeout} s\n{out}\n{err[-3000:]}")


def _copy(run: Path, tmp_path: Path, name: str = "copy") -> Path:
    shutil.copytree(run, tmp_path / name)
    return tmp_path / name


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted in-process run of ``_config()``."""
    return train(_config(), tmp_path_factory.mktemp("reference") / "run", progress_bar=False).root


@pytest.fixture(scope="module")
def half(tmp_path_factory) -> Path:
    """The first 100 steps of ``_config()`` (checkpoints at 50 and 100); copy it to change it."""
    return train(_config(timesteps=100), tmp_path_factory.mktemp("half") / "run", progress_bar=False).root


# ----------------------------------------------------------------------------- the first seconds


def _lock_names_a_holder(path) -> bool:
    try:
        return "pid" in json.loads(path.read_text())
    except (OSError, ValueError):
        return False


@pytest.fixture(scope="module")
def cli_reference(tmp_path_factory) -> Path:
    """The uninterrupted run of ``vlmsafe train`` with the tests' flags, in a process of its own."""
    reference = tmp_path_factory.mktemp("cli-reference") / "run"
    proc = _cli(reference, "--timesteps", str(TOTAL))
    _, err = _finish(proc)
    assert proc.returncode == 0, err[-3000:]
    return reference


@pytest.mark.slow
def test_kill_9_in_the_first_second_then_resume_gives_the_uninterrupted_run(tmp_path, cli_reference):
    run = tmp_path / "run"
    proc = _cli(run, "--timesteps", str(TOTAL))
    # The run directory appears with its lock, well before config.json (the envs and the model are built first).
    # Kill once the lock names its holder: between the file's creation and that write (microseconds) a
    # kill leaves an empty lock, which a resume takes over too but cannot name (seen once in CI).
    deadline = time.monotonic() + 120
    while not _lock_names_a_holder(run / ".lock"):
        assert proc.poll() is None and time.monotonic() < deadline, "vlmsafe train never locked its --out"
        time.sleep(0.002)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=60)
    assert not (run / "config.json").exists() and not (run / "checkpoints").exists()
    assert json.loads((run / ".lock").read_text())["pid"] == proc.pid  # the kill left its name in the lock

    # The same command with --resume (what a retry loop runs) starts the run and finishes it.
    resumed = _cli(run, "--timesteps", str(TOTAL), "--resume")
    out, err = _finish(resumed)
    assert resumed.returncode == 0, err[-3000:]
    assert f"named pid {proc.pid}" in out and "ended without releasing it" in out
    assert "training starts it from step 0" in out
    _assert_same_run(run, cli_reference)
    assert (run / ".lock").read_text() == ""  # released cleanly


@pytest.mark.slow
def test_resume_starts_the_leftovers_of_a_start_that_wrote_no_config(tmp_path, reference, capsys):
    # What a kill between seeds.json and config.json, or an older start's debris, leaves: no config.json, no
    # checkpoint; a lock naming a dead process, seeds.json of other pools, logs with a cut-off row.
    run = tmp_path / "run"
    run.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    (run / ".lock").write_text(json.dumps({"pid": dead.pid, "host": os.uname().nodename, "started": "then",
                                           "command": "vlmsafe train"}))
    (run / "seeds.json").write_text(json.dumps({"train": list(range(5, 50)), "eval": [10000]}))
    (run / "progress.csv").write_text("safety/lambda,time/total_timesteps\n0.5,5")
    (run / "episodes.csv").write_text("timesteps,env,seed,return,cost,length\n")
    train(_config(), run, progress_bar=False, resume=True)
    out = capsys.readouterr().out
    assert f"named pid {dead.pid}" in out
    assert "holds only the start of a run (episodes.csv, progress.csv, seeds.json" in out
    assert "seeds.json" in out and "held other seed pools; rewritten" in out
    assert json.loads((run / "seeds.json").read_text())["train"] == list(range(1000))
    _assert_same_run(run, reference)


def test_resume_into_a_folder_that_is_not_a_run_is_refused(tmp_path):
    # --resume starts a folder that holds only the start of a run, never one that holds other things (a typo'd --out).
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "seeds.json").write_text("{}")
    with pytest.raises(FileExistsError, match=r"holds no config.json, and files a run does not write \(notes.txt\)"):
        train(_config(), tmp_path, progress_bar=False, resume=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lock", "notes.txt", "seeds.json"]


def test_a_directory_with_checkpoints_but_no_config_is_refused_naming_the_copy(half, tmp_path):
    run = _copy(half, tmp_path)
    (run / "config.json").unlink()
    with pytest.raises(StateFileError, match=r"no config.json \(deleted\?\); copy .*step-000000000100/config.json"):
        train(_config(), run, progress_bar=False, resume=True)


# ----------------------------------------------------------------------------- a full disk


def _file_size_limit(limit: int):
    def preexec() -> None:
        # Ignored, SIGXFSZ no longer kills the process: the write that crosses the limit fails with EFBIG instead.
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return preexec


@pytest.mark.slow
def test_a_full_disk_names_the_file_and_the_intact_checkpoint_and_the_run_resumes(half, reference, tmp_path,
                                                                                  capsys):
    run = _copy(half, tmp_path)
    model_size = (run / "model.zip").stat().st_size
    limit = model_size // 2  # config.json (~13 kB) and the logs fit; the next checkpoint's model.zip does not
    assert (run / "config.json").stat().st_size < limit
    proc = _cli(run, "--timesteps", str(TOTAL), "--resume", preexec_fn=_file_size_limit(limit))
    out, err = _finish(proc)
    assert proc.returncode != 0
    [message] = [line for line in err.splitlines() if "training stopped:" in line]
    assert "the file size limit (ulimit -f) stopped writing" in message
    assert f"{run}/checkpoints/step-000000000150/model.zip" in message
    assert f"The last complete checkpoint, step 100 ({run}/checkpoints/step-000000000100), is intact" in message
    assert f"`vlmsafe train --resume --out {run}` continues from step 100" in message
    assert "Errno 27" not in message  # not the raw OSError
    store = CheckpointStore(run / "checkpoints")
    assert store.latest().step == 100
    assert [p.name for p, _ in store.problems()] == ["step-000000000150"]  # no manifest: incomplete
    # The copies at the top are still the intact checkpoint's, and the logs resume from it.
    assert (run / "model.zip").read_bytes() == store.latest().read_bytes("model.zip")

    train(_config(), run, progress_bar=False, resume=True)
    assert "skipping the incomplete checkpoint step-000000000150" in capsys.readouterr().out
    _assert_same_run(run, reference)


def test_stale_top_level_copies_are_said_and_rewritten(reference, tmp_path, capsys):
    # A stop between writing checkpoint 150 and copying it leaves model.zip / lagrange.json of step 100 at the top.
    run = _copy(reference, tmp_path)
    older = run / "checkpoints" / "step-000000000100"
    for name in ("model.zip", "lagrange.json"):
        shutil.copyfile(older / name, run / name)
    with pytest.warns(RuntimeWarning, match=r"model.zip is not the model of the newest checkpoint \(step 150\)"):
        got = load_policy(run).policy.state_dict()
    expected = load_policy(reference).policy.state_dict()
    assert all(np.array_equal(got[k].numpy(), expected[k].numpy()) for k in expected)
    train(_config(), run, progress_bar=False, resume=True)  # nothing left to train, but the copies are repaired
    out = capsys.readouterr().out
    assert "model.zip was not the newest checkpoint's (step 150" in out and "lagrange.json was not" in out
    newest = run / "checkpoints" / "step-000000000150"
    for name in ("model.zip", "lagrange.json"):
        assert (run / name).read_bytes() == (newest / name).read_bytes()


# ----------------------------------------------------------------------------- the logs


def _cut_progress_mid_file(run: Path) -> None:
    header, first, second = (run / "progress.csv").read_text().splitlines(keepends=True)
    (run / "progress.csv").write_text(header + first + second[: len(second) // 2])  # cut inside the 2nd row


def _empty_progress(run: Path) -> None:
    (run / "progress.csv").write_bytes(b"")


def _truncate_episodes(run: Path) -> None:
    lines = (run / "episodes.csv").read_text().splitlines(keepends=True)
    (run / "episodes.csv").write_text("".join(lines[:2]))  # the header and the first episode


@pytest.mark.slow
@pytest.mark.parametrize("damage, file, words", [
    (_cut_progress_mid_file, "progress.csv", "has 1 row up to step 100 where the checkpoint has 2"),
    (_empty_progress, "progress.csv", "has 0 rows up to step 100 where the checkpoint has 2"),
    (_truncate_episodes, "episodes.csv", "has 1 row up to step 100 where the checkpoint has 4"),
])
def test_a_damaged_log_is_restored_from_the_checkpoint_and_said(half, reference, tmp_path, capsys, damage, file,
                                                                 words):
    run = _copy(half, tmp_path)
    assert len(_rows(half / "episodes.csv")) == 4  # 2 envs x 2 episodes of 25 steps
    damage(run)
    train(_config(), run, progress_bar=False, resume=True)
    out = capsys.readouterr().out
    assert f"note: {run / file} {words} (the file was cut or emptied); restored its" in out
    _assert_same_run(run, reference)


def _drop_log_copies(run: Path) -> None:
    """Make the checkpoints look like those of a version that kept no copy of the logs."""
    for folder in (run / "checkpoints").iterdir():
        manifest = json.loads((folder / "manifest.json").read_text())
        for name in ("progress.csv", "episodes.csv"):
            manifest["files"].pop(name)
            (folder / name).unlink()
        (folder / "manifest.json").write_text(json.dumps(manifest))


def test_a_cut_log_with_no_copy_to_repair_from_is_refused_naming_it(half, tmp_path):
    run = _copy(half, tmp_path)
    _drop_log_copies(run)
    before = (run / "progress.csv").read_bytes()
    lines = before.decode().splitlines(keepends=True)
    (run / "progress.csv").write_text("".join(lines[:2]))  # the row of step 100 is gone
    with pytest.raises(StateFileError, match=rf"{run / 'progress.csv'} does not hold one row per rollout up to the "
                                             rf"checkpoint's step 100: 1 rows where 2 were written \(missing steps "
                                             rf"100\).*keeps no copy"):
        train(_config(), run, progress_bar=False, resume=True)


# ----------------------------------------------------------------------------- a damaged checkpoint


def _truncate_model(folder: Path) -> str:
    data = (folder / "model.zip").read_bytes()
    (folder / "model.zip").write_bytes(data[:1000])
    return rf"model.zip has 1000 bytes, the manifest says {len(data)} \(the file was cut after it was written\)"


def _wrong_sha(folder: Path) -> str:
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["files"]["state.json"]["sha256"] = "0" * 64
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return r"state.json does not match its sha256 in the manifest"


@pytest.mark.parametrize("damage", [_truncate_model, _wrong_sha])
def test_a_damaged_only_checkpoint_is_named_as_damaged(half, tmp_path, damage):
    run = _copy(half, tmp_path)
    shutil.rmtree(run / "checkpoints" / "step-000000000050")
    words = damage(run / "checkpoints" / "step-000000000100")
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    with pytest.raises(CheckpointDamaged, match=rf"step-000000000100 is damaged \(.*{words}") as refused:
        train(_config(), run, progress_bar=False, resume=True)
    assert "older vlmsafe-wrappers" not in str(refused.value)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before  # nothing was touched
    # `vlmsafe eval` still reads the top-level copy, and says the checkpoint is damaged.
    if damage is _truncate_model:
        with pytest.warns(RuntimeWarning, match="no checkpoint of .* holds a model that verifies"):
            load_policy(run)


@pytest.mark.slow
def test_a_damaged_newest_checkpoint_is_skipped_by_name_for_the_older_one(half, reference, tmp_path, capsys):
    run = _copy(half, tmp_path)
    _truncate_model(run / "checkpoints" / "step-000000000100")
    [(path, error)] = CheckpointStore(run / "checkpoints").problems()
    assert path.name == "step-000000000100" and isinstance(error, CheckpointDamaged)
    train(_config(), run, progress_bar=False, resume=True)
    out = capsys.readouterr().out
    assert "note: skipping the damaged checkpoint step-000000000100 (" in out and "has 1000 bytes" in out
    assert "from its checkpoint at step 50" in out
    _assert_same_run(run, reference)


@pytest.mark.slow
def test_an_empty_lock_left_by_a_kill_before_its_holder_was_written_is_taken_over(tmp_path, cli_reference):
    # A kill between the lock file's creation and the write of its holder leaves it empty.
    run = tmp_path / "run"
    run.mkdir()
    (run / ".lock").write_text("")
    resumed = _cli(run, "--timesteps", str(TOTAL), "--resume")
    out, err = _finish(resumed)
    assert resumed.returncode == 0, err[-3000:]
    assert "training starts it from step 0" in out
    _assert_same_run(run, cli_reference)
