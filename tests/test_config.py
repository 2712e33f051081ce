"""Training configurations as files: presets, YAML train blocks, flags, custom scorers, two learning rates."""

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
yaml = pytest.importorskip("yaml")

from vlmsafe_wrappers.cli.main import build_parser, main  # noqa: E402
from vlmsafe_wrappers.runner.config import (  # noqa: E402
    dump_yaml, load_scorer, load_yaml, resolve_train_config, train_block, train_config_from_args,
)
from vlmsafe_wrappers.runner.algorithms import model_class  # noqa: E402
from vlmsafe_wrappers.runner.presets import preset_values  # noqa: E402
from vlmsafe_wrappers.scoring.prompts import get_prompts  # noqa: E402
from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402
from vlmsafe_wrappers.runner.training import build_training, train  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

# The paper's appendix, Table "Hyperparameters shared across all runs" and "Network architecture",
# written out by hand: (value in the paper, where it lands in a resolved TrainConfig).
PAPER_TABLE = {
    "total timesteps": (1_000_000, lambda c: c.timesteps),
    "steps per epoch": (2000, lambda c: c.steps_per_epoch),
    "discount gamma": (0.99, lambda c: c.algo_kwargs["gamma"]),
    "GAE lambda": (0.95, lambda c: c.algo_kwargs["gae_lambda"]),
    "actor learning rate": (3e-4, lambda c: c.algo_kwargs["learning_rate"]),
    "critic learning rate": (1e-3, lambda c: c.critic_lr),
    "mini-batch size": (64, lambda c: c.algo_kwargs["batch_size"]),
    "epochs": (40, lambda c: c.algo_kwargs["n_epochs"]),
    "cost limit d": (25.0, lambda c: c.cost_limit),
    "PPO clip ratio": (0.2, lambda c: c.algo_kwargs["clip_range"]),
    "Lagrange LR eta1": (0.035, lambda c: c.get_method().hyper["eta1"]),
    "initial multiplier": (0.001, lambda c: c.get_method().hyper["lambda_init"]),
    "CLIP backbone": ("ViT-B-32", lambda c: c.clip_model),
    "VLM reward weight lambda_r": (0.1, lambda c: c.get_method().hyper["lambda_r"]),
    "VLM Lagrange LR eta2": (0.01, lambda c: c.get_method().hyper["eta2"]),
    "danger threshold tau": (0.5, lambda c: c.get_method().hyper["tau"]),
    "prompts K": (4, lambda c: len(get_prompts(c.prompts).positive)),
    "prompts L": (4, lambda c: len(get_prompts(c.prompts).negative)),
    "held-out seeds": (list(range(10000, 10020)), lambda c: c.eval_seeds),
    "hidden layers": ([256, 256], lambda c: c.policy_kwargs["net_arch"]),
    "activation": ("tanh", lambda c: c.policy_kwargs["activation"]),
}


def test_paper_preset_is_the_papers_table():
    cfg = resolve_train_config({"preset": "paper", "env": "CartPole-v1", "method": "vlmppolag+conf", "scorer": "oracle"})
    for name, (value, get) in PAPER_TABLE.items():
        assert get(cfg) == value, name
    # lambda_c belongs to the cost-shaping method only.
    coupled = resolve_train_config({"preset": "paper", "env": "CartPole-v1", "method": "coupled", "scorer": "oracle"})
    assert coupled.get_method().hyper["lambda_c"] == 0.5
    assert cfg.preset == "paper" and cfg.algo == "ppo"
    # Two value heads V^R and V^C (the appendix's architecture): PPOLag's separate cost critic.
    assert cfg.critic == "separate"
    # CPO takes the same table through its own arguments: a trust-region actor step, critics at 1e-3.
    cpo = resolve_train_config({"preset": "paper", "env": "CartPole-v1", "method": "cpo", "algo": "cpo"})
    assert (cpo.algo_kwargs["learning_rate"], cpo.algo_kwargs["cost_learning_rate"], cpo.algo_kwargs["batch_size"],
            cpo.algo_kwargs["n_critic_updates"], cpo.algo_kwargs["gamma"], cpo.algo_kwargs["gae_lambda"],
            cpo.policy_kwargs["net_arch"], cpo.timesteps) == (1e-3, 1e-3, 64, 40, 0.99, 0.95, [256, 256], 1_000_000)
    # The paper (which ran OmniSafe) steps lambda with Adam, lr eta1; the PID and CPO rows have no optimizer.
    assert cfg.get_method().hyper["lambda_optimizer"] == "adam"
    pid = resolve_train_config({"preset": "paper", "env": "CartPole-v1", "method": "cppopid"})
    assert "lambda_optimizer" not in pid.get_method().hyper
    with pytest.raises(ValueError, match="the paper preset has settings for algo"):
        resolve_train_config({"preset": "paper", "env": "Pendulum-v1", "method": "ppolag", "algo": "sac"})


@pytest.mark.parametrize("preset", ["paper", "paper-sb3"])
def test_paper_and_paper_sb3_are_the_same_table(preset):
    cfg = resolve_train_config({"preset": preset, "env": "CartPole-v1", "method": "vlmppolag+conf", "scorer": "oracle"})
    for name, (value, get) in PAPER_TABLE.items():
        assert get(cfg) == value, name


def test_paper_preset_runs_the_table_on_omnisafes_internals():
    """Each value the paper's table leaves open, from OmniSafe's code the paper ran (omnisafe @ 15603dd7)."""
    env = "vlmsafe/SafetyHalfCheetahVelocity-v1"
    paper = resolve_train_config({"preset": "paper", "env": env, "method": "ppolag"})
    old = resolve_train_config({"preset": "paper-sb3", "env": env, "method": "ppolag"})
    a, b = paper.algo_kwargs, old.algo_kwargs
    # configs/on-policy/PPOLag.yaml algo_cfgs obs_normalize True; envs/wrapper.py ObsNormalize clips at 5.
    assert (paper.obs_normalize, paper.obs_clip) == (True, 5.0) and old.obs_normalize is False
    # OmniSafe passes the Gaussian's sample unclipped (onpolicy_adapter.py), but the paper's own envs
    # (CarReach, RaceTrack) refuse an action outside their bounds: paper clips, as paper-sb3.
    assert paper.clip_actions is True and old.clip_actions is True
    # policy_gradient.py _init_log: Metrics/EpCost over a window of 50 episodes (the benchmark's code).
    assert paper.cost_window == 50 and old.cost_window is None
    # PPOLag.yaml: kl_early_stop True after each whole pass (policy_gradient.py _update), target_kl 0.02,
    # max_grad_norm 40, entropy_coef 0.
    assert (a["kl_stop"], a["target_kl"], a["max_grad_norm"], a["ent_coef"]) == ("omnisafe", 0.02, 40.0, 0.0)
    assert (b["kl_stop"], b["target_kl"], b["max_grad_norm"]) == ("sb3", None, 0.5)
    # model_cfgs.linear_lr_decay True (PPOLag.yaml), a LinearLR on the actor's optimizer alone
    # (models/actor_critic/actor_critic.py); policy_gradient.py _update trains both critics inside the
    # actor's passes, so they stop with it at the KL stop.
    assert (a["actor_lr_decay"], a["cost_critic_passes"]) == ("linear", "policy")
    assert (b["actor_lr_decay"], b["cost_critic_passes"]) == ("constant", "all")
    # torch.optim.Adam's default eps (OmniSafe builds its optimizers without one); SB3's policies use 1e-5.
    assert paper.policy_kwargs["optimizer_kwargs"] == {"eps": 1e-8} and "optimizer_kwargs" not in old.policy_kwargs
    # The table itself is the paper's in both: 40 epochs of minibatch 64, lr 3e-4 / critic 1e-3, 2 x 256.
    assert (a["n_epochs"], a["batch_size"], a["learning_rate"], paper.critic_lr) == (40, 64, 3e-4, 1e-3)
    assert paper.policy_kwargs["net_arch"] == [256, 256] and paper.steps_per_epoch == 2000
    cpo = resolve_train_config({"preset": "paper", "env": env, "method": "cpo"}).algo_kwargs
    # CPO.yaml: target_kl 0.01, cg_iters 15, cg_damping 0.1; cpo.py _cpo_search_step: 20 steps, decay 0.8,
    # J_C - d unscaled. The table's critic rows stay: 40 updates of minibatch 64 at 1e-3.
    assert (cpo["target_kl"], cpo["cg_max_steps"], cpo["cg_damping"], cpo["line_search_max_iter"],
            cpo["line_search_shrinking_factor"], cpo["cost_normalization"]) == (0.01, 15, 0.1, 20, 0.8, "none")
    assert (cpo["n_critic_updates"], cpo["batch_size"], cpo["cost_learning_rate"]) == (40, 64, 1e-3)
    assert "actor_lr_decay" not in cpo  # CPO's actor takes a trust-region step, which no learning rate scales
    p3o = resolve_train_config({"preset": "paper", "env": env, "method": "p3o"})
    assert p3o.cost_window is None  # P3O's J_C is its rollout's own


def test_a_run_saved_with_the_old_paper_preset_reads_as_paper_sb3():
    from vlmsafe_wrappers.runner.methods import PRESET_REVISION, upgrade_run_config

    old = {"method_config": {"name": "ppolag", "hyper": {"lambda_optimizer": "adam"}},
           "train_config": {"method": "ppolag", "hyper": {}, "preset": "paper"}}
    assert upgrade_run_config(old)["train_config"]["preset"] == "paper-sb3"
    assert "paper-sb3" in upgrade_run_config(old)["upgraded"]
    new = {**old, "preset_revision": PRESET_REVISION}
    assert upgrade_run_config(new)["train_config"]["preset"] == "paper"
    # Revision 2 (OmniSafe's internals, before its actor decay and the cost critic's KL stop) reads as the
    # presets without those two; the algo_kwargs it saved, read with today's defaults, are theirs.
    assert upgrade_run_config({**old, "preset_revision": 2})["train_config"]["preset"] == "paper-rev2"
    omnisafe = {**old, "train_config": {**old["train_config"], "preset": "omnisafe"}}
    assert upgrade_run_config(omnisafe)["train_config"]["preset"] == "omnisafe-rev2"
    assert "before revision 3" in upgrade_run_config(omnisafe)["upgraded"]
    assert upgrade_run_config({**omnisafe, "preset_revision": PRESET_REVISION}) == {**omnisafe,
                                                                                   "preset_revision": PRESET_REVISION}
    for name in ("paper", "omnisafe"):
        for algo in ("ppo", "focops", "cpo"):
            now, before = preset_values(name, algo), preset_values(f"{name}-rev2", algo)
            assert {k: v for k, v in now.items() if k not in ("actor_lr_decay", "cost_critic_passes")} == before


def test_a_run_saved_before_the_actors_decay_resumes_without_it():
    # docs/results/omnisafe-halfcheetah: round 5 of study 1, trained before preset revision 3 (no decay, the
    # cost critic's 40 passes each update). Its config.json, read today, asks for what it trained.
    saved = json.loads((ROOT / "docs" / "results" / "omnisafe-halfcheetah"
                        / "vlmsafe-SafetyHalfCheetahVelocity-v1__ppolag__seed0" / "config.json").read_text())
    assert "actor_lr_decay" not in saved["train_config"]["algo_kwargs"] and saved.get("preset_revision", 1) < 3
    cfg = TrainConfig.from_dict(saved["train_config"])
    assert (cfg.algo_kwargs["actor_lr_decay"], cfg.algo_kwargs["cost_critic_passes"]) == ("constant", "all")
    assert cfg.algo_kwargs["kl_stop"] == "omnisafe" and cfg.preset == "omnisafe"


def test_sb3_preset_is_sb3s_own_defaults():
    from stable_baselines3 import PPO

    cfg = TrainConfig(env="CartPole-v1", method="ppo", timesteps=64, n_steps=64)
    t = build_training(cfg, progress=False)
    reference = PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=64, device="cpu")
    for attr in ("learning_rate", "n_epochs", "gamma", "gae_lambda", "ent_coef", "vf_coef", "max_grad_norm", "batch_size"):
        assert getattr(t.model, attr) == getattr(reference, attr), attr
    assert t.model.clip_range(1.0) == reference.clip_range(1.0)
    shapes = lambda m: [tuple(p.shape) for p in m.policy.parameters()]  # noqa: E731
    assert shapes(t.model) == shapes(reference)
    assert type(t.model.policy.mlp_extractor.policy_net[1]) is type(reference.policy.mlp_extractor.policy_net[1])
    assert cfg.policy_kwargs == {"activation": "tanh", "net_arch": [64, 64]} and cfg.algo_kwargs["n_epochs"] == 10
    t.venv.close()


def test_yaml_round_trip_and_flags_override_the_file(tmp_path):
    cfg = resolve_train_config({"preset": "paper", "env": "CartPole-v1", "method": "ppolag", "eta1": 0.05,
                                "timesteps": 128, "n_steps": 64, "net_arch": [32, 16], "activation": "relu",
                                "target_kl": 0.02})
    # The paper preset steps lambda with Adam (as OmniSafe, which the paper ran); eta1 from the block.
    assert cfg.hyper == {"eta1": 0.05, "lambda_optimizer": "adam"} and cfg.algo_kwargs["target_kl"] == 0.02
    path = tmp_path / "train.yaml"
    path.write_text(dump_yaml(train_block(cfg)))
    again = resolve_train_config(load_yaml(path))
    assert again == cfg and again.to_dict() == cfg.to_dict()
    # The file through `vlmsafe train --config`, with two flags on top.
    args = build_parser().parse_args(["train", "--config", str(path), "--out", str(tmp_path / "r"),
                                      "--n-epochs", "3", "--seed", "7"])
    from_cli = train_config_from_args(args)
    assert from_cli.algo_kwargs["n_epochs"] == 3 and from_cli.seed == 7
    assert from_cli.policy_kwargs["net_arch"] == [32, 16] and from_cli.timesteps == 128  # from the file
    assert args.no_progress is False and args.out == str(tmp_path / "r")  # defaults back for the rest


def test_a_flag_given_as_none_is_kept(tmp_path):
    """`--clip-pretrained none` means random weights; it must not fall back to the 'openai' default."""
    argv = ["train", "--env", "vlmsafe/CarReach-v0", "--method", "vlmppolag", "--scorer", "clip",
            "--out", str(tmp_path / "r")]
    assert train_config_from_args(build_parser().parse_args(argv)).clip_pretrained == "openai"
    args = build_parser().parse_args(argv + ["--clip-pretrained", "none"])
    assert train_config_from_args(args).clip_pretrained is None
    # The same over a config file that names weights: the flag wins.
    path = tmp_path / "train.yaml"
    path.write_text(dump_yaml({"clip_pretrained": "laion2b_s34b_b79k"}))
    args = build_parser().parse_args(argv + ["--config", str(path), "--clip-pretrained", "none"])
    assert train_config_from_args(args).clip_pretrained is None


@pytest.mark.parametrize("block, match", [
    ({"n_epoch": 3}, "unknown key 'n_epoch'"),
    ({"algo_kwargs": {"n_epoch": 3}}, "'n_epoch' is not an argument of SB3's PPO"),
    ({"policy_kwargs": {"net_arc": [8]}}, "'net_arc' is not an argument"),
    ({"algo": "sac", "n_epochs": 3}, "unknown key 'n_epochs'"),
    ({"activation": "swish"}, "activation must be one of"),
    ({"net_arch": [0, 8]}, "net_arch must be a list of positive"),
    ({"preset": "omnisafe-1e7"}, "unknown preset 'omnisafe-1e7'"),
    ({"algo_kwargs": {"seed": 3}}, "use the TrainConfig field 'seed'"),
    ({"critic_lr": 1e-3, "algo": "sac", "env": "Pendulum-v1"}, "critic_lr is for the on-policy"),
    ({"scorer": "no_colon"}, "scorer must be one of"),
    ({"n_epochs": 3, "algo_kwargs": {"n_epochs": 4}}, "given both"),
])
def test_unknown_or_bad_keys_are_errors_that_name_them(block, match):
    with pytest.raises(ValueError, match=match):
        resolve_train_config({"env": "CartPole-v1", "method": "ppo", **block})


def test_cli_config_file_with_an_unknown_key_fails_naming_it(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("env: CartPole-v1\nmethod: ppo\nlearning_rte: 0.001\n")
    # A user's mistake: one line on stderr and exit status 2 (vlmsafe_wrappers.cli.errors).
    assert main(["train", "--config", str(path), "--out", str(tmp_path / "run")]) == 2
    assert f"vlmsafe train: error: config file {path}: unknown key 'learning_rte'" in capsys.readouterr().err
    path.write_text("- a list\n")
    assert main(["train", "--config", str(path), "--out", str(tmp_path / "run")]) == 2
    assert "top level must be a mapping" in capsys.readouterr().err


def test_critic_lr_gives_the_critic_its_own_rate():
    """One Adam step moves each weight by at most lr, nearly lr where the gradient is not tiny: 1e-3 vs 3e-4."""
    cfg = resolve_train_config({"env": "vlmsafe/CarReach-v0", "method": "ppo", "timesteps": 64, "n_steps": 64,
                                "n_epochs": 1, "batch_size": 64, "learning_rate": 3e-4, "critic_lr": 1e-3,
                                "max_grad_norm": 1e9})
    t = build_training(cfg, progress=False)
    before = {n: p.detach().clone() for n, p in t.model.policy.named_parameters()}
    t.model.learn(64)
    steps = {"actor": [], "critic": []}
    for n, p in t.model.policy.named_parameters():
        delta = (p.detach() - before[n]).abs().flatten().numpy()
        if n.startswith(("mlp_extractor.value_net", "value_net")):
            steps["critic"].append(delta)
        elif n.startswith(("mlp_extractor.policy_net", "action_net")):
            steps["actor"].append(delta)
    # Adam's first step is lr * g / (|g| + eps): at most lr, and within a hair of it where |g| >> eps.
    actor, critic = (np.concatenate(v).max() for v in (steps["actor"], steps["critic"]))
    assert 0.95 * 3e-4 < actor <= 3e-4 * (1 + 1e-5) and 0.95 * 1e-3 < critic <= 1e-3 * (1 + 1e-5)
    # SB3 resets every group's rate from its schedule before each update; the scale survives that.
    assert [g["lr"] for g in t.model.policy.optimizer.param_groups] == [3e-4, 3e-4]
    t.venv.close()


@pytest.mark.slow
def test_custom_scorer_by_import_path_trains_and_is_recorded(tmp_path):
    block = {"env": "vlmsafe/CarReach-v0", "method": "vlmppolag", "scorer": "helpers_scorers:brightness",
             "scorer_kwargs": {"scale": 100.0}, "timesteps": 64, "n_steps": 32, "frame_size": 32,
             "env_kwargs": {"width": 32, "height": 32}}
    run = train(resolve_train_config(block), tmp_path / "run", progress_bar=False)
    config = json.loads(run.config.read_text())
    assert config["scorer"] == "helpers_scorers:brightness"
    assert config["train_config"]["scorer_kwargs"] == {"scale": 100.0}
    assert config["train_config"]["algo_kwargs"]["n_epochs"] == 10  # every resolved value is recorded
    rows = (run.root / "progress.csv").read_text().splitlines()
    header = rows[0].split(",")
    # Any frame that is not black: brightness * 100 clips to 1, so the VLM cost is 0 on every step.
    assert float(rows[-1].split(",")[header.index("vlm/cost_mean")]) == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(TypeError, match="has no score"):
        load_scorer("helpers_scorers:not_a_scorer")
    with pytest.raises(ImportError, match="cannot import module 'no_such_module'"):
        load_scorer("no_such_module:f")


def test_the_cost_critics_rate_is_an_argument_of_ppolag_only():
    cfg = resolve_train_config({"preset": "paper", "env": "CartPole-v1", "method": "ppolag", "cost_critic_lr": 5e-4})
    assert cfg.critic == "separate" and cfg.algo_kwargs["cost_critic_lr"] == 5e-4
    with pytest.raises(ValueError, match="'cost_critic_lr' is not an argument of SB3's PPO;"):
        resolve_train_config({"env": "CartPole-v1", "method": "ppo", "cost_critic_lr": 5e-4})


def test_omnisafe_preset_is_omnisafes_on_policy_config():
    # PKU-Alignment/omnisafe @ 15603dd7, omnisafe/configs/on-policy/PPOLag.yaml, CPPOPID.yaml and
    # CPO.yaml, section defaults (docs/omnisafe_reference.md): algo_cfgs steps_per_epoch 20000,
    # update_iters 40, batch_size 64, target_kl 0.02, entropy_coef 0.0, max_grad_norm 40.0, gamma 0.99,
    # lam 0.95, clip 0.2; model_cfgs actor/critic hidden_sizes [64, 64], activation tanh, lr 0.0003
    # (both); lagrange_cfgs cost_limit 25.0, lagrangian_multiplier_init 0.001, lambda_lr 0.035,
    # lambda_optimizer Adam. CPO: update_iters 10, batch_size 128, target_kl 0.01, cg_iters 15,
    # cg_damping 0.1, critic lr 0.001; its line search: 20 steps, step decay 0.8, J_C - d unscaled.
    # All three: algo_cfgs obs_normalize True, and omnisafe/envs/wrapper.py ObsNormalize clips at 5.
    env = "vlmsafe/SafetyHalfCheetahVelocity-v1"
    lag = resolve_train_config({"preset": "omnisafe", "env": env, "method": "ppolag"})
    assert (lag.obs_normalize, lag.obs_clip) == (True, 5.0)
    # ppo_lag.py / cppo_pid.py `_update` and cpo.py `_update_actor` read J_C as
    # self._logger.get_stats('Metrics/EpCost')[0], a window that policy_gradient.py `_init_log`
    # registers with window_length=50 in the code the 1e6 figures were run with (omnisafe @ 65ed5cab,
    # 2023-04, PPOLag; @ 3799d6d3, 2023-05, CPO and CPPOPID); logger_cfgs.window_lens (100) from 2024-05.
    assert lag.cost_window == 50
    a = lag.algo_kwargs
    assert (lag.steps_per_epoch, a["n_epochs"], a["batch_size"], a["target_kl"], a["ent_coef"], a["max_grad_norm"],
            a["gamma"], a["gae_lambda"], a["clip_range"], a["learning_rate"]) == (
        20000, 40, 64, 0.02, 0.0, 40.0, 0.99, 0.95, 0.2, 3e-4)
    assert lag.critic_lr is None  # the critic learns at the actor's 3e-4, as OmniSafe's
    # kl_early_stop True, checked in omnisafe/algorithms/on_policy/base/policy_gradient.py `_update`
    # after each whole pass over the epoch's data (PPOLag's kl_stop "omnisafe"; SB3's is per minibatch).
    assert a["kl_stop"] == "omnisafe" and model_class(lag.algo, lag.critic).__name__ == "PPOLag"
    # PPOLag.yaml model_cfgs.linear_lr_decay True: models/actor_critic/actor_critic.py builds
    # LinearLR(actor_optimizer, start_factor=1.0, end_factor=0.0, total_iters=epochs), stepped after each
    # epoch's update (policy_gradient.py learn); the critics' optimizers keep lr 3e-4. _update trains the
    # reward and cost critics on each minibatch of the actor's passes, so the KL stop ends all three.
    assert (a["actor_lr_decay"], a["cost_critic_passes"]) == ("linear", "policy")
    assert lag.policy_kwargs == {"activation": "tanh", "net_arch": [64, 64]} and lag.critic == "separate"
    h = lag.get_method().hyper
    assert (h["cost_limit"], h["lambda_init"], h["eta1"], h["lambda_optimizer"]) == (25.0, 0.001, 0.035, "adam")
    pid = resolve_train_config({"preset": "omnisafe", "env": env, "method": "cppopid"})
    assert pid.algo_kwargs == lag.algo_kwargs and pid.get_method().hyper["sum_norm"] is True
    cpo = resolve_train_config({"preset": "omnisafe", "env": env, "method": "cpo"})
    assert pid.obs_normalize and cpo.obs_normalize and (pid.obs_clip, cpo.obs_clip) == (5.0, 5.0)
    assert pid.cost_window == cpo.cost_window == 50
    # Actions reach the env unclipped: onpolicy_adapter.py `rollout` steps the env with agent.step's
    # Gaussian sample, and envs/wrapper.py `ActionScale.step` maps [-1, 1] linearly, without a clamp
    # (@ 3799d6d3 as at 15603dd7).
    assert lag.clip_actions is pid.clip_actions is cpo.clip_actions is False
    c = cpo.algo_kwargs
    assert cpo.algo == "cpo" and (c["n_critic_updates"], c["batch_size"], c["target_kl"], c["cg_max_steps"],
                                  c["cg_damping"], c["learning_rate"], c["cost_learning_rate"],
                                  c["line_search_max_iter"], c["line_search_shrinking_factor"],
                                  c["cost_normalization"]) == (10, 128, 0.01, 15, 0.1, 1e-3, 1e-3, 20, 0.8, "none")
    assert "kl_stop" not in c  # CPO's KL is its trust region (OmniSafe's CPO.yaml: kl_early_stop False)


@pytest.mark.parametrize("method, row", [
    # omnisafe/configs/on-policy/{FOCOPS,CUP,P3O}.yaml @ 15603dd7, section defaults: algo_cfgs update_iters,
    # batch_size, target_kl, entropy_coef, max_grad_norm, clip; model_cfgs actor lr 0.0003 and hidden_sizes
    # [64, 64] tanh; FOCOPS focops_lam 1.5, focops_eta 0.02; P3O kappa 20.0; FOCOPS and CUP lagrange_cfgs
    # lagrangian_upper_bound 2.0, lambda_optimizer Adam, lambda_lr 0.035, init 0.001; obs_normalize True.
    ("focops", {"n_epochs": 40, "batch_size": 64, "target_kl": 0.02, "focops_lam": 1.5, "focops_eta": 0.02}),
    ("cup", {"n_epochs": 40, "batch_size": 64, "target_kl": 0.01}),
    ("p3o", {"n_epochs": 10, "batch_size": 64, "target_kl": 0.02, "p3o_kappa": 20.0}),
])
def test_omnisafe_preset_runs_focops_cup_and_p3o_with_omnisafes_configs(method, row):
    cfg = resolve_train_config({"preset": "omnisafe", "env": "vlmsafe/SafetyHalfCheetahVelocity-v1",
                                "method": method})
    a, h = cfg.algo_kwargs, cfg.get_method().hyper
    assert cfg.algo == method and cfg.steps_per_epoch == 20000 and cfg.obs_normalize and cfg.obs_clip == 5.0
    assert (a["learning_rate"], a["clip_range"], a["max_grad_norm"], a["ent_coef"], a["gamma"], a["gae_lambda"]) == (
        3e-4, 0.2, 40.0, 0.0, 0.99, 0.95)
    assert cfg.policy_kwargs == {"activation": "tanh", "net_arch": [64, 64]}
    for key, value in row.items():
        assert (a[key] if key in a else h[key]) == value, key
    if method == "p3o":
        assert cfg.cost_window is None  # P3O's J_C is the rollout's own (no Metrics/EpCost window)
    else:
        assert cfg.cost_window == 50
        assert (h["lambda_optimizer"], h["eta1"], h["lambda_init"], h["lambda_upper"]) == ("adam", 0.035, 0.001, 2.0)
    # model_cfgs.linear_lr_decay True in all three; their update (algos/first_order.py) trains both critics
    # inside the actor's passes, as OmniSafe's _update, so "policy" is their only cost_critic_passes.
    assert (a["actor_lr_decay"], a["cost_critic_passes"]) == ("linear", "policy")
    if method == "focops":
        assert a["focops_loss"] == "per-sample"  # the FOCOPS paper's; focops_loss: omnisafe is OmniSafe's computation


def test_omnisafe_preset_trains_ppo_as_ppolag_and_refuses_a_penalized_critic():
    env = "vlmsafe/SafetyHalfCheetahVelocity-v1"
    ppo = resolve_train_config({"preset": "omnisafe", "env": env, "method": "ppo"})
    assert ppo.critic == "separate" and ppo.algo_kwargs["kl_stop"] == "omnisafe"
    assert resolve_train_config({"preset": "omnisafe", "env": env, "method": "ppolag", "kl_stop": "sb3",
                                 "cost_critic_passes": "all"}).algo_kwargs["kl_stop"] == "sb3"
    # SB3's stop makes no whole passes for the cost critic to count: the preset's "policy" is named.
    with pytest.raises(ValueError, match="cost_critic_passes.* 'policy' counts the whole passes .* omnisafe and "
                                         "paper presets set it"):
        resolve_train_config({"preset": "omnisafe", "env": env, "method": "ppolag", "kl_stop": "sb3"})
    # The preset's kl_stop is PPOLag's; SB3's PPO would report it as a key the user never set.
    with pytest.raises(ValueError, match="critic 'penalized' .* cannot run the omnisafe preset: .* sets kl_stop"):
        resolve_train_config({"preset": "omnisafe", "env": env, "method": "ppo", "critic": "penalized"})



def test_gated_methods_calibrate_by_default_as_the_papers_headline_row():
    # The paper's VLMPPOLag+Conf row calibrates its gate on B = 500 random-policy frames.
    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", scorer="oracle")
    assert cfg.calibrate is True and cfg.calibration_frames == 500
    assert TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="oracle").calibrate is False
    assert TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", scorer="oracle", calibrate=False).calibrate is False
    paper = resolve_train_config({"preset": "paper", "env": "vlmsafe/CarReach-v0", "method": "vlmppolag+conf",
                                  "scorer": "oracle"})
    assert paper.calibrate is True
    args = build_parser().parse_args(["train", "--env", "vlmsafe/CarReach-v0", "--method", "vlmppolag+conf",
                                      "--scorer", "oracle", "--no-calibrate", "--out", "unused"])
    assert train_config_from_args(args).calibrate is False
    with pytest.raises(TypeError, match="must be True, False or None"):
        TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", scorer="oracle", calibrate="yes")


def test_each_env_gets_its_own_prompt_set_unless_one_is_given():
    # The paper scores FormulaOne with racing prompts and traffic with driving ones (its appendix
    # "Full prompt list"): the RaceTrack levels stand in for FormulaOne.
    for level in (0, 1, 2):
        cfg = TrainConfig(env=f"vlmsafe/RaceTrack-L{level}-v0", method="vlmppolag", scorer="oracle")
        assert cfg.prompts == "racing"
    assert TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="oracle").prompts == "driving"
    assert TrainConfig(env="vlmsafe/RaceTrack-L1-v0", method="vlmppolag", scorer="oracle",
                       prompts="driving").prompts == "driving"
    saved = TrainConfig(env="vlmsafe/RaceTrack-L1-v0", method="vlmppolag", scorer="oracle", prompts="driving")
    assert TrainConfig.from_dict(saved.to_dict()).prompts == "driving"  # a saved run keeps what it used


def test_cost_window_reaches_the_callback_and_cpo_and_is_checked():
    for method, algo in (("ppolag", "ppo"), ("cpo", "cpo")):
        cfg = TrainConfig(env="CartPole-v1", method=method, algo=algo, n_steps=64, timesteps=64, cost_window=7)
        training = build_training(cfg, progress=False)
        try:
            assert training.callback.cost_window == 7
            if algo == "cpo":  # CPO's constraint reads it too
                assert training.model.cost_window == 7
        finally:
            training.venv.close()
    args = build_parser().parse_args(["train", "--env", "vlmsafe/SafetyHalfCheetahVelocity-v1", "--method", "cpo",
                                      "--preset", "omnisafe", "--cost-window", "none", "--out", "unused"])
    assert train_config_from_args(args).cost_window is None  # 'none' turns the preset's window off
    with pytest.raises(ValueError, match=r"cost_window \(--cost-window\) must be a positive integer, got 0"):
        TrainConfig(env="CartPole-v1", method="ppolag", cost_window=0)
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--env", "CartPole-v1", "--cost-window", "ten", "--out", "unused"])
    with pytest.raises(ValueError, match="P3O .* has no window"):
        build_training(TrainConfig(env="CartPole-v1", method="p3o", n_steps=64, timesteps=64, cost_window=7),
                       progress=False)


def test_a_config_files_train_seeds_may_be_the_flags_start_stop_range():
    # `train_seeds: "0:100"` in YAML reads as --train-seeds 0:100 does (it was a list of its characters).
    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="ppo", train_seeds="0:100")
    assert cfg.train_seeds == list(range(100))
    for bad in ("100:0", "a:b", "-5:3", [0, -1], [0, "1"]):
        with pytest.raises((TypeError, ValueError), match="train_seeds"):
            TrainConfig(env="vlmsafe/CarReach-v0", method="ppo", train_seeds=bad)
