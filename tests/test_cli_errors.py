"""`vlmsafe` with bad inputs, as a new user types them: one line naming the flag or file, exit status 2.

Every case runs the command in its own process and checks what a user sees: exit status 2, no
Python traceback, ``vlmsafe <command>: error:`` on stderr, and the flag or file that is wrong
named in the message. Cases that fail before torch is imported run as ``python -m
vlmsafe_wrappers.cli.main ...``; those that only fail after ``vlmsafe train`` or ``eval`` has
imported torch and SB3 (seconds per process) run as forked children of one process that imported
them once (tests/helpers_cli_errors.py), each child still a process of its own running the module
as ``__main__``. A bug (an exception the toolkit did not mean to raise) keeps its traceback and
exits 1; ``--debug`` / ``VLMSAFE_DEBUG=1`` show the traceback of a user's mistake too.
"""

from __future__ import annotations

import argparse
import errno
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from vlmsafe_wrappers.cli.errors import OPTIONAL_MODULES, run_command, user_message
from vlmsafe_wrappers.fileio import StateFileError, atomic_write_bytes, read_json

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
CARREACH = "vlmsafe/CarReach-v0"
GARBAGE = bytes(range(128, 256)) + b"\x00\xff not json"


@dataclass(frozen=True)
class Case:
    """One bad command line: ``argv`` (``{W}`` is the workspace folder) and what the message must name."""

    id: str
    argv: tuple[str, ...]
    names: tuple[str, ...]
    heavy: bool = False  # fails only after torch/SB3 are imported: run in the fork server
    env: dict[str, str] = field(default_factory=dict)

    @property
    def command(self) -> str:
        return next(a for a in self.argv if not a.startswith("-"))


def T(id, *argv, names, heavy=False, env=None):  # noqa: N802  (reads as a table)
    return Case(id, tuple(argv), tuple(names), heavy, env or {})


OFFLINE = {"HF_HUB_OFFLINE": "1", "HF_HOME": "{W}/hf-empty"}
PPO = ("--env", CARREACH, "--method", "ppo")

CASES = [
    # ---- vlmsafe train: caught by argparse (no torch)
    T("train-env-kwargs-not-json", "train", *PPO, "--env-kwargs", "{width: 64}", "--out", "{W}/o",
      names=["--env-kwargs", "not valid JSON", "double-quoted"]),
    T("train-algo-kwargs-not-json", "train", *PPO, "--algo-kwargs", '{"target_kl": }', "--out", "{W}/o",
      names=["--algo-kwargs", "not valid JSON"]),
    T("train-hyper-not-json", "train", "--env", CARREACH, "--hyper", "eta2=0.1", "--out", "{W}/o",
      names=["--hyper", "not valid JSON"]),
    T("train-unknown-method", "train", "--env", CARREACH, "--method", "ppo-lagrangian", "--out", "{W}/o",
      names=["--method", "ppo-lagrangian"]),
    T("train-empty-train-seeds", "train", *PPO, "--train-seeds", "5:2", "--out", "{W}/o",
      names=["--train-seeds", "empty range"]),
    T("train-timesteps-not-an-integer", "train", *PPO, "--timesteps", "1e4", "--out", "{W}/o", names=["--timesteps"]),
    T("train-scorer-not-an-import-path", "train", "--env", CARREACH, "--scorer", "my scorer", "--out", "{W}/o",
      names=["--scorer", "package.module:factory"]),
    T("train-without-out", "train", *PPO, names=["--out"]),
    # ---- vlmsafe train: after the config is resolved (torch and SB3 imported)
    T("train-unknown-env-id", "train", "--env", "NoSuchEnv-v0", "--method", "ppo", "--out", "{W}/o",
      names=["--env", "'NoSuchEnv-v0'", "highway_env"], heavy=True),
    T("train-misspelt-env-id", "train", "--env", "vlmsafe/CarReac-v0", "--method", "ppo", "--out", "{W}/o",
      names=["--env", "close matches: 'vlmsafe/CarReach-v0'"], heavy=True),
    T("train-unknown-env-kwarg", "train", *PPO, "--env-kwargs", '{"widht": 64}', "--out", "{W}/o",
      names=["--env-kwargs", "'widht' (did you mean 'width'?)", "CarReachEnv"], heavy=True),
    T("train-env-kwargs-not-an-object", "train", *PPO, "--env-kwargs", "5", "--out", "{W}/o",
      names=["--env-kwargs", "got 5"], heavy=True),
    T("train-negative-seed", "train", *PPO, "--seed", "-1", "--out", "{W}/o", names=["--seed", "-1"], heavy=True),
    T("train-seed-beyond-numpy", "train", *PPO, "--seed", str(2**33), "--out", "{W}/o",
      names=["--seed", "2**32 - 1", str(2**33)], heavy=True),
    T("train-out-under-a-file", "train", *PPO, "--out", "{W}/afile/run",
      names=["--out", "{W}/afile is a file"], heavy=True),
    T("train-out-is-a-file", "train", *PPO, "--out", "{W}/afile", names=["--out", "{W}/afile", "is a file"], heavy=True),
    T("train-out-holds-a-run", "train", *PPO, "--out", "{W}/existing_run",
      names=["{W}/existing_run", "already holds a run", "--resume"], heavy=True),
    T("train-scorer-module-missing", "train", "--env", CARREACH, "--scorer", "no_such_module.scorers:make",
      "--out", "{W}/o", names=["--scorer", "no_such_module"], heavy=True),
    T("train-scorer-factory-missing", "train", "--env", CARREACH, "--scorer",
      "vlmsafe_wrappers.runner.scorers:no_such_factory", "--out", "{W}/o", names=["--scorer", "no_such_factory"],
      heavy=True),
    T("train-scorer-kwargs-do-not-fit", "train", "--env", CARREACH, "--scorer",
      "vlmsafe_wrappers.runner.scorers:_example_scorer", "--scorer-kwargs", '{"size": 3}', "--out", "{W}/o",
      names=["--scorer-kwargs", "'size'"], heavy=True),
    T("train-algo-kwargs-repeats-a-flag", "train", *PPO, "--algo-kwargs", '{"n_steps": 10}', "--out", "{W}/o",
      names=["--algo-kwargs", "--n-steps"], heavy=True),
    T("train-config-missing", "train", "--config", "{W}/no_such.yaml", "--out", "{W}/o",
      names=["{W}/no_such.yaml", "does not exist"], heavy=True),
    T("train-config-not-yaml", "train", "--config", "{W}/bad.yaml", "--out", "{W}/o",
      names=["{W}/bad.yaml", "not valid YAML"], heavy=True),
    T("train-config-unknown-key", "train", "--config", "{W}/unknown.yaml", "--out", "{W}/o",
      names=["{W}/unknown.yaml", "'learning_rte'"], heavy=True),
    T("train-frame-size-zero", "train", *PPO, "--frame-size", "0", "--out", "{W}/o", names=["--frame-size"], heavy=True),
    T("train-torch-threads-zero", "train", *PPO, "--torch-threads", "0", "--out", "{W}/o", names=["--torch-threads"],
      heavy=True),
    T("train-obs-clip-without-obs-normalize", "train", *PPO, "--obs-clip", "3", "--out", "{W}/o",
      names=["--obs-clip", "--obs-normalize", "is off"], heavy=True),
    T("train-cost-window-zero", "train", *PPO, "--cost-window", "0", "--out", "{W}/o",
      names=["--cost-window", "positive integer"], heavy=True),
    T("train-cost-window-not-a-number", "train", *PPO, "--cost-window", "ten", "--out", "{W}/o",
      names=["--cost-window", "'ten'"]),
    T("train-no-envs", "train", *PPO, "--n-envs", "0", "--out", "{W}/o", names=["--n-envs"], heavy=True),
    T("train-zero-timesteps", "train", *PPO, "--timesteps", "0", "--out", "{W}/o", names=["--timesteps"], heavy=True),
    T("train-negative-cost-limit", "train", "--env", CARREACH, "--method", "ppolag", "--cost-limit", "-1",
      "--out", "{W}/o", names=["--cost-limit", "-1"], heavy=True),
    T("train-gamma-above-one", "train", *PPO, "--gamma", "1.5", "--out", "{W}/o", names=["--gamma", "1.5"], heavy=True),
    T("train-negative-checkpoint-every", "train", *PPO, "--checkpoint-every", "-1", "--out", "{W}/o",
      names=["--checkpoint-every"], heavy=True),
    T("train-clip-checkpoint-missing", "train", "--env", CARREACH, "--clip-pretrained", "{W}/no_such.safetensors",
      "--out", "{W}/o", names=["--clip-pretrained", "{W}/no_such.safetensors"], heavy=True),
    T("train-defaults-offline", "train", "--out", "{W}/o", env=OFFLINE,
      names=["CLIP weights 'openai'", "cannot be fetched", "--clip-pretrained PATH", "--scorer oracle"], heavy=True),
    # ---- vlmsafe train: rough edges of issue 34 (a crash, a refusal after training started, a misleading or no message)
    T("train-config-method-a-number", "train", "--config", "{W}/method5.yaml", "--out", "{W}/o",
      names=["{W}/method5.yaml", "method must be the name of a method", "got 5", "ppolag"], heavy=True),
    T("train-config-method-null", "train", "--config", "{W}/method_null.yaml", "--out", "{W}/o",
      names=["{W}/method_null.yaml", "method must be the name of a method", "got null", "ppolag"], heavy=True),
    T("train-eta2-without-a-vlm", "train", "--env", CARREACH, "--method", "ppolag", "--hyper", '{"eta2": 0.1}',
      "--out", "{W}/o", names=["eta2", "--hyper", "'ppolag'", "drop eta2", "vlmppolag+conf", "ppolag-rnd"], heavy=True),
    T("train-config-eta2-without-a-vlm", "train", "--config", "{W}/eta2_focops.yaml", "--out", "{W}/o",
      names=["eta2", "config-file key", "'focops'", "vlmppolag"], heavy=True),
    T("train-env-without-a-cost", "train", "--env", "CartPole-v1", "--method", "ppolag", "--out", "{W}/o",
      names=["--env", "CartPole-v1 gives no safety cost", "info['cost']", "vlmsafe/CarReach-v0"], heavy=True),
    T("train-negative-train-seeds", "train", *PPO, "--train-seeds", "-5:3", "--out", "{W}/o",
      names=["--train-seeds", "'-5:3'", "integers >= 0"], heavy=True),
    T("train-config-is-a-folder", "train", "--config", "{W}/empty", "--out", "{W}/o",
      names=["{W}/empty", "is a folder", "YAML file"], heavy=True),
    T("train-config-empty", "train", "--config", "{W}/empty.yaml", "--out", "{W}/o",
      names=["--config", "{W}/empty.yaml", "holds no keys", "env:", "method:"], heavy=True),
    T("train-config-train-seeds-not-a-range", "train", "--config", "{W}/seeds_ab.yaml", "--out", "{W}/o",
      names=["train_seeds", "'START:STOP'", "'a:b'"], heavy=True),
    T("train-calibration-frames-without-a-gate", "train", "--env", CARREACH, "--method", "ppolag",
      "--calibration-frames", "100", "--out", "{W}/o",
      names=["--calibration-frames", "'ppolag' has no confidence gate", "vlmppolag+conf"], heavy=True),
    T("train-calibration-frames-with-no-calibrate", "train", "--env", CARREACH, "--scorer", "oracle",
      "--no-calibrate", "--calibration-frames", "100", "--out", "{W}/o",
      names=["--calibration-frames", "--no-calibrate"], heavy=True),
    T("train-unknown-prompt-set", "train", "--env", CARREACH, "--scorer", "oracle", "--prompts", "nosuchset",
      "--out", "{W}/o", names=["--prompts", "'nosuchset'", "driving"], heavy=True),
    # ---- issue 34: a good message that used to come with a traceback and exit 1
    T("train-vlm-model-offline", "train", "--env", CARREACH, "--scorer", "yesno", "--vlm-model", "some/hub-id",
      "--out", "{W}/o", env=OFFLINE,
      names=["--vlm-model 'some/hub-id'", "HF_HUB_OFFLINE is set", "huggingface-cli download some/hub-id",
             "--vlm-model ./hub-id"], heavy=True),
    T("train-clip-checkpoint-garbage", "train", "--env", CARREACH, "--clip-pretrained", "{W}/garbage.safetensors",
      "--out", "{W}/o", names=["{W}/garbage.safetensors", "header too large", "damaged", "re-download"], heavy=True),
    T("train-scorer-factory-returns-a-class", "train", "--env", CARREACH, "--scorer",
      "helpers_cli_errors:scorer_returning_a_class", "--out", "{W}/o", env={"PYTHONPATH": str(TESTS)},
      names=["'helpers_cli_errors:scorer_returning_a_class'", "returned the class _AllDanger", "an instance",
             "_AllDanger(...)"], heavy=True),
    T("sweep-cluster-unreachable", "sweep", "--config", "{W}/sweep_tiny.yaml", "--address", "127.0.0.1:1",
      "--out", "{W}/sweep_unreachable",
      names=["cannot reach the Ray cluster at 127.0.0.1:1", "ray start --head", "--address"], heavy=True),
    T("sweep-no-node-fits", "sweep", "--config", "{W}/sweep_gpus.yaml", "--out", "{W}/sweep_gpus",
      names=["no node of", "GPU 64", "lower resources"], heavy=True),
    # ---- issue 34: a misleading message
    T("train-out-in-proc", "train", *PPO, "--out", "/proc/x", names=["--out /proc/x", "cannot", "/proc"]),
    T("train-resume-without-config", "train", "--env", CARREACH, "--method", "ppolag", "--out", "{W}/no_config",
      "--resume", names=["cannot resume {W}/no_config", "no config.json (deleted?)",
                         "copy {W}/no_config/checkpoints/step-000000000128/config.json to {W}/no_config/config.json"],
      heavy=True),
    # The run (tests/data/runs_before_layout/ppolag_run) trained the old paper preset: paper-sb3 now.
    T("train-resume-without-checkpoints", "train", "--env", CARREACH, "--method", "ppolag", "--preset", "paper-sb3",
      "--timesteps", "256", "--n-steps", "64", "--n-epochs", "2", "--net-arch", "16,16", "--out", "{W}/no_checkpoints",
      "--resume", names=["cannot resume {W}/no_checkpoints", "checkpoints folder {W}/no_checkpoints/checkpoints is "
                         "missing", "restore", "vlmsafe eval {W}/no_checkpoints"], heavy=True),
    # ---- issue 34: silently accepted before, now refused
    T("train-render-mode-human", "train", *PPO, "--env-kwargs", '{"render_mode": "human"}', "--out", "{W}/o",
      names=["--env-kwargs", "render_mode='human'", "training makes its envs itself", "drop render_mode"], heavy=True),
    T("train-highway-vehicles-count-negative", "train", "--env", "vlmsafe/Highway-Easy-v0", "--method", "ppo",
      "--env-kwargs", '{"config": {"vehicles_count": -5}}', "--out", "{W}/o",
      names=["'vehicles_count'", "must be >= 0", "got -5"], heavy=True),
    T("eval-vlm-model-without-diagnostics", "eval", "{W}/existing_run", "--vlm-model", "some/hub-id",
      names=["--vlm-model", "--diagnostics", "drop --vlm-model"]),
    T("eval-scorer-without-diagnostics", "eval", "{W}/existing_run", "--scorer", "oracle",
      names=["--scorer", "add --diagnostics", "drop --scorer"]),
    # ---- issue 34: an env that hangs in this process (no --subproc) stops the run, naming it
    T("train-env-hangs-in-this-process", "train", "--env", "helpers_cli_errors:HangingEnv-v0", "--method", "ppo",
      "--worker-timeout", "1", "--timesteps", "64", "--n-steps", "32", "--out", "{W}/hung", "--no-progress",
      env={"PYTHONPATH": str(TESTS)},
      names=["env 0 ('helpers_cli_errors:HangingEnv-v0', run in this process) hung", "its step 10",
             "(step 2 of the episode)", "worker_timeout = 1 s", "--resume", "--worker-timeout"], heavy=True),
    # ---- vlmsafe eval
    T("eval-model-zip-cut-short", "eval", "{W}/cut_model", names=["{W}/cut_model/model.zip",
      "not a complete SB3 model", "new --out"], heavy=True),
    T("eval-negative-seeds", "eval", "{W}/empty", "--seeds", "-5:3", names=["--seeds", "integers >= 0"]),
    T("eval-missing-dir", "eval", "{W}/no_such_run", names=["{W}/no_such_run", "no such run directory"]),
    T("eval-not-a-run", "eval", "{W}/empty", names=["{W}/empty", "config.json is missing"]),
    T("eval-a-file", "eval", "{W}/afile", names=["{W}/afile", "not a run directory"]),
    T("eval-garbage-config", "eval", "{W}/garbage_config",
      names=["{W}/garbage_config/config.json", "not a JSON text file"]),
    T("eval-garbage-seeds", "eval", "{W}/garbage_seeds", names=["{W}/garbage_seeds/seeds.json", "not a JSON text file"],
      heavy=True),
    T("eval-seeds-not-a-range", "eval", "{W}/empty", "--seeds", "a:b", names=["--seeds", "'a:b'"]),
    T("eval-seeds-empty-range", "eval", "{W}/empty", "--seeds", "10020:10000", names=["--seeds", "empty range"]),
    T("eval-zero-episodes-per-seed", "eval", "{W}/empty", "--episodes-per-seed", "0", names=["--episodes-per-seed"]),
    # ---- vlmsafe calibrate
    T("calibrate-unknown-env-id", "calibrate", "--env", "CarReach-v0", "--scorer", "oracle", "--out", "{W}/g.json",
      names=["--env", "'CarReach-v0'", "'vlmsafe/CarReach-v0'"]),
    T("calibrate-zero-frames", "calibrate", "--env", CARREACH, "--frames", "0", "--out", "{W}/g.json",
      names=["--frames", "got 0"]),
    T("calibrate-kappa-star-above-one", "calibrate", "--env", CARREACH, "--kappa-star", "1.5", "--out", "{W}/g.json",
      names=["--kappa-star", "1.5"]),
    T("calibrate-frame-size-zero", "calibrate", "--env", CARREACH, "--frame-size", "0", "--out", "{W}/g.json",
      names=["--frame-size"]),
    T("calibrate-negative-seed", "calibrate", "--env", CARREACH, "--seed", "-1", "--out", "{W}/g.json",
      names=["--seed"]),
    T("calibrate-out-under-a-file", "calibrate", "--env", CARREACH, "--out", "{W}/afile/g.json",
      names=["--out", "{W}/afile is a file"]),
    T("calibrate-plot-is-a-folder", "calibrate", "--env", CARREACH, "--out", "{W}/g.json", "--plot", "{W}/empty",
      names=["--plot", "{W}/empty", "is a folder"]),
    T("calibrate-unknown-prompt-set", "calibrate", "--env", CARREACH, "--scorer", "oracle", "--prompts", "nosuchset",
      "--out", "{W}/g.json", names=["--prompts", "'nosuchset'", "driving"]),
    T("calibrate-without-env", "calibrate", "--out", "{W}/g.json", names=["--env"]),
    # ---- vlmsafe report
    T("report-not-a-run", "report", "{W}/empty", "--out", "{W}/report", names=["{W}/empty", "config.json"]),
    T("report-missing-dir", "report", "{W}/no_such_run", "--out", "{W}/report", names=["{W}/no_such_run"]),
    T("report-garbage-config", "report", "{W}/garbage_config", "--out", "{W}/report",
      names=["{W}/garbage_config/config.json", "not a JSON text file"]),
    T("report-records-not-a-list", "report", "{W}/records_object", "--out", "{W}/report",
      names=["{W}/records_object/eval/records.json", "JSON list", "holds a dict", "vlmsafe eval"]),
    T("report-records-empty", "report", "{W}/records_empty", "--out", "{W}/report",
      names=["{W}/records_empty/eval/records.json", "no episode records", "vlmsafe eval"]),
    T("report-zero-resamples", "report", "{W}/empty", "--out", "{W}/report", "--resamples", "0",
      names=["--resamples"]),
    T("report-out-under-a-file", "report", "{W}/empty", "--out", "{W}/afile/report", names=["--out", "{W}/afile"]),
    # ---- vlmsafe sweep
    T("sweep-missing-file", "sweep", "--config", "{W}/no_such_sweep.yaml", "--out", "{W}/sweep",
      names=["--config", "{W}/no_such_sweep.yaml", "does not exist"]),
    T("sweep-out-under-a-file", "sweep", "--config", "{W}/sweep_unknown.yaml", "--out", "{W}/afile/sweep",
      names=["--out", "{W}/afile"]),
    T("sweep-not-yaml", "sweep", "--config", "{W}/bad.yaml", "--out", "{W}/sweep", names=["{W}/bad.yaml"], heavy=True),
    T("sweep-unknown-key", "sweep", "--config", "{W}/sweep_unknown.yaml", "--out", "{W}/sweep",
      names=["{W}/sweep_unknown.yaml", "'method'"], heavy=True),
    # ---- vlmsafe demo
    T("demo-unknown-env-id", "demo", "--env", "NoSuchEnv-v0", "--scorer", "oracle", "--out", "{W}/demo",
      names=["--env", "'NoSuchEnv-v0'"]),
    T("demo-zero-episodes", "demo", "--episodes", "0", "--scorer", "oracle", "--out", "{W}/demo",
      names=["--episodes"]),
    T("demo-unknown-method", "demo", "--method", "ppo-lagrangian", "--scorer", "oracle", "--out", "{W}/demo",
      names=["--method", "ppo-lagrangian"]),
    T("demo-out-is-a-file", "demo", "--scorer", "oracle", "--out", "{W}/afile", names=["--out", "{W}/afile"]),
    T("demo-zero-cost-limit", "demo", "--cost-limit", "0", "--scorer", "oracle", "--out", "{W}/demo",
      names=["--cost-limit"]),
    T("demo-unknown-scorer", "demo", "--scorer", "clipp", "--out", "{W}/demo", names=["--scorer", "'clipp'"]),
]


def _subprocess_env(workspace: Path, extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    env.pop("VLMSAFE_DEBUG", None)
    env.update({k: v.replace("{W}", str(workspace)) for k, v in (extra or {}).items()})
    return env


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    """The files the cases point at: a regular file, an empty folder, damaged runs, bad YAML files."""
    w = tmp_path_factory.mktemp("cli_errors")
    (w / "afile").write_text("not a folder\n")
    (w / "empty").mkdir()
    (w / "hf-empty").mkdir()
    (w / "garbage_config").mkdir()
    (w / "garbage_config" / "config.json").write_bytes(GARBAGE)
    # A real run (saved by the toolkit; tests/data/runs_before_layout) whose seed pools were overwritten.
    shutil.copytree(TESTS / "data" / "runs_before_layout" / "ppolag_run", w / "garbage_seeds")
    (w / "garbage_seeds" / "seeds.json").write_bytes(GARBAGE)
    shutil.copytree(TESTS / "data" / "runs_before_layout" / "ppolag_run", w / "existing_run")
    (w / "bad.yaml").write_text("env: [CartPole-v1\nmethod: ppo\n")
    (w / "unknown.yaml").write_text("env: CartPole-v1\nmethod: ppo\nlearning_rte: 0.001\n")
    (w / "sweep_unknown.yaml").write_text("envs: [CartPole-v1]\nmethod: [ppo]\n")
    (w / "method5.yaml").write_text(f"env: {CARREACH}\nmethod: 5\n")
    (w / "method_null.yaml").write_text(f"env: {CARREACH}\nmethod: null\n")
    (w / "eta2_focops.yaml").write_text(f"env: {CARREACH}\nmethod: focops\neta2: 0.1\n")
    (w / "seeds_ab.yaml").write_text(f"env: {CARREACH}\nmethod: ppo\ntrain_seeds: 'a:b'\n")
    (w / "empty.yaml").write_text("")
    tiny_sweep = "envs: [CartPole-v1]\nmethods: [ppo]\ntimesteps: 64\ntrain: {n_steps: 64}\n"
    (w / "sweep_tiny.yaml").write_text(tiny_sweep)
    (w / "sweep_gpus.yaml").write_text(tiny_sweep + "resources: {cpu: 1, gpu: 64}\n")
    (w / "garbage.safetensors").write_bytes(GARBAGE * 8)
    # A saved run whose model.zip was cut short (a full disk), with no checkpoint to fall back on.
    shutil.copytree(TESTS / "data" / "runs_before_layout" / "ppolag_run", w / "cut_model")
    shutil.rmtree(w / "cut_model" / "checkpoints")
    model = w / "cut_model" / "model.zip"
    model.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    # Runs whose config.json, or whose checkpoints folder, was deleted.
    shutil.copytree(TESTS / "data" / "runs_before_layout" / "ppolag_run", w / "no_config")
    (w / "no_config" / "config.json").unlink()
    shutil.copytree(TESTS / "data" / "runs_before_layout" / "ppolag_run", w / "no_checkpoints")
    shutil.rmtree(w / "no_checkpoints" / "checkpoints")
    # Saved runs whose eval/records.json is JSON, but not a list of episode records.
    for name, records in (("records_object", '{"a": 1}'), ("records_empty", "[]")):
        shutil.copytree(TESTS / "data" / "runs_before_layout" / "ppolag_run", w / name)
        (w / name / "eval").mkdir()
        (w / name / "eval" / "records.json").write_text(records)
    return w


def _argv(case: Case, workspace: Path) -> list[str]:
    return [a.replace("{W}", str(workspace)) for a in case.argv]


def _run(argv: list[str], env: dict[str, str], timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", *argv], capture_output=True, text=True,
                          env=env, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def heavy_results(workspace, request) -> dict[str, subprocess.CompletedProcess]:
    """Every heavy case selected (``-k``), each in a forked child of one process that imported torch and SB3 once."""
    selected = {item.callspec.params["case"].id for item in request.session.items
                if getattr(item, "originalname", None) == HEAVY_TEST}
    heavy = [c for c in CASES if c.heavy and (not selected or c.id in selected)]
    cases = [{"argv": _argv(c, workspace),
              "env": {k: v.replace("{W}", str(workspace)) for k, v in c.env.items()}} for c in heavy]
    (workspace / "cases.json").write_text(json.dumps(cases))
    proc = subprocess.run([sys.executable, str(TESTS / "helpers_cli_errors.py"), str(workspace / "cases.json"),
                           str(workspace / "results.json")], capture_output=True, text=True, timeout=900,
                          env=_subprocess_env(workspace), cwd=ROOT)
    assert proc.returncode == 0, f"the fork server failed:\n{proc.stdout}\n{proc.stderr}"
    results = json.loads((workspace / "results.json").read_text())
    return {c.id: subprocess.CompletedProcess(c.argv, r["rc"], r["stdout"], r["stderr"]) for c, r in zip(heavy, results)}


def _error_text(stderr: str, command: str) -> str:
    """From ``vlmsafe <command>: error:`` to the end (a YAML error spans lines)."""
    prefix = f"vlmsafe {command}: error: "
    start = stderr.find(prefix)
    assert start >= 0, f"no {prefix!r} line in stderr:\n{stderr}"
    assert stderr[:start] == "" or stderr[:start].endswith("\n"), "the error must start a line"
    return stderr[start + len(prefix):]


def _assert_user_error(case: Case, proc: subprocess.CompletedProcess, workspace: Path) -> str:
    shown = f"vlmsafe {' '.join(case.argv)}\nrc {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    assert proc.returncode == 2, shown
    assert "Traceback" not in proc.stderr, shown
    prefix = f"vlmsafe {case.command}: error: "
    assert sum(line.startswith(prefix) for line in proc.stderr.splitlines()) == 1, shown
    message = _error_text(proc.stderr, case.command)
    for name in case.names:
        assert name.replace("{W}", str(workspace)) in message, f"{name!r} is not named:\n{shown}"
    return message


def test_there_are_over_forty_cases_over_every_command():
    assert len(CASES) >= 40 and len({c.id for c in CASES}) == len(CASES)
    assert {c.command for c in CASES} == {"train", "eval", "calibrate", "report", "sweep", "demo"}


@pytest.mark.parametrize("case", [c for c in CASES if not c.heavy], ids=lambda c: c.id)
def test_a_users_mistake_is_one_message_naming_it(case, workspace):
    proc = _run(_argv(case, workspace), _subprocess_env(workspace, case.env))
    _assert_user_error(case, proc, workspace)


HEAVY_TEST = "test_a_users_mistake_found_after_torch_is_imported_is_one_message_naming_it"


@pytest.mark.slow
@pytest.mark.parametrize("case", [c for c in CASES if c.heavy], ids=lambda c: c.id)
def test_a_users_mistake_found_after_torch_is_imported_is_one_message_naming_it(case, workspace, heavy_results):
    if case.id == "train-defaults-offline" and importlib.util.find_spec("highway_env") is None:
        pytest.skip("the default env highway-fast-v0 needs highway-env")
    if case.id == "train-vlm-model-offline" and importlib.util.find_spec("transformers") is None:
        pytest.skip("--scorer yesno needs transformers")
    if "highway" in case.id and importlib.util.find_spec("highway_env") is None:
        pytest.skip("vlmsafe/Highway-* needs highway-env")
    message = _assert_user_error(case, heavy_results[case.id], workspace)
    if case.id == "train-defaults-offline":
        # One line, short, saying what to pass instead (the full explanation is in PretrainedWeightsUnavailable).
        assert "\n" not in message.rstrip("\n") and len(message) < 400, message
        assert "HF_HUB_OFFLINE is set" in message


@pytest.mark.parametrize("where", ["before the command", "after the command", "VLMSAFE_DEBUG=1"])
def test_debug_shows_the_traceback_of_a_users_mistake(where, workspace):
    argv = ["report", str(workspace / "no_such_run"), "--out", str(workspace / "report")]
    env = _subprocess_env(workspace)
    if where == "before the command":
        argv = ["--debug", *argv]
    elif where == "after the command":
        argv = [*argv, "--debug"]
    else:
        env["VLMSAFE_DEBUG"] = "1"
    proc = _run(argv, env)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback (most recent call last)" in proc.stderr and "CommandLineError" in proc.stderr
    # The one-line message still comes last.
    assert proc.stderr.rstrip("\n").splitlines()[-1].startswith("vlmsafe report: error: ")


@pytest.mark.slow
def test_a_bug_keeps_its_traceback_and_exits_1(workspace):
    # A custom scorer factory whose code divides by zero: not a user's mistake the toolkit can word.
    env = _subprocess_env(workspace, {"PYTHONPATH": str(TESTS)})
    proc = _run(["train", "--env", CARREACH, "--scorer", "helpers_cli_errors:scorer_with_a_bug",
                 "--out", str(workspace / "bug"), "--no-progress"], env)
    assert proc.returncode == 1, proc.stderr
    assert "Traceback (most recent call last)" in proc.stderr
    assert proc.stderr.rstrip().splitlines()[-1] == "ZeroDivisionError: division by zero"
    assert "error:" not in proc.stderr


@pytest.mark.parametrize("module, argv, extra", [
    ("stable_baselines3", ["train", *PPO, "--out", "{W}/o"], "sb3"),
    ("ray", ["sweep", "--config", "{W}/sweep_unknown.yaml", "--out", "{W}/sweep"], "sweep"),
    ("scipy", ["eval", "{W}/garbage_seeds"], "stats"),
    ("matplotlib", ["calibrate", "--env", CARREACH, "--scorer", "oracle", "--frames", "10", "--out", "{W}/g.json",
                    "--plot", "{W}/g.png"], "stats"),
])
def test_a_missing_optional_package_names_its_extra(module, argv, extra, workspace):
    # `sys.modules[name] = None` makes `import name` fail as if the package were not installed.
    argv = [a.replace("{W}", str(workspace)) for a in argv]
    code = (f"import sys; sys.modules[{module!r}] = None; sys.argv = ['vlmsafe', *{argv!r}]; "
            "from vlmsafe_wrappers.cli.main import main; sys.exit(main())")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT,
                          env=_subprocess_env(workspace))
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    message = _error_text(proc.stderr, argv[0])
    assert re.search(rf"pip install ['\"]vlmsafe-wrappers\[{extra}\]['\"]", message), message


def test_the_optional_module_table_agrees_with_pyproject():
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]

    def names(requirements):
        return {re.match(r"[A-Za-z0-9_.-]+", r).group(0).lower().replace("_", "-") for r in requirements}

    for module, (distribution, extra) in OPTIONAL_MODULES.items():
        assert distribution.lower().replace("_", "-") in names(extras[extra]), (module, distribution, extra)
    # Every distribution of an extra a user installs for a feature has its module in the table.
    listed = {d.lower().replace("_", "-") for d, _ in OPTIONAL_MODULES.values()}
    for extra, requirements in extras.items():
        if extra not in ("all", "test"):
            assert names(requirements) <= listed, (extra, names(requirements) - listed)


def test_the_preset_help_says_what_each_preset_is():
    from vlmsafe_wrappers.cli.main import build_parser
    from vlmsafe_wrappers.runner.presets import PRESETS

    train = next(a for a in build_parser()._subparsers._group_actions[0].choices["train"]._actions
                 if "--preset" in a.option_strings)
    for name in PRESETS:  # each one named, with a phrase in parentheses after it
        assert re.search(rf"(^|[ :,]){re.escape(name)} \([^)]+\)", train.help), (name, train.help)


# ----------------------------------------------------------------------------- the rules, in this process


def _raised(fn):
    try:
        fn()
    except Exception as exc:  # noqa: BLE001  (the point is to look at it)
        return exc
    raise AssertionError("did not raise")


def test_which_exceptions_are_a_users_mistake(tmp_path):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    # The user's: raised with a message by a raise statement, OS errors about a path, optional packages.
    assert user_message(_raised(lambda: read_json(tmp_path / "none.json", "the seeds"))).endswith("does not exist")
    os_error = _raised(lambda: atomic_write_bytes(blocker / "sub" / "x.json", b"{}"))
    assert os_error.errno == errno.ENOTDIR and f"({blocker} is a file, not a folder)" in user_message(os_error)
    missing = ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib")
    assert user_message(missing).endswith('pip install "vlmsafe-wrappers[stats]"')
    assert user_message(ImportError("config files need PyYAML: pip install 'pyyaml>=6,<7'")).startswith("config files")
    # Bugs: the interpreter's TypeError inside the toolkit, an import of a name that is not there,
    # KeyError, AssertionError, RuntimeError, an error without a message.
    assert user_message(_raised(lambda: atomic_write_bytes(tmp_path / "x.bin", "text, not bytes"))) is None
    assert user_message(_raised(lambda: exec("from json import no_such_name"))) is None
    for bug in (KeyError("lambda"), AssertionError("n_envs"), RuntimeError("CUDA error"), ValueError(), TypeError()):
        assert user_message(bug) is None, bug
    assert user_message(ModuleNotFoundError("No module named 'numpyy'", name="numpyy")) is None


def test_a_message_names_the_flag_of_the_value(tmp_path):
    parser = argparse.ArgumentParser()
    parser.add_argument("--frame-size", type=int)
    parser.add_argument("--seed", type=int)
    assert user_message(ValueError("frame_size must be an integer >= 1, got 0"), parser) == \
        "frame_size (--frame-size) must be an integer >= 1, got 0"
    # Already named, or a name that is no flag's: unchanged.
    for text in ("seed (--seed) must be >= 0, got -1", "size must be an integer >= 1, got 0",
                 "frame_size is wrong in --frame-size"):
        assert user_message(ValueError(text), parser) == text


def test_a_bug_propagates_and_a_mistake_returns_2(capsys):
    def bug():
        return {}["lambda"]

    with pytest.raises(KeyError):
        run_command("train", bug)
    assert run_command("eval", lambda: 0) == 0

    def mistake():
        print("started")
        raise StateFileError("runs/a/seeds.json (the seed pools) is empty")

    assert run_command("eval", mistake) == 2
    out, err = capsys.readouterr()
    assert out == "started\n" and err == "vlmsafe eval: error: runs/a/seeds.json (the seed pools) is empty\n"


def test_a_stop_signal_keeps_its_exit_code(capsys):
    import signal

    from vlmsafe_wrappers.runner.checkpoint import TrainingInterrupted

    def stopped():
        raise TrainingInterrupted(signal.SIGTERM, "runs/a", 4000)

    assert run_command("demo", stopped) == 128 + signal.SIGTERM
    assert capsys.readouterr().err.startswith("vlmsafe demo: stopped: SIGTERM received")

    def interrupted():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_command("demo", interrupted)


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in a read-only folder")
def test_an_out_in_a_read_only_folder_is_named(workspace):
    locked = workspace / "read_only"
    locked.mkdir(exist_ok=True)
    locked.chmod(0o555)
    try:
        case = T("report-read-only-out", "report", "{W}/empty", "--out", "{W}/read_only/report",
                 names=["--out", "{W}/read_only", "permission denied"])
        _assert_user_error(case, _run(_argv(case, workspace), _subprocess_env(workspace)), workspace)
    finally:
        locked.chmod(0o755)


# ----------------------------------------------------------------------------- fileio.read_json


def test_read_json_names_a_binary_file_and_what_is_wrong(tmp_path):
    path = tmp_path / "lagrange.json"
    path.write_bytes(b'{"lambda": 0.5' + b"\xff\xfe" + b"}")
    with pytest.raises(StateFileError) as info:
        read_json(path, "the multiplier state")
    message = str(info.value)
    # The offending byte, found independently of read_json: the first that UTF-8 cannot decode.
    offset = path.read_bytes().index(b"\xff")
    assert f"{path} (the multiplier state) is not a JSON text file" in message
    assert f"byte {offset} of {path.stat().st_size} (0xff) is not UTF-8" in message
    assert "restore it from a checkpoint" in message
    with pytest.raises(StateFileError, match=r"is a folder, not a JSON file"):
        read_json(tmp_path, "the run's config")
    path.write_text('{"lambda": 0.5, "note": "λ"}', encoding="utf-8")
    assert read_json(path) == {"lambda": 0.5, "note": "λ"}
