"""Hyperparameters are validated where they enter, and flags mean what they mean in SB3 (issues 19 and 18).

Each silent case of issue 19 is refused with a message that names the config key, its flag and
the valid range; the ranges are SB3's (its docs and asserts), checked at their boundaries too.
Issue 18: ``--n-steps`` counts per env as SB3's ``n_steps`` (``--steps-per-epoch`` is the total),
``--method`` picks its algorithm, and PPOLag without a multiplier source says so.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("yaml")

from vlmsafe_wrappers.runner.config import (  # noqa: E402
    TrainConfig, load_yaml, resolve_train_config, train_block, train_config_from_args,
)

ROOT = Path(__file__).resolve().parents[1]
CARREACH = "vlmsafe/CarReach-v0"


def _ppo(**algo_kwargs):
    return TrainConfig(env="CartPole-v1", method="ppo", timesteps=4096, n_steps=64, algo_kwargs=algo_kwargs)


# (what, how the config is made, the message: key, flag, range, the value)
SILENT_CASES = [
    ("learning rate 0", lambda: _ppo(learning_rate=0), r"learning_rate \(--learning-rate\) must be a number > 0, got 0"),
    ("learning rate < 0", lambda: _ppo(learning_rate=-3e-4), r"learning_rate \(--learning-rate\) must be a number > 0"),
    ("gamma 1.5", lambda: _ppo(gamma=1.5), r"gamma \(--gamma\) must be in \[0, 1\], got 1.5"),
    ("gamma -0.1", lambda: _ppo(gamma=-0.1), r"gamma \(--gamma\) must be in \[0, 1\], got -0.1"),
    ("gamma 1.5 in a train block", lambda: resolve_train_config({"preset": "paper", "method": "ppolag", "gamma": 1.5}),
     r"gamma \(--gamma\) must be in \[0, 1\], got 1.5"),
    ("gae_lambda 2", lambda: _ppo(gae_lambda=2), r"gae_lambda \(--gae-lambda\) must be in \[0, 1\], got 2"),
    ("clip_range -0.2", lambda: _ppo(clip_range=-0.2), r"clip_range \(--clip-range\) must be a number > 0, got -0.2"),
    ("max_grad_norm -1", lambda: _ppo(max_grad_norm=-1), r"max_grad_norm \(--max-grad-norm\) must be a number > 0"),
    # SB3 ends n_epochs 0 in an UnboundLocalError inside train()
    ("n_epochs 0", lambda: _ppo(n_epochs=0), r"n_epochs \(--n-epochs\) must be an integer >= 1, got 0"),
    ("ent_coef -0.01", lambda: _ppo(ent_coef=-0.01), r"ent_coef \(--ent-coef\) must be a number >= 0"),
    ("vf_coef -1", lambda: _ppo(vf_coef=-1.0), r"vf_coef \(--vf-coef\) must be a number >= 0"),
    ("target_kl 0", lambda: _ppo(target_kl=0.0), r"target_kl \(in --algo-kwargs\) must be a number > 0, or None"),
    ("clip_range_vf -1", lambda: _ppo(clip_range_vf=-1.0), r"clip_range_vf \(in --algo-kwargs\) must be a number > 0"),
    ("normalize_advantage 'yes'", lambda: _ppo(normalize_advantage="yes"), r"normalize_advantage .* true or false"),
    # SB3 asserts batch_size > 1 with normalized advantages, and warns of a truncated batch above the rollout
    ("batch 1, normalized", lambda: _ppo(batch_size=1), r"batch_size \(--batch-size\) must be > 1 while normalize_adv"),
    ("batch > rollout", lambda: _ppo(batch_size=128),
     r"batch_size \(--batch-size\) must be at most the rollout, steps_per_epoch \(--steps-per-epoch\) = n_steps 64 x "
     r"n_envs 1 = 64, got 128"),
    ("critic_lr 0", lambda: TrainConfig(env="CartPole-v1", method="ppo", critic_lr=0.0),
     r"critic_lr \(--critic-lr\) must be a number > 0, got 0.0"),
    ("sac tau 0", lambda: TrainConfig(env="Pendulum-v1", method="ppolag", algo="sac", algo_kwargs={"tau": 0.0}),
     r"tau \(in --algo-kwargs\) must be in \(0, 1\]"),
    ("sac ent_coef 'auto_x'", lambda: TrainConfig(env="Pendulum-v1", method="ppolag", algo="sac",
                                                  algo_kwargs={"ent_coef": "auto_x"}),
     r"ent_coef \(--ent-coef\) must be a number > 0, 'auto', or 'auto_<initial value>'"),
    ("td3 policy_delay 0", lambda: TrainConfig(env="Pendulum-v1", method="ppolag", algo="td3",
                                               algo_kwargs={"policy_delay": 0}),
     r"policy_delay \(in --algo-kwargs\) must be an integer >= 1, got 0"),
    ("CPO line search 1.5", lambda: TrainConfig(env="CartPole-v1", method="cpo", n_steps=64, timesteps=64,
                                                algo_kwargs={"line_search_shrinking_factor": 1.5}),
     r"line_search_shrinking_factor \(in --algo-kwargs\) must be in \(0, 1\)"),
    ("CPO target_kl None", lambda: TrainConfig(env="CartPole-v1", method="cpo", n_steps=64, timesteps=64,
                                               algo_kwargs={"target_kl": None}),
     r"target_kl \(in --algo-kwargs\) must be a number > 0 \(the trust region"),
    # TrainConfig's own fields, also where the method renders nothing
    ("frame_size 0", lambda: TrainConfig(method="ppolag", frame_size=0),
     r"frame_size \(--frame-size\) must be a positive integer, got 0"),
    ("frame_size -32", lambda: TrainConfig(method="ppolag", frame_size=-32),
     r"frame_size \(--frame-size\) must be a positive integer, got -32"),
    ("frame_every 0", lambda: TrainConfig(method="ppolag", frame_every=0),
     r"frame_every \(--frame-every\) must be a positive integer, got 0"),
    ("frame_every -2", lambda: TrainConfig(method="ppolag", frame_every=-2),
     r"frame_every \(--frame-every\) must be a positive integer, got -2"),
    ("n_envs 0", lambda: TrainConfig(method="ppolag", n_envs=0), r"n_envs \(--n-envs\) must be a positive integer"),
    ("seed -1", lambda: TrainConfig(method="ppolag", seed=-1), r"seed \(--seed\) must be an integer >= 0"),
    ("cost_limit 0", lambda: TrainConfig(method="ppolag", cost_limit=0.0), r"cost_limit \(--cost-limit\) must be"),
    # SB3 trains a whole rollout whatever timesteps says
    ("timesteps 10, n_steps 50", lambda: TrainConfig(env="CartPole-v1", method="ppo", timesteps=10, n_steps=50),
     r"timesteps \(--timesteps\) = 10 is less than one rollout, steps_per_epoch \(--steps-per-epoch\) = n_steps 50 x "
     r"n_envs 1 = 50: PPO collects whole rollouts, so it would train 50 steps"),
    ("n_steps and steps_per_epoch disagree", lambda: TrainConfig(method="ppolag", n_envs=2, n_steps=50,
                                                                   steps_per_epoch=50),
     r"n_steps \(--n-steps\) = 50 per env x n_envs \(--n-envs\) = 2 is 100 steps per rollout, but steps_per_epoch "
     r"\(--steps-per-epoch\) = 50"),
    ("steps_per_epoch not a multiple of n_envs", lambda: TrainConfig(method="ppolag", n_envs=3, steps_per_epoch=100),
     r"steps_per_epoch \(--steps-per-epoch\) = 100 must be a multiple of n_envs \(--n-envs\) = 3"),
    # the method's hyperparameters
    ("kappa_star 1.5", lambda: TrainConfig(method="vlmppolag+conf", scorer="oracle", calibrate=True,
                                           hyper={"kappa_star": 1.5}),
     r"kappa_star \(in --hyper\) must be in \(0, 1\)"),
    ("kappa_star without calibrate", lambda: TrainConfig(method="vlmppolag+conf", scorer="oracle", calibrate=False,
                                                         hyper={"kappa_star": 0.7}),
     r"kappa_star \(in --hyper\) is the target of the gate's calibration and is only read with calibrate "
     r"\(--calibrate\)"),
    ("eta1 -0.1", lambda: TrainConfig(method="ppolag", hyper={"eta1": -0.1}), r"eta1 \(in --hyper\) must be a number >= 0"),
    ("tau 2", lambda: TrainConfig(method="vlmppolag", scorer="oracle", hyper={"tau": 2.0}),
     r"tau \(in --hyper\) must be in \[0, 1\]"),
    ("ema 1", lambda: TrainConfig(method="cppopid", hyper={"ema": 1.0}), r"ema \(in --hyper\) must be in \[0, 1\)"),
    ("d_delay 0", lambda: TrainConfig(method="cppopid", hyper={"d_delay": 0}), r"d_delay \(in --hyper\) must be an integ"),
    ("hyper not a mapping", lambda: TrainConfig(method="ppolag", hyper=[0.1]), r"hyper \(--hyper\) must be a mapping"),
]


@pytest.mark.parametrize("make, match", [case[1:] for case in SILENT_CASES], ids=[case[0] for case in SILENT_CASES])
def test_a_value_outside_its_range_is_refused_naming_flag_and_range(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_the_boundaries_of_each_range_are_accepted():
    # SB3 reads gamma = 0 or 1 and gae_lambda = 0 or 1 as it does any other value; the ranges are closed there.
    for gamma in (0.0, 1.0):
        assert _ppo(gamma=gamma, gae_lambda=gamma).algo_kwargs["gamma"] == gamma
    assert _ppo(ent_coef=0.0, vf_coef=0.0, target_kl=None, clip_range_vf=None, batch_size=64).algo_kwargs["batch_size"] == 64
    assert _ppo(batch_size=1, normalize_advantage=False).algo_kwargs["batch_size"] == 1
    assert TrainConfig(env="Pendulum-v1", method="ppolag", algo="sac",
                       algo_kwargs={"tau": 1.0, "ent_coef": "auto_0.1", "train_freq": [1, "episode"]}).algo == "sac"
    assert TrainConfig(method="vlmppolag+conf", scorer="oracle", calibrate=True, hyper={"kappa_star": 0.9}).calibrate
    # An off-policy run stops at timesteps: a rollout longer than the run is no overrun there.
    assert TrainConfig(env="Pendulum-v1", method="ppolag", algo="sac", timesteps=60, n_steps=100).timesteps == 60


def test_cpo_refuses_its_own_out_of_range_arguments_when_built_directly():
    import vlmsafe_wrappers as vw
    from vlmsafe_wrappers.algos.cpo import CPO

    env = vw.CostBudget(gym.make("CartPole-v1"), cost_limit=5.0, cost_fn=lambda obs, *_: 0.0)
    with pytest.raises(ValueError, match=r"CPO's line_search_shrinking_factor must be in \(0, 1\).*got 1.5"):
        CPO("MlpPolicy", env, line_search_shrinking_factor=1.5, n_steps=64, batch_size=64)
    with pytest.raises(ValueError, match=r"CPO's n_critic_updates must be an integer >= 1, got 0"):
        CPO("MlpPolicy", env, n_critic_updates=0, n_steps=64, batch_size=64)


def test_highway_config_keys_that_highway_env_does_not_know_are_refused():
    import highway_env  # noqa: F401
    import vlmsafe_wrappers.envs  # noqa: F401  (registers vlmsafe/*)
    from highway_env.envs.highway_env import HighwayEnvFast

    assert "vehicles_count" in HighwayEnvFast.default_config() and "vehicle_count" not in HighwayEnvFast.default_config()
    with pytest.raises(ValueError, match=r"config key 'vehicle_count' is not a setting of highway-env's "
                                         r"highway-fast-v0 .*did you mean 'vehicles_count'"):
        gym.make("vlmsafe/Highway-Easy-v0", config={"vehicle_count": 5})
    env = gym.make("vlmsafe/Highway-Easy-v0", config={"vehicles_count": 5})
    assert env.unwrapped.highway.config["vehicles_count"] == 5
    env.close()


def test_a_yaml_key_given_twice_is_refused_naming_key_line_and_file(tmp_path):
    path = tmp_path / "train.yaml"
    path.write_text("preset: paper\ngamma: 0.99\nmethod: ppolag\ngamma: 1.5\n", encoding="utf-8")
    with pytest.raises(ValueError, match=rf"{path}: key 'gamma' is given twice, on lines 2 and 4"):
        load_yaml(path)
    nested = tmp_path / "nested.yaml"
    nested.write_text("algo_kwargs:\n  n_epochs: 4\n  n_epochs: 5\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"key 'n_epochs' is given twice, on lines 2 and 3"):
        load_yaml(nested)
    # A merge key overrides on purpose and stays allowed.
    merged = tmp_path / "merge.yaml"
    merged.write_text("base: &b {gamma: 0.9}\ntrain:\n  <<: *b\n  gamma: 0.95\n", encoding="utf-8")
    assert load_yaml(merged)["train"] == {"gamma": 0.95}


def test_the_sweep_loader_refuses_a_duplicate_key_too(tmp_path):
    from vlmsafe_wrappers.runner.sweep import SweepConfig

    path = tmp_path / "sweep.yaml"
    path.write_text("envs: [CartPole-v1]\nmethods: [ppo]\nmethods: [ppolag]\n", encoding="utf-8")
    with pytest.raises(ValueError, match=r"key 'methods' is given twice, on lines 2 and 3"):
        SweepConfig.load(path)


def _train_args(*argv: str):
    from vlmsafe_wrappers.cli.main import build_parser

    return build_parser().parse_args(["train", "--out", "unused", *argv])


def test_flags_given_twice_through_algo_kwargs_are_refused():
    with pytest.raises(ValueError, match=r"--algo-kwargs: 'n_steps' is a setting of the toolkit.*use n_steps \(--n-steps\)"):
        train_config_from_args(_train_args("--method", "ppo", "--n-steps", "50", "--algo-kwargs", '{"n_steps": 10}'))
    with pytest.raises(ValueError, match=r"gamma is given twice, as --gamma and in --algo-kwargs"):
        train_config_from_args(_train_args("--method", "ppo", "--gamma", "0.9", "--algo-kwargs", '{"gamma": 0.8}'))
    with pytest.raises(ValueError, match=r"--algo-kwargs must be a JSON object"):
        train_config_from_args(_train_args("--method", "ppo", "--algo-kwargs", "[1, 2]"))


def test_the_diagnostics_threshold_is_checked_before_any_episode_runs(tmp_path):
    from vlmsafe_wrappers.cli import evaluate
    from vlmsafe_wrappers.cli.main import build_parser
    from vlmsafe_wrappers.runner.diagnose import check_threshold

    check_threshold(0.0), check_threshold(1.0), check_threshold(None)
    missing = str(tmp_path / "no-such-run")  # refused before the run is even read
    for argv, match in ((["--diagnostics", "--threshold", "5"],
                         r"threshold \(--threshold\) must be in \[0, 1\], the range of vlm_cost .*got 5.0"),
                        (["--threshold", "0.5"], "--threshold is the warning level of --diagnostics")):
        with pytest.raises(ValueError, match=match):
            evaluate.run(build_parser().parse_args(["eval", missing, *argv]))


def test_every_flag_a_message_names_is_a_flag_of_vlmsafe_train():
    from vlmsafe_wrappers.cli.main import build_parser
    from vlmsafe_wrappers.runner.algorithms import ALGO_FLAGS, option_place

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices["train"]
    flags = {s for a in sub._actions for s in a.option_strings}
    places = {option_place(f.name) for f in dataclasses.fields(TrainConfig)} | {option_place(k) for k in ALGO_FLAGS}
    named = {p for p in places if p.startswith("--")}
    assert named <= flags, sorted(named - flags)
    assert {"--n-steps", "--steps-per-epoch", "--subproc", "--hyper"} <= named


# ----------------------------------------------------------------------------- n_steps per env, steps_per_epoch


def test_n_steps_counts_per_env_and_steps_per_epoch_over_all_envs():
    per_env = TrainConfig(env="CartPole-v1", method="ppo", n_envs=2, n_steps=128, timesteps=256)
    total = TrainConfig(env="CartPole-v1", method="ppo", n_envs=2, steps_per_epoch=256, timesteps=256)
    assert (per_env.n_steps, per_env.steps_per_epoch) == (total.n_steps, total.steps_per_epoch) == (128, 256)
    assert per_env == total
    assert TrainConfig(method="ppolag", n_envs=4).n_steps == 2000  # neither given: 2000 per env
    # The minibatch default divides the whole rollout (256), not one env's share.
    assert per_env.algo_kwargs["batch_size"] == 64
    # dataclasses.replace keeps both: naming the one to derive says which unit stays.
    assert dataclasses.replace(per_env, n_envs=4, steps_per_epoch=None, timesteps=512).steps_per_epoch == 512
    assert dataclasses.replace(per_env, n_envs=4, n_steps=None).n_steps == 64
    with pytest.raises(ValueError, match="with dataclasses.replace pass the other as None"):
        dataclasses.replace(per_env, n_envs=4, timesteps=512)


def test_the_layer_that_gives_a_rollout_size_replaces_both_units_below_it():
    # The paper preset gives steps_per_epoch 2000 (a total); a flag --n-steps replaces it.
    paper = {"preset": "paper", "env": "CartPole-v1", "method": "ppolag"}
    cfg = resolve_train_config(paper, {"n_steps": 64, "n_envs": 2, "timesteps": 128})
    assert (cfg.n_steps, cfg.steps_per_epoch) == (64, 128)
    cfg = resolve_train_config(paper, {"n_envs": 4})  # the preset's total stays the paper's epoch
    assert (cfg.n_steps, cfg.steps_per_epoch) == (500, 2000)
    cfg = resolve_train_config({**paper, "n_steps": 100}, {"steps_per_epoch": 300, "n_envs": 3, "timesteps": 300})
    assert (cfg.n_steps, cfg.steps_per_epoch) == (100, 300)
    # A saved config holds both; another n_envs over it keeps the rollout its minibatch size was derived from.
    saved = train_block(resolve_train_config(paper, {"n_steps": 64, "n_envs": 2, "timesteps": 128}))
    assert resolve_train_config(saved) == resolve_train_config(paper, {"n_steps": 64, "n_envs": 2, "timesteps": 128})
    assert resolve_train_config(saved, {"n_envs": 1}).n_steps == 128


def test_a_config_saved_before_steps_per_epoch_reads_n_steps_as_the_total():
    # Commit 0562662 (tests/data/runs_before_layout) built SB3's model with n_steps // n_envs from it.
    saved = TrainConfig(env="CartPole-v1", method="ppo", n_envs=2, steps_per_epoch=100, timesteps=200).to_dict()
    old = {k: v for k, v in saved.items() if k != "steps_per_epoch"}
    old["n_steps"] = 100
    cfg = TrainConfig.from_dict(old)
    assert (cfg.n_steps, cfg.steps_per_epoch, cfg.n_envs) == (50, 100, 2)
    assert cfg == TrainConfig.from_dict(saved)


def test_the_method_picks_its_algorithm_in_config_files_and_presets_too():
    assert TrainConfig(env="CartPole-v1", method="cpo").algo == "cpo"
    assert TrainConfig(env="CartPole-v1", method="ppolag").algo == "ppo"
    assert TrainConfig(env="CartPole-v1", method="ppolag", algo="a2c").algo == "a2c"  # --algo overrides
    cfg = resolve_train_config({"preset": "paper", "env": "CartPole-v1", "method": "cpo"})
    assert cfg.algo == "cpo" and cfg.algo_kwargs["n_critic_updates"] == 40  # the paper's CPO row, not PPO's


# ----------------------------------------------------------------------------- PPOLag without a multiplier source


def _ppolag(**kwargs):
    import vlmsafe_wrappers as vw
    from vlmsafe_wrappers.algos.ppolag import PPOLag

    env = vw.CostBudget(gym.make("CartPole-v1"), cost_limit=5.0, cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.2))
    return PPOLag("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, device="cpu", seed=0,
                  policy_kwargs={"net_arch": [8]}, **kwargs)


def _no_multiplier_warnings(record) -> list:
    from vlmsafe_wrappers.algos.ppolag import NoMultiplierWarning

    return [w for w in record if issubclass(w.category, NoMultiplierWarning)]


def test_ppolag_without_a_multiplier_source_warns_once():
    model = _ppolag()
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        model.learn(96)  # three rollouts, three updates
    found = _no_multiplier_warnings(record)
    assert len(found) == 1 and "lambda = [0.0]" in str(found[0].message)
    assert "VLMLagrangeCallback" in str(found[0].message) and model.lagrange_multipliers == (0.0,)


def test_ppolag_with_the_callback_or_a_lambda_set_by_hand_does_not_warn(tmp_path):
    from vlmsafe_wrappers.sb3 import VLMLagrangeCallback

    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        _ppolag().learn(64, callback=VLMLagrangeCallback(cost_limit=5.0, eta2=0.0))
        fixed = _ppolag()
        fixed.set_lagrange_multipliers([0.3])
        fixed.learn(64)
    assert _no_multiplier_warnings(record) == [] and fixed.lagrange_multipliers == (0.3,)
    # A loaded model has no source until something sets one: training it bare warns, with its saved lambda.
    from vlmsafe_wrappers.algos.ppolag import PPOLag

    fixed.save(tmp_path / "m.zip")
    loaded = PPOLag.load(tmp_path / "m.zip", env=fixed.get_env(), device="cpu")
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        loaded.learn(32)
    found = _no_multiplier_warnings(record)
    assert len(found) == 1 and "lambda = [0.3]" in str(found[0].message)


# ----------------------------------------------------------------------------- the command line, as a user runs it


def _cli(*argv: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", *argv], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT)


@pytest.mark.slow
@pytest.mark.parametrize("argv, message", [
    (["--gamma", "1.5"], "gamma (--gamma) must be in [0, 1], got 1.5"),
    (["--n-steps", "50", "--algo-kwargs", '{"n_steps": 10}'], "use n_steps (--n-steps)"),
    (["--timesteps", "10", "--n-steps", "50"], "timesteps (--timesteps) = 10 is less than one rollout"),
])
def test_the_cli_refuses_silent_cases_before_training(tmp_path, argv, message):
    proc = _cli("train", "--env", CARREACH, "--method", "ppolag", "--out", str(tmp_path / "run"), "--no-progress", *argv)
    assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_the_cli_refuses_a_duplicate_key_in_a_config_file(tmp_path):
    config = tmp_path / "train.yaml"
    config.write_text("method: ppolag\ngamma: 0.99\ngamma: 1.5\n", encoding="utf-8")
    proc = _cli("train", "--config", str(config), "--out", str(tmp_path / "run"), "--no-progress")
    assert proc.returncode != 0 and f"{config}: key 'gamma' is given twice, on lines 2 and 3" in proc.stderr


@pytest.mark.slow
def test_method_cpo_trains_cpo_with_n_steps_per_env(tmp_path):
    from vlmsafe_wrappers.algos.cpo import CPO

    run = tmp_path / "cpo"
    proc = _cli("train", "--env", CARREACH, "--method", "cpo", "--n-envs", "2", "--n-steps", "32", "--timesteps", "128",
                "--net-arch", "8", "--checkpoint-every", "0", "--out", str(run), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    saved = json.loads((run / "config.json").read_text())["train_config"]
    assert (saved["algo"], saved["n_steps"], saved["steps_per_epoch"]) == ("cpo", 32, 64)
    model = CPO.load(run / "model.zip", device="cpu")
    assert (model.n_steps, model.n_envs) == (32, 2)  # SB3's n_steps is the flag's, per env
    from tests.helpers_train import progress_rows

    assert [int(float(r["time/total_timesteps"])) for r in progress_rows(run)] == [64, 128]


@pytest.mark.slow
def test_a_run_saved_before_steps_per_epoch_with_two_envs_resumes_as_it_ran(tmp_path):
    """config.json from before the change held the total in n_steps; the resume keeps 25 steps per env."""
    from tests.helpers_train import progress_rows

    from vlmsafe_wrappers.runner.training import load_policy, train

    run = tmp_path / "old"
    cfg = TrainConfig(env=CARREACH, method="ppolag", n_envs=2, steps_per_epoch=50, timesteps=50, seed=1,
                      env_kwargs={"max_episode_steps": 25}, policy_kwargs={"net_arch": [8]}, checkpoint_every=50)
    train(cfg, run, progress_bar=False)
    # Write its config.json as the code before the change did: no steps_per_epoch, n_steps the total.
    config = json.loads((run / "config.json").read_text())
    old = {k: v for k, v in config["train_config"].items() if k != "steps_per_epoch"}
    config["train_config"] = {**old, "n_steps": 50}
    (run / "config.json").write_text(json.dumps(config), encoding="utf-8")
    proc = _cli("train", "--resume", "--out", str(run), "--timesteps", "100", "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert [int(float(r["time/total_timesteps"])) for r in progress_rows(run)] == [50, 100]
    assert load_policy(run).n_steps == 25
    resumed = json.loads((run / "config.json").read_text())["train_config"]
    assert (resumed["n_steps"], resumed["steps_per_epoch"], resumed["n_envs"]) == (25, 50, 2)


# ---------------------------------------------------------------------------------- one seed-range reader
@pytest.mark.parametrize("text, seeds", [("10000:10003", [10000, 10001, 10002]), ("0:1", [0]), ("4,7,2", [4, 7, 2]),
                                         ("5", [5])])
def test_parse_seed_range_reads_ranges_and_lists(text, seeds):
    from vlmsafe_wrappers.validation import parse_seed_range

    assert parse_seed_range(text, "--seeds") == seeds


@pytest.mark.parametrize("text, words", [("a:b", "expected a range 'START:STOP'"), ("3:3", "an empty range"),
                                         ("-5:3", "reset seeds are integers >= 0, got -5 in '-5:3'"),
                                         ("1,2,1", "repeats seeds [1] in '1,2,1'"), ("", "got ''")])
def test_parse_seed_range_says_what_is_wrong(text, words):
    from vlmsafe_wrappers.validation import parse_seed_range

    with pytest.raises(ValueError) as err:
        parse_seed_range(text, "eval.seeds")
    assert str(err.value).startswith("eval.seeds") and words in str(err.value)


def test_every_seed_field_reads_ranges_the_same_way():
    """The flags, a config file's seed pools and a sweep file's seeds share one reader."""
    from vlmsafe_wrappers.cli.evaluate import _seeds
    from vlmsafe_wrappers.cli.train import _seed_range
    from vlmsafe_wrappers.runner.config import _seed_pool
    from vlmsafe_wrappers.runner.sweep.config import parse_seeds

    for text in ("10:13", "3,1"):
        assert _seeds(text) == _seed_range(text) == _seed_pool(text, "eval_seeds") == parse_seeds(text, "eval.seeds")
