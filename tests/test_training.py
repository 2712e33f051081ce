"""The training builder and `vlmsafe train/eval/report` on real envs and SB3's real PPO (tiny runs)."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("highway_env")

from vlmsafe_wrappers.cli.main import main  # noqa: E402
from vlmsafe_wrappers.lagrange import AnticipatoryLagrange, PIDLagrange, VLGLagrange  # noqa: E402
from vlmsafe_wrappers.runner.methods import METHODS, get_method  # noqa: E402
from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402
from vlmsafe_wrappers.runner.training import build_training, make_rule, train


def test_every_method_maps_to_its_rule_and_hyperparameters():
    assert set(METHODS) >= {"ppo", "ppolag", "cppopid", "ppo-clg", "ppolag-decoupled", "vlmppolag",
                            "vlmppolag+conf", "coupled", "vlg", "decoupled", "decoupled+conf", "two-multiplier"}
    rule = make_rule(get_method("vlmppolag+conf"))
    assert isinstance(rule, AnticipatoryLagrange)
    assert (rule.cost_limit, rule.eta1, rule.eta2, rule.tau, rule.value) == (25.0, 0.035, 0.01, 0.5, 0.001)
    assert make_rule(get_method("ppolag")).eta2 == 0.0  # PPO-Lagrangian exactly
    assert isinstance(make_rule(get_method("cppopid")), PIDLagrange)
    assert isinstance(make_rule(get_method("vlg")), VLGLagrange)
    plain = make_rule(get_method("ppo"))  # measures cost, never penalizes
    assert plain.update(1000.0, None) == 0.0
    assert get_method("coupled").cost_key == "shaped_cost" and get_method("vlmppolag").cost_key == "cost"
    assert get_method("ppo-clg").scoring == "coupled" and get_method("vlmppolag").scoring == "decoupled"


@pytest.mark.parametrize("kwargs, match", [
    ({"method": "ppolag", "scorer": "clip"}, "uses no VLM"),
    ({"method": "vlmppolag", "scorer": "none"}, "uses a VLM signal"),
    ({"method": "ppo-clg", "scorer": "oracle"}, "coupled-softmax"),
    ({"method": "nope"}, "unknown method"),
    ({"method": "ppolag", "hyper": {"eta9": 1}}, "no hyperparameters"),
    ({"method": "ppolag", "steps_per_epoch": 100, "n_envs": 3}, "multiple of n_envs"),
])
def test_bad_configs_fail_before_anything_is_built(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig(**kwargs)


def test_vlm_stack_is_composed_with_vector_scoring_and_shaping():
    from vlmsafe_wrappers.sb3 import VecVLMScore, VecVLMShaping

    cfg = TrainConfig(env="highway-fast-v0", method="vlmppolag+conf", timesteps=64, steps_per_epoch=32, n_envs=2,
                      clip_pretrained=None, frame_size=64, calibration_frames=16)  # calibrated by default: a small buffer
    with pytest.warns(UserWarning, match="random"):
        t = build_training(cfg, progress=False)
    assert isinstance(t.venv, VecVLMShaping) and isinstance(t.venv.venv, VecVLMScore)
    # The gate weights the reward shaping; the eta2 term reads mean c_vlm, as Eq. 3 writes it (0.2).
    assert t.venv.gated and t.callback.vlm_cost == "mean" and t.scorer.mode == "decoupled"
    # Each worker resets from its own slice of the training pool: env 0 from 0, 2, 4...; env 1 from 1, 3, ...
    seeds = [e.get_wrapper_attr("seeds")[:3] for e in t.venv.venv.venv.envs]
    assert seeds == [(0, 2, 4), (1, 3, 5)]
    t.venv.close()


@pytest.mark.slow
def test_train_eval_report_and_resume_through_the_cli(tmp_path, capsys):
    run = tmp_path / "ppolag-0"
    args = ["train", "--env", "highway-fast-v0", "--method", "ppolag", "--timesteps", "64", "--n-steps", "32",
            "--cost-limit", "0.5", "--out", str(run), "--no-progress"]
    assert main(args) == 0
    for name in ("config.json", "seeds.json", "model.zip", "lagrange.json", "progress.csv"):
        assert (run / name).is_file(), name
    assert list(run.glob("**/events.out.tfevents*")), "TensorBoard events next to the CSV"
    config = json.loads((run / "config.json").read_text())
    assert config["method"] == "ppolag" and config["cost_limit"] == 0.5
    lam = json.loads((run / "lagrange.json").read_text())["rule"]["state"]["lambda"]
    # Two rollouts of 32 steps: lambda follows max(0, lambda + 0.035 (J_C - 0.5)), J_C from the logged means.
    import csv

    rows = list(csv.DictReader(open(run / "progress.csv")))
    expected = 0.001
    for row in rows:
        if row["safety/ep_cost_mean"]:
            expected = max(0.0, expected + 0.035 * (float(row["safety/ep_cost_mean"]) - 0.5))
        assert float(row["safety/lambda"]) == pytest.approx(expected)
    assert lam == pytest.approx(expected)

    capsys.readouterr()
    assert main(args) == 2  # a user's mistake: one line on stderr (vlmsafe_wrappers.cli.errors)
    assert "already holds a run" in capsys.readouterr().err
    # --timesteps is the run's total: resuming with 128 trains 64 more steps from the saved lambda.
    assert main([a if a != "64" else "128" for a in args] + ["--resume"]) == 0
    rows = list(csv.DictReader(open(run / "progress.csv")))
    assert len(rows) == 4
    for row in rows[2:]:
        if row["safety/ep_cost_mean"]:
            expected = max(0.0, expected + 0.035 * (float(row["safety/ep_cost_mean"]) - 0.5))
        assert float(row["safety/lambda"]) == pytest.approx(expected)

    assert main(["eval", str(run), "--seeds", "10000:10003", "--no-progress"]) == 0
    records = json.loads((run / "eval" / "records.json").read_text())
    assert [r["seed"] for r in records] == [10000, 10001, 10002]
    capsys.readouterr()
    assert main(["eval", str(run), "--seeds", "5:8", "--no-progress"]) == 2
    assert "training seeds" in capsys.readouterr().err
    assert main(["report", str(run), "--out", str(tmp_path / "report"), "--resamples", "200"]) == 0
    assert "| ppolag | 1 | 3 |" in (tmp_path / "report" / "report.md").read_text()


def test_every_reset_seed_comes_from_the_workers_pools():
    # SB3's seed=7 would reset env i with 7 + i; the pools are 100.. and must win.
    cfg = TrainConfig(env="highway-fast-v0", method="ppolag", timesteps=64, steps_per_epoch=32, n_envs=2, seed=7,
                      train_seeds=list(range(100, 110)))
    t = build_training(cfg, progress=False)
    t.venv.reset()
    assert [info["reset_seed"] for info in t.venv.reset_infos] == [100, 101]
    t.venv.close()


def test_calibrate_needs_a_gated_method():
    with pytest.raises(ValueError, match="no confidence gate"):
        TrainConfig(method="vlmppolag", calibrate=True, clip_pretrained=None)


def test_a2c_writes_one_progress_row_per_update_as_ppo_does(tmp_path):
    """SB3's A2C logs once per 100 updates by default; a run of the toolkit logs each multiplier update."""
    import csv

    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import train

    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="ppolag", algo="a2c", n_steps=5, timesteps=200,
                      env_kwargs={"width": 16, "height": 16}, checkpoint_every=100)
    train(cfg, tmp_path / "run", progress_bar=False)
    with open(tmp_path / "run" / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(float(r["time/total_timesteps"])) for r in rows] == list(range(5, 201, 5))
    assert all(r["safety/lambda"] != "" for r in rows)
