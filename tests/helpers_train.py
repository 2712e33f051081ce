"""Run ``vlmsafe train`` as a subprocess (as a user would) and read what it wrote."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

CARREACH = "vlmsafe/CarReach-v0"


def vlmsafe_train(out: Path, method: str, *extra: str, timesteps: int = 200, n_steps: int = 100,
                  resume: bool = False, timeout: float = 600) -> subprocess.CompletedProcess:
    """``vlmsafe train`` on CarReach for ``timesteps`` steps in rollouts of ``n_steps``; fails the test on rc != 0."""
    args = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--env", CARREACH, "--method", method,
            "--timesteps", str(timesteps), "--n-steps", str(n_steps), "--out", str(out), "--no-progress", *extra]
    if resume:
        args.append("--resume")
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(args, capture_output=True, text=True, timeout=timeout, env=env)
    assert proc.returncode == 0, f"vlmsafe train {method} failed (rc {proc.returncode}):\n{proc.stdout}\n{proc.stderr}"
    return proc


def progress_rows(out: Path) -> list[dict[str, str]]:
    with open(out / "progress.csv", newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def run_config(out: Path) -> dict:
    return json.loads((out / "config.json").read_text())


def random_clip_config(folder: Path) -> Path:
    """A ``--config`` file selecting random CLIP weights (nothing can be downloaded here).

    A config file rather than ``--clip-pretrained none``: that flag's None was dropped by the
    flag merging when these tests were written, and "openai" weights were asked for instead.
    """
    path = folder / "random_clip.yaml"
    path.write_text("clip_pretrained: null\n")
    return path
