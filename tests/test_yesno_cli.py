"""The yes/no VLM scorer through the runner: ``vlmsafe train / calibrate / eval --scorer yesno --vlm-model``.

A tiny random Qwen2-VL written by ``build_tiny_qwen2vl`` stands in for a real checkpoint (the model
hub is not reachable here); its scores mean nothing, so these tests check the wiring, not learning.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("transformers")
pytest.importorskip("stable_baselines3")

from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402

ENV = "vlmsafe/CarReach-v0"
SMALL_ENV = json.dumps({"max_episode_steps": 20, "width": 32, "height": 32})


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    from vlmsafe_wrappers.scoring.yesno import build_tiny_qwen2vl

    return build_tiny_qwen2vl(tmp_path_factory.mktemp("tiny-qwen2vl"))


def _cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1", "HF_HUB_OFFLINE": "1"}
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_the_yesno_scorer_needs_its_model_and_a_method_it_can_serve():
    with pytest.raises(ValueError, match=r"give the model with vlm_model \(--vlm-model\)"):
        TrainConfig(env=ENV, method="vlmppolag+conf", scorer="yesno")
    with pytest.raises(ValueError, match="needs CLIP's embeddings"):
        TrainConfig(env=ENV, method="ppo-clg", scorer="yesno", vlm_model="some/model")
    with pytest.raises(ValueError, match="would be ignored"):
        TrainConfig(env=ENV, method="vlmppolag+conf", scorer="oracle", vlm_model="some/model")
    cfg = TrainConfig(env=ENV, method="vlmppolag+conf", scorer="yesno", vlm_model="some/model", vlm_dtype="bf16")
    assert (cfg.vlm_model, cfg.vlm_dtype, cfg.calibrate) == ("some/model", "bf16", True)


@pytest.mark.slow
def test_train_calibrate_and_diagnose_with_the_tiny_chat_vlm(tmp_path, tiny_dir):
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate, LogRatioGate

    out = tmp_path / "run"
    proc = _cli("train", "--env", ENV, "--env-kwargs", SMALL_ENV, "--method", "vlmppolag+conf", "--scorer", "yesno",
                "--vlm-model", str(tiny_dir), "--frame-size", "32", "--calibration-frames", "16", "--timesteps", "64",
                "--n-steps", "32", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr
    config = json.loads((out / "config.json").read_text())
    assert config["scorer"] == "yesno" and config["vlm_model"] == str(tiny_dir)
    assert config["train_config"]["vlm_model"] == str(tiny_dir) and config["train_config"]["calibrate"] is True
    # vlmppolag+conf's gate for this backbone is the log-ratio one (kappa = |2r/(r+c) - 1| at its prior)
    gate = ConfidenceGate.load(out / "gate.json")
    assert isinstance(gate, LogRatioGate) and gate.calibration.n == 16
    rows = (out / "progress.csv").read_text().splitlines()
    assert len(rows) == 3 and "vlm/cost_mean" in rows[0]

    gate_file = tmp_path / "gate.json"
    proc = _cli("calibrate", "--env", ENV, "--scorer", "yesno", "--vlm-model", str(tiny_dir), "--frames", "16",
                "--frame-size", "32", "--out", str(gate_file))
    assert proc.returncode == 0, proc.stderr
    assert isinstance(ConfidenceGate.load(gate_file), LogRatioGate)

    proc = _cli("eval", str(out), "--seeds", "10000:10002", "--diagnostics", "--no-progress")
    assert proc.returncode == 0, proc.stderr
    assert "danger signal (yesno)" in proc.stdout


def test_a_missing_model_directory_is_one_line_naming_it(tmp_path):
    missing = tmp_path / "no-such-model"
    proc = _cli("train", "--env", ENV, "--method", "vlmppolag+conf", "--scorer", "yesno", "--vlm-model", str(missing),
                "--timesteps", "64", "--n-steps", "32", "--out", str(tmp_path / "run"), "--no-progress")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("vlmsafe train: error:") and str(missing) in proc.stderr
