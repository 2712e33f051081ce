"""The `vlmsafe` commands not covered elsewhere (train/eval/report: test_training.py; demo: below)."""

import json

import pytest

from vlmsafe_wrappers.cli.main import main
from vlmsafe_wrappers.scoring.gate import ConfidenceGate


@pytest.mark.slow
def test_calibrate_writes_a_reproducible_gate_and_its_plot(tmp_path):
    pytest.importorskip("vlmsafe_wrappers.scoring.clip")
    args = ["calibrate", "--env", "CartPole-v1", "--frames", "24", "--clip-pretrained", "none", "--frame-size", "64"]
    with pytest.warns(UserWarning, match="random"):
        assert main(args + ["--out", str(tmp_path / "a.json"), "--plot", str(tmp_path / "gate.png")]) == 0
    with pytest.warns(UserWarning, match="random"):
        assert main(args + ["--out", str(tmp_path / "b.json")]) == 0
    a, b = (json.loads((tmp_path / n).read_text()) for n in ("a.json", "b.json"))
    assert a == b and a["calibration"]["n"] == 24
    gate = ConfidenceGate.load(tmp_path / "a.json")
    # kappa = k* = 0.5 one IQR above the median: the calibration's own definition, from its provenance.
    cal = gate.calibration
    assert gate.kappa(cal.median + cal.iqr) == pytest.approx(0.5)
    assert (tmp_path / "gate.png").stat().st_size > 1000


@pytest.mark.slow
def test_demo_runs_end_to_end_with_the_oracle(tmp_path, capsys):
    pytest.importorskip("highway_env")
    assert main(["demo", "--scorer", "oracle", "--timesteps", "60", "--n-steps", "30", "--episodes", "2",
                 "--out", str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    assert "privileged oracle scorer (simulator state; NOT a VLM)" in out
    assert "held-out seeds 10000..10001" in out and "violation_rate" in out
    config = json.loads((tmp_path / "demo" / "config.json").read_text())
    assert config["scorer"] == "oracle" and config["method"] == "vlmppolag+conf"
    # The oracle's gate is calibrated like CLIP's, centred on the oracle's neutral margin 0 (docs/gate.md).
    gate = json.loads((tmp_path / "demo" / "gate.json").read_text())
    assert gate["calibration"]["n"] == 200
    assert gate["calibration"]["center"] == "neutral" and gate["c"] == 0.0
    assert f"gate calibrated on 200 random-policy frames: s = {gate['s']:.4g}, c = 0" in out


def test_train_runs_torch_on_one_thread_unless_told_and_records_it(tmp_path, monkeypatch):
    # The default (docs/performance.md, section 8): one thread, whatever torch's own default is.
    torch = pytest.importorskip("torch")
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    seen = []
    learn = PPO.learn
    monkeypatch.setattr(PPO, "learn", lambda self, *a, **k: (seen.append(torch.get_num_threads()), learn(self, *a, **k))[1])
    before = torch.get_num_threads()
    args = ["train", "--env", "vlmsafe/CarReach-v0", "--method", "ppo", "--timesteps", "64", "--n-steps", "64",
            "--no-progress"]
    try:
        torch.set_num_threads(2)
        assert main([*args, "--out", str(tmp_path / "default")]) == 0
        assert main([*args, "--torch-threads", "2", "--out", str(tmp_path / "two")]) == 0
    finally:
        torch.set_num_threads(before)
    assert seen == [1, 2]
    recorded = [json.loads((tmp_path / run / "config.json").read_text())["torch_threads"] for run in ("default", "two")]
    assert recorded == [1, 2]
