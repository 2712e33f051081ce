"""``vlmsafe train --track wandb``, offline: the run's logged keys reach W&B's files on disk, and a resume continues it.

W&B runs offline here (``WANDB_MODE=offline``: no network). What it synced is read back with
TensorBoard's own reader from the W&B run's files, and compared with the run's progress.csv.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("wandb")

from vlmsafe_wrappers.runner.tracking import tracker_run_id  # noqa: E402

BASE = ["--env", "vlmsafe/CarReach-v0", "--method", "ppolag", "--preset", "sb3", "--n-steps", "128", "--n-epochs",
        "1", "--env-kwargs", '{"width": 16, "height": 16}', "--checkpoint-every", "128", "--no-progress"]


def vlmsafe(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_PROJECT": "vlmsafe-tests"}
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", *args], capture_output=True, text=True,
                          timeout=600, cwd=cwd, env=env)


def synced_lambda(run: Path) -> dict[int, float]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    values: dict[int, float] = {}
    for folder in sorted((run.parent / "wandb").glob(f"offline-run-*-{tracker_run_id(run)}")):
        for events in folder.rglob("events.out.tfevents.*"):
            assert "wandb" not in events.relative_to(folder).parts  # no copies of its own copies
            acc = EventAccumulator(str(events))
            acc.Reload()
            if "safety/lambda" in acc.Tags()["scalars"]:
                values.update({e.step: e.value for e in acc.Scalars("safety/lambda")})
    return values


@pytest.mark.slow
def test_track_wandb_offline_syncs_the_logged_keys_and_a_resume_continues_the_same_run(tmp_path):
    run = tmp_path / "run"
    first = vlmsafe("train", *BASE, "--timesteps", "256", "--track", "wandb", "--out", str(run), cwd=tmp_path)
    assert first.returncode == 0, first.stderr[-2000:]
    resumed = vlmsafe("train", "--resume", "--out", str(run), "--timesteps", "512", "--no-progress", "--track",
                      "wandb", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    folders = list((run.parent / "wandb").glob(f"offline-run-*-{tracker_run_id(run)}"))
    assert not (run / "wandb").exists()  # beside the run directory, not in it
    assert folders and all((f / f"run-{tracker_run_id(run)}.wandb").is_file() for f in folders)  # one id, resumed
    with open(run / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    logged = {int(float(r["time/total_timesteps"])): float(r["safety/lambda"]) for r in rows}
    assert sorted(logged) == [128, 256, 384, 512]
    assert synced_lambda(run) == pytest.approx(logged, abs=1e-6)


@pytest.mark.parametrize("args, message", [
    (["--track", "mlflow"], "invalid choice: 'mlflow'"),
    (["--track-project", "p"], "--track-project names the tracker's project, but no --track was given"),
])
def test_bad_tracker_flags_are_one_line(tmp_path, args, message):
    done = vlmsafe("train", *BASE, "--timesteps", "128", *args, "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert done.returncode == 2 and message in done.stderr


@pytest.mark.slow
def test_a_sweep_tracks_each_trial_in_its_run_directory(tmp_path):
    pytest.importorskip("ray")
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text("envs: [vlmsafe/CarReach-v0]\nmethods: [ppolag]\nseeds: [0]\ntimesteps: 128\n"
                     "train: {n_steps: 128, n_epochs: 1, env_kwargs: {width: 16, height: 16}}\n"
                     "eval: {seeds: '10000:10001'}\n")
    done = vlmsafe("sweep", "--config", str(sweep), "--out", str(tmp_path / "out"), "--num-cpus", "1", "--track",
                   "wandb", cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-3000:]
    run = tmp_path / "out" / "vlmsafe-CarReach-v0__ppolag__seed0"
    assert synced_lambda(run)  # the trial's logged lambda reached its W&B run's files (in --out/wandb/)
