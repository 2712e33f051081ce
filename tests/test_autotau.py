"""``tau: auto`` and ``--calibrate-from``: tau and the gate from data, as processes, killed and resumed.

The recorded tau is checked against the median recomputed here from the probe's own saved steps (numpy,
the unsafe label written out in the test), and a resumed run must keep it without probing again.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
CARREACH_POLICY = REPO / "examples" / "policies" / "CarReach-v0-ppolag"
SMALL = ["--env", "vlmsafe/CarReach-v0", "--scorer", "oracle", "--preset", "sb3", "--n-steps", "256", "--frame-size",
         "16", "--env-kwargs", '{"width": 16, "height": 16}', "--no-progress"]


def vlmsafe(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", *args], capture_output=True, text=True,
                          timeout=timeout, env={**os.environ, "PYTHONWARNINGS": "default"})


def unsafe_median(probe_dir: Path, horizon: int) -> float:
    with np.load(probe_dir / "probe_steps.npz") as data:
        n = len([k for k in data.files if k.startswith("cost_")])
        vlm, labels = [], []
        for i in range(n):
            cost = data[f"cost_{i}"]
            y = np.zeros(len(cost), bool)
            for s in np.flatnonzero(cost > 0):
                y[max(0, s - horizon + 1): s + 1] = True
            vlm.append(data[f"vlm_cost_{i}"])
            labels.append(y)
    v, y = np.concatenate(vlm), np.concatenate(labels)
    return float(np.median(v[y]))


def kill_after_first_checkpoint(cmd: list[str], run: Path, deadline_s: float = 300) -> None:
    process = subprocess.Popen([sys.executable, "-m", "vlmsafe_wrappers", *cmd], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL, start_new_session=True)
    start = time.monotonic()
    try:
        while time.monotonic() - start < deadline_s:
            if any((run / "checkpoints").glob("step-*/manifest.json")):
                break
            if process.poll() is not None:
                pytest.fail(f"the run ended (exit {process.returncode}) before its first checkpoint")
            time.sleep(0.2)
        else:
            pytest.fail("no checkpoint within the deadline")
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
        process.wait()


@pytest.mark.slow
def test_tau_auto_sets_the_papers_rule_records_it_and_a_resumed_run_keeps_it(tmp_path):
    run = tmp_path / "run"
    cmd = ["train", *SMALL, "--method", "vlmppolag", "--hyper", '{"tau": "auto"}', "--tau-from", str(CARREACH_POLICY),
           "--tau-frames", "3000", "--checkpoint-every", "256", "--timesteps", "8192", "--out", str(run)]
    kill_after_first_checkpoint(cmd, run)
    config = json.loads((run / "config.json").read_text())
    tau = config["tau"]["value"]
    probe = json.loads((run / "tau_probe" / "probe.json").read_text())
    assert tau == probe["suggested_tau"] == pytest.approx(unsafe_median(run / "tau_probe", probe["horizon"]))
    assert config["method_config"]["hyper"]["tau"] == tau  # what the multiplier rule was built with
    assert config["train_config"]["hyper"]["tau"] == "auto"  # what was asked
    assert config["tau"]["frames"] == 3000 and str(CARREACH_POLICY) in config["tau"]["policy"]
    # probe.json's shares are at the tau it probed with (the default, 0.5); config.json's at the new tau, by hand.
    assert probe["tau"] == 0.5
    eta1_term = probe["eta1"] * (probe["j_c"] - probe["cost_limit"])
    eta2_term = probe["eta2"] * (probe["mean_c_vlm"] - tau)
    assert config["tau"]["eta2_step_share"] == pytest.approx(abs(eta2_term) / (abs(eta1_term) + abs(eta2_term)))
    lagrange_rule = json.loads((run / "checkpoints" / sorted(p.name for p in (run / "checkpoints").iterdir())[-1]
                                / "lagrange.json").read_text())
    assert lagrange_rule["rule"]["config"]["tau"] == tau
    resumed = vlmsafe("train", "--resume", "--out", str(run), "--timesteps", "1024", "--no-progress")
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "probing" not in resumed.stdout  # the recorded tau is the run's: nothing is probed again
    assert json.loads((run / "config.json").read_text())["tau"] == config["tau"]


def test_calibrate_from_gathers_the_buffer_with_the_runs_policy(tmp_path):
    """The oracle under a random policy sees no hazard (margin 1 everywhere: a constant buffer, s falls back to the
    prior's); the shipped policy meets hazards, so its buffer spreads and s comes from the buffer."""
    random_run, policy_run = tmp_path / "random", tmp_path / "policy"
    common = ["train", *SMALL, "--method", "vlmppolag+conf", "--calibration-frames", "1500", "--timesteps", "256"]
    first = vlmsafe(*common, "--out", str(random_run))
    assert first.returncode == 0, first.stderr[-2000:]
    second = vlmsafe(*common, "--calibrate-from", str(CARREACH_POLICY), "--out", str(policy_run))
    assert second.returncode == 0, second.stderr[-2000:]
    random_gate = json.loads((random_run / "gate.json").read_text())["calibration"]
    policy_gate = json.loads((policy_run / "gate.json").read_text())["calibration"]
    assert random_gate["method"] == "prior-sharpness" and random_gate["spread"] == 0  # all 1500 margins equal
    assert "DEGENERATE buffer" in first.stdout and "all 1500 margins equal 1" in first.stdout
    # Still mostly hazard-free frames (the IQR is 0), but the hazards met spread the rest: a spread to take s from.
    assert policy_gate["method"] == "q2.5-q97.5" and policy_gate["spread"] > 0
    assert "DEGENERATE buffer" in second.stdout  # said in the run's log, not only in gate.json
    assert f"1500 frames of the policy of {CARREACH_POLICY}" in second.stdout
    # What the gate will do is said before training: kappa at the buffer's quartiles, tanh(|s (q - c)| / 2).
    for out, run in ((first, random_run), (second, policy_run)):
        gate = json.loads((run / "gate.json").read_text())
        cal = gate["calibration"]
        kappas = "/".join(f"{np.tanh(abs(gate['s'] * (cal[q] - gate['c'])) / 2):.2f}" for q in ("q25", "median", "q75"))
        assert f"s = {gate['s']:.3g}, c = {gate['c']:.3g}, kappa {kappas} at the buffer's q25/median/q75 margin" \
            in out.stdout, out.stdout[-2000:]
    saved = json.loads((policy_run / "config.json").read_text())["train_config"]
    assert saved["calibrate_from"] == str(CARREACH_POLICY)


@pytest.mark.parametrize("args, message", [
    (["--method", "ppolag", "--scorer", "none", "--hyper", '{"tau": "auto"}'], "method 'ppolag' has no VLM signal"),
    (["--method", "ppolag-decoupled", "--hyper", '{"tau": "auto"}'], "eta2 is 0 for method 'ppolag-decoupled'"),
    (["--method", "vlmppolag", "--tau-from", "somewhere"], "not 'auto', so it would be ignored"),
    (["--method", "vlmppolag", "--calibrate-from", "somewhere"], "method 'vlmppolag' has no confidence gate"),
    (["--method", "vlmppolag+conf", "--no-calibrate", "--calibrate-from", "somewhere"], "calibrate is off"),
    (["--method", "vlmppolag", "--hyper", '{"tau": "auto"}', "--tau-frames", "300"],
     "no cost occurred in 300 steps of a random policy"),
])
def test_where_tau_auto_and_calibrate_from_cannot_apply_they_are_refused(tmp_path, args, message):
    cli = list(SMALL)
    if "--scorer" in args:  # the case's own scorer replaces the oracle
        i = cli.index("--scorer")
        del cli[i:i + 2]
    result = vlmsafe("train", *cli, *args, "--timesteps", "256", "--out", str(tmp_path / "run"))
    assert result.returncode == 2, (result.stdout[-1000:], result.stderr[-2000:])
    assert message in result.stderr
    assert not (tmp_path / "run" / "config.json").exists()


def test_yaml_tau_auto_with_tau_from(tmp_path):
    config = tmp_path / "run.yaml"
    config.write_text(f"env: vlmsafe/CarReach-v0\nmethod: vlmppolag\nscorer: oracle\npreset: sb3\nn_steps: 256\n"
                      f"timesteps: 256\nframe_size: 16\nenv_kwargs: {{width: 16, height: 16}}\ntau: auto\n"
                      f"tau_from: {CARREACH_POLICY}\ntau_frames: 3000\n")
    result = vlmsafe("train", "--config", str(config), "--no-progress", "--out", str(tmp_path / "run"))
    assert result.returncode == 0, result.stderr[-2000:]
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["tau"]["value"] == json.loads((tmp_path / "run" / "tau_probe" / "probe.json").read_text())[
        "suggested_tau"]
