"""First-contact mistakes of the `vlmsafe` command, said in one line that names the flag or file.

Each CLI path runs as a real subprocess (``python -m vlmsafe_wrappers.cli.main``), as a user runs
it; what needs no subprocess (the library's side of the same check) runs in this process.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
GARBAGE = b"\xff\xfe\x00\x81binary garbage\x00\x9c"
RUN = TESTS / "data" / "runs_before_layout" / "ppolag_run"


def vlmsafe(*argv: str, env: dict[str, str] | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    environment = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT),
                   "HF_HUB_OFFLINE": "1", **(env or {})}
    environment.pop("VLMSAFE_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", *argv], capture_output=True, text=True, check=False,
                          env=environment, timeout=timeout, cwd=ROOT)


def one_line_error(proc: subprocess.CompletedProcess, command: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith(f"vlmsafe {command}: error: ")]
    assert len(lines) == 1, proc.stderr
    return lines[0]


# ----------------------------------------------------------------------------- 1. --hyper, --algo-kwargs


def test_an_unknown_hyperparameter_names_the_hyper_flag_and_the_valid_names(tmp_path):
    line = one_line_error(vlmsafe("train", "--method", "ppolag", "--env", "CartPole-v1", "--hyper", '{"nosuch": 1}',
                                  "--out", str(tmp_path / "run")), "train")
    assert "hyper (--hyper)" in line and "'nosuch'" in line, line
    assert "it has ['cost_limit', 'eta1', 'eta2'" in line, line
    assert not (tmp_path / "run").exists()


def test_an_unknown_hyperparameter_of_a_config_file_or_sweep_names_hyper_too():
    from vlmsafe_wrappers.runner.config import TrainConfig, resolve_train_config

    with pytest.raises(ValueError, match=r"hyper \(--hyper\): method 'ppolag' has no hyperparameters \['nosuch'\]; "
                                         r"it has \['cost_limit'"):
        resolve_train_config({"method": "ppolag", "env": "CartPole-v1", "hyper": {"nosuch": 1}}, where="sweep")
    with pytest.raises(ValueError, match=r"--hyper"):
        TrainConfig(method="ppolag", env="CartPole-v1", hyper={"nosuch": 1})


def test_an_unknown_key_in_algo_kwargs_names_that_flag(tmp_path):
    line = one_line_error(vlmsafe("train", "--method", "ppo", "--env", "CartPole-v1", "--algo-kwargs",
                                  '{"target_kll": 0.02}', "--out", str(tmp_path / "run")), "train")
    assert "error: --algo-kwargs: unknown key 'target_kll'" in line and "'target_kl'" in line, line
    assert "flags:" not in line, line


# ----------------------------------------------------------------------------- 2. binary --config / sweep file


def test_a_binary_config_file_is_named_and_said_not_to_be_text(tmp_path):
    bad = tmp_path / "train.yaml"
    bad.write_bytes(GARBAGE)
    line = one_line_error(vlmsafe("train", "--config", str(bad), "--out", str(tmp_path / "run")), "train")
    assert f"{bad} is not a YAML file: it is not UTF-8 text" in line, line
    assert "codec can't decode" not in line


def test_a_binary_sweep_file_is_named_and_said_not_to_be_text(tmp_path):
    from vlmsafe_wrappers.runner.sweep import SweepConfig

    bad = tmp_path / "sweep.yaml"
    bad.write_bytes(GARBAGE)
    with pytest.raises(ValueError, match=rf"^{bad} is not a YAML file: it is not UTF-8 text \(byte 0 of"):
        SweepConfig.load(bad)


# ----------------------------------------------------------------------------- 3. config.json without train_config


@pytest.fixture
def run_without_train_config(tmp_path) -> Path:
    run = tmp_path / "run"
    shutil.copytree(RUN, run)
    config = json.loads((run / "config.json").read_text())
    del config["train_config"]
    (run / "config.json").write_text(json.dumps(config))
    return run


def test_a_config_without_train_config_is_a_state_file_error_naming_the_file(run_without_train_config):
    from vlmsafe_wrappers.fileio import StateFileError
    from vlmsafe_wrappers.runner.training import eval_env_factory, load_policy

    run = run_without_train_config
    for call in (load_policy, eval_env_factory):
        with pytest.raises(StateFileError, match=rf"{run / 'config.json'} .*has no 'train_config'"):
            call(run)
    (run / "config.json").write_text(json.dumps({"train_config": [1, 2]}))
    with pytest.raises(StateFileError, match=r"'train_config' must be a JSON object.*got list"):
        load_policy(run)
    (run / "config.json").write_text("[1, 2]")
    with pytest.raises(StateFileError, match=r"must hold a JSON object, got list"):
        load_policy(run)


def test_eval_and_resume_of_a_config_without_train_config_say_so(run_without_train_config):
    run = run_without_train_config
    line = one_line_error(vlmsafe("eval", str(run)), "eval")
    assert f"{run / 'config.json'}" in line and "has no 'train_config'" in line, line
    line = one_line_error(vlmsafe("train", "--resume", "--out", str(run)), "train")
    assert f"{run / 'config.json'}" in line and "has no 'train_config'" in line, line


# ----------------------------------------------------------------------------- 4. a failed start leaves no folder


def test_a_failed_train_into_a_new_folder_removes_the_folder_it_made(tmp_path):
    out = tmp_path / "new" / "run"
    line = one_line_error(vlmsafe("train", "--method", "vlmppolag", "--env", "vlmsafe/CarReach-v0", "--timesteps",
                                  "64", "--n-steps", "64", "--out", str(out)), "train")
    assert "CLIP weights 'openai'" in line, line  # HF_HUB_OFFLINE: the weights cannot be loaded
    assert not (tmp_path / "new").exists(), list((tmp_path / "new").rglob("*"))


def test_a_failed_train_leaves_a_folder_that_existed_before(tmp_path, monkeypatch):
    from vlmsafe_wrappers.runner import training
    from vlmsafe_wrappers.runner.config import TrainConfig

    def fails(*args, **kwargs):
        raise ValueError("the env failed to build")

    monkeypatch.setattr(training, "_train", fails)
    cfg = TrainConfig(method="ppo", env="CartPole-v1", timesteps=64, n_steps=64)
    existing = tmp_path / "existing"
    existing.mkdir()
    with pytest.raises(ValueError, match="failed to build"):
        training.train(cfg, existing)
    assert existing.is_dir()
    fresh = tmp_path / "fresh"
    with pytest.raises(ValueError, match="failed to build"):
        training.train(cfg, fresh)
    assert not fresh.exists() and tmp_path.is_dir()

    def writes_then_fails(cfg, run, *args, **kwargs):
        (run.root / "seeds.json").write_text("{}")
        raise ValueError("the env failed to build")

    monkeypatch.setattr(training, "_train", writes_then_fails)
    with pytest.raises(ValueError, match="failed to build"):
        training.train(cfg, fresh)
    assert (fresh / "seeds.json").is_file()  # it wrote something: kept for the resume to read


# ----------------------------------------------------------------------------- 5. demo deletes only its own output


def test_demo_refuses_to_delete_a_folder_that_is_not_a_demo_output(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious\n")
    line = one_line_error(vlmsafe("demo", "--scorer", "oracle", "--out", str(out)), "demo")
    assert f"--out {out}" in line and "not a previous demo's output" in line, line
    assert (out / "thesis.tex").read_text() == "precious\n"


def test_demo_may_replace_an_empty_folder_or_its_own_output(tmp_path):
    from vlmsafe_wrappers.cli.demo import DEMO_MARKER, _refuse_foreign_out

    (tmp_path / "empty").mkdir()
    _refuse_foreign_out(tmp_path / "empty")
    _refuse_foreign_out(tmp_path / "missing")
    (tmp_path / "old-demo").mkdir()
    (tmp_path / "old-demo" / "model.zip").write_bytes(b"x")
    (tmp_path / "old-demo" / DEMO_MARKER).write_text("")
    _refuse_foreign_out(tmp_path / "old-demo")


# ----------------------------------------------------------------------------- 6. --worker-timeout, with or without --subproc
# (issue 34: envs run in this process are watched with the same timeout; tests/test_env_watchdog.py)


def test_worker_timeout_with_or_without_subproc_is_accepted():
    from vlmsafe_wrappers.cli.main import build_parser
    from vlmsafe_wrappers.runner.config import train_config_from_args

    def config(*argv):
        return train_config_from_args(build_parser().parse_args(["train", "--out", "unused", "--method", "ppo",
                                                                  "--env", "CartPole-v1", *argv]))

    assert config().worker_timeout == 60.0  # the default, without --subproc
    assert config("--subproc", "--worker-timeout", "5").worker_timeout == 5.0
    assert config("--worker-timeout", "5").worker_timeout == 5.0  # the in-process envs' watchdog
    assert config("--worker-timeout", "none").worker_timeout is None


# ----------------------------------------------------------------------------- 7. one table of optional modules


def test_the_error_handler_and_require_read_one_table():
    from vlmsafe_wrappers import _optional
    from vlmsafe_wrappers.cli import errors

    assert errors.OPTIONAL_MODULES is _optional.OPTIONAL_MODULES
    assert _optional.EXTRAS == {extra for _, extra in _optional.OPTIONAL_MODULES.values()}
    for module, (_, extra) in _optional.OPTIONAL_MODULES.items():
        assert errors.install_hint(module) == _optional.install_command(extra)
