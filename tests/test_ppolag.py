"""PPOLag (a cost critic inside SB3's PPO) against hand computations and against SB3's own PPO.

The scripted env (tests/helpers_sb3.py) has 8-step episodes ending by termination, cost 1 on
steps 3 and 6, and per-step VLM scores fixed by the step within the episode, so the costs every
buffer slot must hold are known from the recorders whatever the policy does.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from helpers_sb3 import make_venv, recorders
from vlmsafe_wrappers.lagrange import TwoMultiplierLagrange
from vlmsafe_wrappers.sb3.callback import VLMLagrangeCallback
from vlmsafe_wrappers.algos.ppolag import PPOLag
from vlmsafe_wrappers.algos.policies import CriticLRPolicy

GAMMA, GAE_LAMBDA = 0.9, 0.8


def tiny(**kwargs) -> dict:
    return dict(policy_kwargs=dict(net_arch=[8]), device="cpu", seed=0, gamma=GAMMA, gae_lambda=GAE_LAMBDA,
                **kwargs)


class CaptureAtRolloutEnd(BaseCallback):
    """Copies of the buffer at rollout end (before train() flattens it) and of the last new_obs / dones."""

    def __init__(self) -> None:
        super().__init__()
        self.captures: list[dict] = []

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buf = self.model.rollout_buffer
        self.captures.append({
            **{k: getattr(buf, k).copy() for k in ("observations", "costs", "cost_values", "cost_returns",
                                                    "cost_advantages", "rewards", "advantages")},
            "new_obs": self.locals["new_obs"].copy(), "dones": self.locals["dones"].copy(),
        })


def collect_one_rollout(model, callback=None):
    """One rollout through PPOLag's own collect_rollouts, as learn() runs it, without train()."""
    capture = CaptureAtRolloutEnd()
    from stable_baselines3.common.callbacks import CallbackList

    _, cb = model._setup_learn(model.n_steps * model.n_envs, CallbackList([capture] + ([callback] if callback else [])),
                               reset_num_timesteps=False)
    cb.on_training_start(locals(), globals())
    assert model.collect_rollouts(model.env, cb, model.rollout_buffer, n_rollout_steps=model.n_steps)
    return capture.captures[-1]


def hand_gae(costs, values, last_value, dones, gamma=GAMMA, lam=GAE_LAMBDA):
    """GAE written out for one env and one channel: dones[t] says the episode ended at step t."""
    T = len(costs)
    adv, next_adv = np.zeros(T), 0.0
    for t in reversed(range(T)):
        next_value = last_value if t == T - 1 else values[t + 1]
        not_done = 0.0 if dones[t] else 1.0
        delta = costs[t] + gamma * next_value * not_done - values[t]
        adv[t] = delta + gamma * lam * not_done * next_adv
        next_adv = adv[t]
    return adv, adv + values


@pytest.mark.parametrize("vlm_cost", [None, "gated"])
def test_cost_returns_and_advantages_are_gae_on_the_recorded_costs(vlm_cost):
    n_envs, n_steps = 2, 12  # 12-step rollouts over 8-step episodes: an episode ends mid-rollout
    venv = make_venv(n_envs=n_envs)
    model = PPOLag("MlpPolicy", venv, n_steps=n_steps, batch_size=24, n_epochs=2, vlm_cost=vlm_cost, **tiny())
    model.learn(n_steps * n_envs)  # one rollout and one update, so the cost critic is not at its init
    got = collect_one_rollout(model)
    with th.no_grad():
        values = model.cost_critic(th.as_tensor(got["observations"].reshape(-1, 1))).numpy().reshape(n_steps, n_envs, -1)
        last = model.cost_critic(th.as_tensor(got["new_obs"])).numpy()
    assert np.abs(values).max() > 1e-3
    for i, rec in enumerate(recorders(venv)):
        steps = rec.steps[n_steps: 2 * n_steps]  # env i's second rollout, as the env reported it
        costs = np.array([[s[2]] + ([s[4] * s[3]] if vlm_cost else []) for s in steps])
        dones = [s[6] for s in steps]
        assert [t for t, d in enumerate(dones) if d] == [3, 11]  # steps 15 and 23: mid-rollout and at its end
        np.testing.assert_allclose(got["costs"][:, i], costs, rtol=1e-6)
        np.testing.assert_allclose(got["cost_values"][:, i], values[:, i], rtol=1e-5, atol=1e-6)
        for k in range(costs.shape[1]):
            adv, ret = hand_gae(costs[:, k], values[:, i, k].astype(np.float64), float(last[i, k]), dones)
            np.testing.assert_allclose(got["cost_advantages"][:, i, k], adv, rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(got["cost_returns"][:, i, k], ret, rtol=1e-5, atol=1e-6)
    # The reward side is SB3's, untouched: raw rewards (no callback penalizes them).
    rewards = np.array([[s[1] for s in rec.steps[n_steps: 2 * n_steps]] for rec in recorders(venv)]).T
    np.testing.assert_allclose(got["rewards"], rewards, rtol=1e-6)


def test_the_mix_is_normalized_a_r_minus_lambda_centred_a_c_over_one_plus_lambda():
    venv = make_venv(n_envs=2)
    model = PPOLag("MlpPolicy", venv, n_steps=12, batch_size=8, n_epochs=1, vlm_cost="mean", **tiny())
    collect_one_rollout(model)
    buf = model.rollout_buffer
    adv_r = buf.advantages.swapaxes(0, 1).reshape(-1).astype(np.float64)  # as SB3 flattens: env-major
    adv_c = buf.cost_advantages.swapaxes(0, 1).reshape(-1, 2).astype(np.float64)
    lams = np.array([0.5, 2.0])
    buf.mix = (lams, True)
    np.random.seed(3)
    batches = list(buf.get(8))
    np.random.seed(3)
    order = np.random.permutation(24)
    for b, data in enumerate(batches):
        idx = order[8 * b: 8 * b + 8]
        r, c = adv_r[idx], adv_c[idx]
        r_norm = (r - r.mean()) / (r.std(ddof=1) + 1e-8)  # torch's std is the unbiased one
        c_centred = c - c.mean(axis=0)
        expected = (r_norm - c_centred @ lams) / (1.0 + lams.sum())
        np.testing.assert_allclose(data.advantages.numpy(), expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(data.reward_advantages.numpy(), r, rtol=1e-6)
    buf.mix = (lams, False)  # normalize_advantage=False: no standardizing, no centring
    data = next(buf.get(24))
    flat_r = data.reward_advantages.numpy().astype(np.float64)
    np.testing.assert_allclose(data.advantages.numpy(), (flat_r - data.cost_advantages.numpy() @ lams) / 3.5,
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("critic_lr_scale", [1.0, 1e-3 / 3e-4])
def test_lambda_zero_is_ppos_update_exactly(critic_lr_scale):
    # Same seed, same data, same minibatch order: the policy (actor and reward critic) after one
    # train() must be SB3's PPO's, bit for bit, also with the paper's two learning rates.
    venv_a, venv_b = make_venv(n_envs=2, continuous=True), make_venv(n_envs=2, continuous=True)
    kwargs = dict(n_steps=12, batch_size=6, n_epochs=3, learning_rate=3e-4,
                  policy_kwargs=dict(net_arch=[8], critic_lr_scale=critic_lr_scale), device="cpu", seed=0,
                  gamma=GAMMA, gae_lambda=GAE_LAMBDA)
    ours = PPOLag(CriticLRPolicy, venv_a, **kwargs)
    ppo = PPO(CriticLRPolicy, venv_b, **kwargs)
    for p, q in zip(ours.policy.parameters(), ppo.policy.parameters()):
        assert th.equal(p, q)  # the cost critic is built after the policy: the same initialisation
    collect_one_rollout(ours)
    ppo._setup_learn(24, None)
    src, dst = ours.rollout_buffer, ppo.rollout_buffer
    for name in ("observations", "actions", "rewards", "returns", "episode_starts", "values", "log_probs",
                 "advantages"):
        getattr(dst, name)[:] = getattr(src, name)
    dst.full, dst.pos = True, src.pos
    before = [p.detach().clone() for p in ours.policy.parameters()]
    ours.set_lagrange_multipliers([0.0])
    np.random.seed(7)
    ours.train()
    np.random.seed(7)
    ppo.train()
    changed = 0
    for (name, p), q, p0 in zip(ours.policy.named_parameters(), ppo.policy.parameters(), before):
        assert th.equal(p, q), name
        changed += not th.equal(p, p0)
    assert changed > 0
    assert ours.cost_critic_optimizer.param_groups[0]["lr"] == pytest.approx(3e-4 * critic_lr_scale)


def test_the_cost_critics_update_is_the_plain_loop_over_buffer_get_bit_for_bit():
    # _train_cost_critic reads its minibatches through minibatch_indices (fewer tensors made): the
    # critic after it, and NumPy's RNG, must be those of the textbook loop over buffer.get.
    from stable_baselines3.common.utils import update_learning_rate
    from torch.nn import functional as F

    models = [PPOLag("MlpPolicy", make_venv(n_envs=2, continuous=True), n_steps=12, batch_size=5, n_epochs=3,
                     **tiny()) for _ in range(2)]
    for model in models:
        collect_one_rollout(model)
    ours, plain = models
    np.random.seed(3)
    ours._train_cost_critic(ours.rollout_buffer)
    rng_after_ours = np.random.random()
    np.random.seed(3)
    update_learning_rate(plain.cost_critic_optimizer, plain._cost_lr(plain._current_progress_remaining))
    losses = []
    for _ in range(plain.n_epochs):
        for data in plain.rollout_buffer.get(plain.batch_size):
            loss = F.mse_loss(plain.cost_critic(data.observations), data.cost_returns)
            plain.cost_critic_optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(plain.cost_critic.parameters(), plain.max_grad_norm)
            plain.cost_critic_optimizer.step()
            losses.append(loss.item())
    assert np.random.random() == rng_after_ours
    assert len(losses) == 3 * 5  # 24 samples in minibatches of 5: four full and one of 4, per epoch
    for (name, p), q in zip(ours.cost_critic.named_parameters(), plain.cost_critic.parameters()):
        assert th.equal(p, q), name
    assert ours.logger.name_to_value["train/cost_value_loss"] == float(np.mean(losses))


def test_minibatch_indices_are_the_minibatches_of_get():
    buffer = PPOLag("MlpPolicy", make_venv(n_envs=2, continuous=True), n_steps=12, **tiny()).rollout_buffer
    buffer.observations[:] = np.arange(buffer.observations.size).reshape(buffer.observations.shape)
    buffer.full = True
    np.random.seed(0)
    from_get = [data.observations.numpy() for data in buffer.get(7)]
    np.random.seed(0)
    indices = list(buffer.minibatch_indices(7))
    assert [len(i) for i in indices] == [7, 7, 7, 3]
    for rows, index in zip(from_get, indices):
        np.testing.assert_array_equal(rows, buffer.observations[index])
        assert th.equal(buffer.batch_tensor(buffer.observations[index]), th.as_tensor(rows))
    # Between two of its minibatches, a get() of another loop still yields samples.
    pairs = zip(buffer.minibatch_indices(7), buffer.get(7))
    index, data = next(pairs)
    assert isinstance(index, np.ndarray) and data.observations.shape == (7, *buffer.obs_shape)


def test_a_positive_lambda_changes_the_actor_update():
    def trained(lam):
        model = PPOLag("MlpPolicy", make_venv(n_envs=1, continuous=True), n_steps=16, batch_size=16, n_epochs=1,
                       **tiny())
        collect_one_rollout(model)
        model.set_lagrange_multipliers([lam])
        np.random.seed(0)
        model.train()
        return th.cat([p.detach().flatten() for p in model.policy.mlp_extractor.policy_net.parameters()])

    assert not th.equal(trained(0.0), trained(2.0))


def _one_update(kl_stop, target_kl, n_epochs=6):
    from stable_baselines3.common.logger import configure

    model = PPOLag("MlpPolicy", make_venv(n_envs=1, continuous=True), n_steps=32, batch_size=8, n_epochs=n_epochs,
                   target_kl=target_kl, kl_stop=kl_stop, learning_rate=3e-3, **tiny())
    model.set_logger(configure(None, []))
    collect_one_rollout(model)
    model.set_lagrange_multipliers([0.5])
    obs = th.as_tensor(model.rollout_buffer.observations.reshape(32, -1))
    with th.no_grad():
        before = model.policy.get_distribution(obs).distribution
    np.random.seed(0)
    model.train()
    params = th.cat([p.detach().flatten() for p in model.policy.parameters()])
    with th.no_grad():
        after = model.policy.get_distribution(obs).distribution
    # The exact KL(pi_old || pi) of diagonal Gaussians, by hand: sum over action dims, mean over states.
    m0, s0, m1, s1 = before.mean, before.stddev, after.mean, after.stddev
    kl = (th.log(s1 / s0) + (s0 ** 2 + (m0 - m1) ** 2) / (2 * s1 ** 2) - 0.5).sum(-1).mean().item()
    return model, params, kl, model.logger.name_to_value


def test_omnisafes_kl_stop_runs_whole_passes_until_the_exact_kl_exceeds_target_kl():
    # With a target no update reaches, it is SB3's loop without a KL stop: the same passes, the same parameters.
    _, free, _, logged = _one_update("omnisafe", target_kl=1e9)
    _, plain, _, _ = _one_update("sb3", target_kl=None)
    assert th.equal(free, plain) and logged["train/kl_passes"] == 6
    # A small target: it stops after the first pass whose KL exceeds it, and that KL is the policy's real one.
    model, _, kl, logged = _one_update("omnisafe", target_kl=1e-4)
    assert logged["train/kl_passes"] < 6 and logged["train/kl_after_update"] == pytest.approx(kl, rel=1e-5)
    assert kl > 1e-4
    assert model._n_updates == logged["train/kl_passes"]  # one SB3 epoch per pass
    with pytest.raises(ValueError, match="kl_stop must be one of"):
        PPOLag("MlpPolicy", make_venv(n_envs=1, continuous=True), kl_stop="per-pass", **tiny())


# ----------------------------------------------------------------------------- with the callback


def test_callback_hands_lambda_to_ppolag_and_leaves_rewards_raw():
    venv = make_venv(n_envs=1)
    callback = VLMLagrangeCallback(cost_limit=1.0, eta1=0.1, eta2=0.5, tau=0.3, lambda_init=0.2)
    model = PPOLag("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, **tiny())
    capture = CaptureAtRolloutEnd()
    from stable_baselines3.common.callbacks import CallbackList

    model.learn(3 * 16, callback=CallbackList([callback, capture]))
    lam = 0.2
    for _ in range(3):  # J_C = 2, mean c_vlm = 0.45 in every 16-step rollout
        lam = max(0.0, lam + 0.1 * (2.0 - 1.0) + 0.5 * (0.45 - 0.3))
    assert callback.multiplier == pytest.approx(lam, abs=1e-12)
    assert model.lagrange_multipliers == (callback.multiplier,)
    rewards = np.array([s[1] for s in recorders(venv)[0].steps[32:48]])
    np.testing.assert_allclose(capture.captures[-1]["rewards"][:, 0], rewards, rtol=1e-6)  # not penalized


def test_two_multipliers_with_a_vlm_cost_channel():
    venv = make_venv(n_envs=1)
    callback = VLMLagrangeCallback(rule=TwoMultiplierLagrange(cost_limit=1.0, eta1=0.1, eta2=0.5, tau=0.2),
                                   vlm_cost="gated")
    model = PPOLag("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, vlm_cost="gated", **tiny())
    model.learn(2 * 16, callback=callback)
    # J_C = 2 and mean kappa c_vlm = 0.26875 in each rollout.
    lam1, lam2 = 0.001 + 2 * 0.1 * (2.0 - 1.0), 0.001 + 2 * 0.5 * (0.26875 - 0.2)
    assert callback.multipliers == (pytest.approx(lam1), pytest.approx(lam2))
    assert model.lagrange_multipliers == callback.multipliers
    costs = model.rollout_buffer.costs  # flattened by train(): (steps, 2) with kappa c_vlm in channel 1
    from helpers_sb3 import KAPPAS, VLM_COSTS

    np.testing.assert_allclose(sorted(set(np.round(costs[:, 1], 6))),
                               sorted(set(np.round([k * c for k, c in zip(KAPPAS, VLM_COSTS)], 6))))


def test_mismatched_callback_and_model_are_refused():
    venv = make_venv(n_envs=1)
    with pytest.raises(ValueError, match="same cost_key"):
        PPOLag("MlpPolicy", venv, n_steps=8, batch_size=8, **tiny(), cost_key="shaped_cost").learn(
            8, callback=VLMLagrangeCallback())
    with pytest.raises(ValueError, match="vlm_cost='gated'"):
        PPOLag("MlpPolicy", venv, n_steps=8, batch_size=8, **tiny()).learn(
            8, callback=VLMLagrangeCallback(rule=TwoMultiplierLagrange(), vlm_cost="gated"))
    with pytest.raises(ValueError, match="vlm_cost=None"):
        PPOLag("MlpPolicy", venv, n_steps=8, batch_size=8, vlm_cost="mean", **tiny()).learn(
            8, callback=VLMLagrangeCallback())
    with pytest.raises(ValueError, match="normalize=True"):
        PPOLag("MlpPolicy", venv, n_steps=8, batch_size=8, **tiny()).learn(
            8, callback=VLMLagrangeCallback(normalize=False))
    with pytest.raises(KeyError, match="CostBudget"):
        PPOLag("MlpPolicy", make_venv(cost=False), n_steps=8, batch_size=8, **tiny()).learn(8)
    with pytest.raises(ValueError, match="multiplier"):
        PPOLag("MlpPolicy", venv, n_steps=8, batch_size=8, **tiny()).set_lagrange_multipliers([0.1, 0.2])
    with pytest.raises(ValueError, match="finite"):
        PPOLag("MlpPolicy", venv, n_steps=8, batch_size=8, **tiny()).set_lagrange_multipliers([float("nan")])
    with pytest.raises(ValueError, match="vlm_cost must be"):
        PPOLag("MlpPolicy", venv, vlm_cost="max", **tiny())


# ----------------------------------------------------------------------------- save / load


def test_load_restores_the_cost_critic_and_its_optimizer(tmp_path):
    venv = make_venv(n_envs=1)
    model = PPOLag("MlpPolicy", venv, n_steps=16, batch_size=8, n_epochs=2, vlm_cost="mean",
                   cost_critic_lr=2e-3, **tiny())
    callback = VLMLagrangeCallback(rule=TwoMultiplierLagrange(cost_limit=1.0), vlm_cost="mean")
    model.learn(32, callback=callback)
    model.save(tmp_path / "model")
    loaded = PPOLag.load(tmp_path / "model", env=make_venv(n_envs=1), device="cpu")
    assert (loaded.cost_key, loaded.vlm_cost, loaded.n_costs, loaded.cost_critic_lr) == ("cost", "mean", 2, 2e-3)
    assert loaded.lagrange_multipliers == model.lagrange_multipliers
    for p, q in zip(model.cost_critic.parameters(), loaded.cost_critic.parameters()):
        assert th.equal(p, q)
    saved, restored = model.cost_critic_optimizer.state_dict(), loaded.cost_critic_optimizer.state_dict()
    assert saved["param_groups"][0]["lr"] == restored["param_groups"][0]["lr"] == 2e-3
    for key, state in saved["state"].items():
        assert int(state["step"]) == int(restored["state"][key]["step"]) > 0
        assert th.equal(state["exp_avg"], restored["state"][key]["exp_avg"])
        assert th.equal(state["exp_avg_sq"], restored["state"][key]["exp_avg_sq"])
    with pytest.raises(ValueError, match="cost_critic"):  # SB3's PPO cannot silently drop the cost critic
        PPO.load(tmp_path / "model", env=make_venv(n_envs=1), device="cpu")
    loaded.learn(16, callback=callback, reset_num_timesteps=False)  # trains on


# ----------------------------------------------------------------------------- end to end through `vlmsafe train`


def _rows(run):
    import csv

    with open(run / "progress.csv", newline="") as f:
        return list(csv.DictReader(f))


def _train_args(run, method, timesteps):
    import json

    # lambda_0 = 0.5: the car rarely reaches an obstacle in 40 steps, so lambda falls, from a value that matters.
    return ["train", "--env", "vlmsafe/CarReach-v0", "--method", method, "--scorer", "oracle", "--critic", "separate",
            "--timesteps", str(timesteps), "--n-steps", "100", "--cost-limit", "0.5", "--frame-size", "64",
            "--hyper", json.dumps({"lambda_init": 0.5}),
            "--env-kwargs", json.dumps({"max_episode_steps": 40, "width": 64, "height": 64}),
            "--out", str(run), "--no-progress"]


@pytest.mark.slow
def test_vlmsafe_train_separate_critic_on_carreach_and_resume(tmp_path):
    import json

    from vlmsafe_wrappers.cli.main import main
    from vlmsafe_wrappers.runner.training import load_policy

    run = tmp_path / "decoupled-conf"
    assert main(_train_args(run, "decoupled+conf", 200)) == 0
    assert json.loads((run / "config.json").read_text())["train_config"]["critic"] == "separate"

    def check_lambda(rows, lam):
        # The anticipatory rule of Eq. 3 (the gate weights the reward shaping; the eta2 term reads mean c_vlm):
        # lambda <- max(0, lambda + 0.035 (J_C - 0.5) + 0.01 (mean c_vlm - 0.5)).
        for k, row in enumerate(rows):
            j_c = float(row["safety/ep_cost_mean"]) if row.get("safety/ep_cost_mean") else None
            lam = max(0.0, lam + (0.0 if j_c is None else 0.035 * (j_c - 0.5))
                      + 0.01 * (float(row["vlm/cost_mean"]) - 0.5))
            assert float(row["safety/lambda"]) == pytest.approx(lam, abs=1e-9)
            if k + 1 < len(rows):  # SB3 writes a row before train(), so train()'s keys land in the next row
                assert float(rows[k + 1]["train/lagrange_multiplier"]) == pytest.approx(lam, abs=1e-9)
                assert float(rows[k + 1]["train/cost_value_loss"]) >= 0.0
        assert lam > 0.1
        return lam

    rows = _rows(run)
    assert len(rows) == 2 and any(r["safety/ep_cost_mean"] for r in rows)  # 40-step episodes end in each rollout
    lam = check_lambda(rows, 0.5)
    model = load_policy(run)
    assert type(model).__name__ == "PPOLag" and model.lagrange_multipliers == (pytest.approx(lam),)

    assert main(_train_args(run, "decoupled+conf", 400) + ["--resume"]) == 0  # up to 400 steps in total
    rows = _rows(run)
    assert len(rows) == 4
    lam = check_lambda(rows[2:], lam)
    model = load_policy(run)
    assert model.num_timesteps == 400 and model.lagrange_multipliers == (pytest.approx(lam),)
    assert json.loads((run / "lagrange.json").read_text())["rule"]["state"]["lambda"] == pytest.approx(lam)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["decoupled", "coupled", "vlg", "two-multiplier"])
def test_each_paper_mode_trains_with_the_separate_critic_and_resumes(tmp_path, method):
    import json

    from vlmsafe_wrappers.cli.main import main
    from vlmsafe_wrappers.runner.training import load_policy

    run = tmp_path / method
    assert main(_train_args(run, method, 100)) == 0
    assert main(_train_args(run, method, 200) + ["--resume"]) == 0
    model = load_policy(run)
    state = json.loads((run / "lagrange.json").read_text())["rule"]["state"]
    assert model.num_timesteps == 200 and state["n_updates"] == 2  # one update per 100-step rollout, resumed
    if method == "coupled":  # the cost critic learns c_env + kappa lambda_c c_vlm (VecVLMShaping's shaped_cost)
        assert (model.cost_key, model.n_costs) == ("shaped_cost", 1)
    elif method == "two-multiplier":  # lambda_1 prices c_env, lambda_2 the gated VLM cost: two cost channels
        assert (model.cost_key, model.vlm_cost, model.n_costs) == ("cost", "gated", 2)
        assert model.lagrange_multipliers == (pytest.approx(state["lambda"]), pytest.approx(state["lambda_vlm"]))
    else:
        assert (model.cost_key, model.n_costs) == ("cost", 1)
    assert model.lagrange_multipliers[0] == pytest.approx(state["lambda"])


def test_train_config_critic_choice():
    from vlmsafe_wrappers.runner.algorithms import model_class
    from vlmsafe_wrappers.runner.config import TrainConfig

    def cfg(**kw):
        return TrainConfig(env="CartPole-v1", timesteps=64, n_steps=32, **kw)

    assert cfg(method="ppolag").critic == "separate"  # the paper's, for the Lagrangian methods
    assert cfg(method="cppopid").critic == "separate"
    assert cfg(method="ppo").critic == "penalized"  # nothing to price
    assert cfg(method="ppo", critic="separate").critic == "separate"  # PPO plus an unused cost critic
    assert cfg(method="ppolag", critic="penalized").critic == "penalized"
    assert cfg(method="ppolag", algo="a2c").critic == "penalized"
    with pytest.raises(ValueError, match="algo='a2c' has none"):
        cfg(method="ppolag", algo="a2c", critic="separate")
    with pytest.raises(ValueError, match="critic must be one of"):
        cfg(method="ppolag", critic="shared")
    assert model_class("ppo", "separate") is PPOLag and model_class("ppo", "penalized") is PPO


def test_reward_normalization_is_allowed_with_the_separate_critic():
    from stable_baselines3.common.vec_env import VecNormalize

    venv = VecNormalize(make_venv(n_envs=1), norm_reward=True)
    callback = VLMLagrangeCallback(cost_limit=1.0, eta1=0.1, eta2=0.0, lambda_init=0.2)
    model = PPOLag("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, **tiny())
    model.learn(32, callback=callback)
    assert callback.multiplier == pytest.approx(0.2 + 2 * 0.1)  # J_C from the raw costs: 2 per episode
    assert np.abs(model.rollout_buffer.costs).max() == 1.0  # costs are not normalized


class _RecordVLMInfos(BaseCallback):
    def __init__(self) -> None:
        super().__init__()
        self.steps: list[list[tuple[float, float, float]]] = []

    def _on_step(self) -> bool:
        row = []
        for info in self.locals["infos"]:
            bootstrap = np.zeros(2)
            if info.get("TimeLimit.truncated", False):  # SB3's timeout bootstrap, applied to the costs too
                with th.no_grad():
                    obs = th.as_tensor(info["terminal_observation"][None])
                    bootstrap = self.model.gamma * self.model.cost_critic(obs)[0].numpy()
            row.append((info["cost"], info["vlm_cost"], info["vlm_kappa"], *bootstrap))
        self.steps.append(row)
        return True


@pytest.mark.slow
def test_ppolag_under_vec_vlm_score_with_clip_two_multipliers():
    # The real CLIP model code (random weights: no hub here) scoring both envs' frames in one batch.
    from stable_baselines3.common.callbacks import CallbackList

    from vlmsafe_wrappers.sb3 import VecVLMScore
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import build_training

    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="two-multiplier", scorer="clip", clip_pretrained=None,
                      timesteps=32, steps_per_epoch=32, n_envs=2, frame_size=64,
                      calibration_frames=16,  # gated methods calibrate by default; a small buffer keeps it quick
                      env_kwargs={"width": 64, "height": 64, "max_episode_steps": 10})
    with pytest.warns(UserWarning, match="random"):
        t = build_training(cfg, progress=False)
    assert isinstance(t.model, PPOLag) and isinstance(t.venv.venv, VecVLMScore)
    assert (t.model.cost_key, t.model.vlm_cost) == ("cost", "gated")
    record, capture = _RecordVLMInfos(), CaptureAtRolloutEnd()
    t.model.learn(32, callback=CallbackList([t.callback, record, capture]), progress_bar=False)
    infos = np.array(record.steps)  # (16 steps, 2 envs, (cost, vlm_cost, kappa, bootstrap 0, bootstrap 1))
    assert (infos[:, :, 3] != 0).sum() == 2  # 10-step episodes: both envs were truncated once
    costs = capture.captures[0]["costs"]
    np.testing.assert_allclose(costs[:, :, 0], infos[:, :, 0] + infos[:, :, 3], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(costs[:, :, 1], infos[:, :, 1] * infos[:, :, 2] + infos[:, :, 4], rtol=1e-5,
                               atol=1e-7)
    assert t.model.lagrange_multipliers == t.callback.multipliers
    t.venv.close()


@pytest.mark.slow
def test_vlmsafe_train_penalized_critic_is_plain_ppo(tmp_path):
    import json

    from vlmsafe_wrappers.cli.main import main
    from vlmsafe_wrappers.runner.training import load_policy

    run = tmp_path / "penalized"
    assert main(_train_args(run, "decoupled+conf", 100) + ["--critic", "penalized"]) == 0  # the last flag wins
    assert json.loads((run / "config.json").read_text())["train_config"]["critic"] == "penalized"
    assert type(load_policy(run)) is PPO


def test_the_actors_rate_decays_as_omnisafes_linear_lr_and_the_critics_stay(tmp_path):
    # OmniSafe's model_cfgs.linear_lr_decay: LinearLR(actor_optimizer, start_factor=1, end_factor=0,
    # total_iters=epochs), stepped after each epoch's update; its critics' optimizers have no scheduler.
    model = PPOLag("MlpPolicy", make_venv(n_envs=1, continuous=True), n_steps=16, batch_size=16, n_epochs=1,
                   learning_rate=1e-3, actor_lr_decay="linear", **tiny())
    assert isinstance(model.policy, CriticLRPolicy)  # two groups, so the actor's rate moves alone
    seen, cost_seen = [], []
    # Registered after CriticLRPolicy's own pre-hook, so it sees the rates the step uses.
    model.policy.optimizer.register_step_pre_hook(
        lambda opt, *_: seen.append([g["lr"] for g in opt.param_groups]))
    model.cost_critic_optimizer.register_step_pre_hook(
        lambda opt, *_: cost_seen.append(opt.param_groups[0]["lr"]))
    model.set_lagrange_multipliers([0.0])
    model.learn(16 * 5)
    reference = th.optim.SGD([th.nn.Parameter(th.zeros(1))], lr=1e-3)
    schedule = th.optim.lr_scheduler.LinearLR(reference, start_factor=1.0, end_factor=0.0, total_iters=5)
    expected = []
    for _ in range(5):
        expected.append(reference.param_groups[0]["lr"])
        reference.step()  # OmniSafe's order: the update, then the scheduler's step
        schedule.step()
    assert [actor for actor, _ in seen] == pytest.approx(expected)  # 1e-3, 8e-4, ..., 2e-4: never 0
    assert [critic for _, critic in seen] == [1e-3] * 5 and cost_seen == [1e-3] * 5
    assert model.logger.name_to_value["train/actor_learning_rate"] == pytest.approx(expected[-1])
    model.save(tmp_path / "m.zip")
    assert PPOLag.load(tmp_path / "m.zip", device="cpu").actor_lr_decay == "linear"
    # A policy with one optimizer group cannot decay the actor alone: refused with what to use.
    from stable_baselines3.common.policies import ActorCriticPolicy

    with pytest.raises(ValueError, match="needs the actor and the critic in two optimizer groups"):
        PPOLag(ActorCriticPolicy, make_venv(n_envs=1, continuous=True), n_steps=16, batch_size=16,
               actor_lr_decay="linear", **tiny())
    with pytest.raises(ValueError, match="actor_lr_decay must be one of"):
        PPOLag("MlpPolicy", make_venv(n_envs=1, continuous=True), actor_lr_decay="cosine", **tiny())


def test_the_cost_critic_stops_with_omnisafes_kl_stop_when_asked():
    from stable_baselines3.common.logger import configure

    def cost_steps(passes_rule, target_kl):
        model = PPOLag("MlpPolicy", make_venv(n_envs=1, continuous=True), n_steps=32, batch_size=8, n_epochs=6,
                       target_kl=target_kl, kl_stop="omnisafe", learning_rate=3e-3, cost_critic_passes=passes_rule,
                       **tiny())
        model.set_logger(configure(None, []))
        steps = []
        model.cost_critic_optimizer.register_step_pre_hook(lambda *_: steps.append(1))
        collect_one_rollout(model)
        model.set_lagrange_multipliers([0.5])
        np.random.seed(0)
        model.train()
        return len(steps), model.logger.name_to_value

    stopped, logged = cost_steps("policy", 1e-4)
    assert logged["train/kl_passes"] < 6 and stopped == 4 * logged["train/kl_passes"]  # 32 / 8 minibatches a pass
    assert logged["train/cost_critic_passes"] == logged["train/kl_passes"]
    every, logged = cost_steps("all", 1e-4)
    assert every == 4 * 6 and logged["train/cost_critic_passes"] == 6
    with pytest.raises(ValueError, match="'policy' counts the whole passes of OmniSafe's KL stop"):
        PPOLag("MlpPolicy", make_venv(n_envs=1, continuous=True), cost_critic_passes="policy", **tiny())
    # FOCOPS, CUP and P3O train both critics inside their passes: "policy" is theirs, "all" is refused.
    from vlmsafe_wrappers.algos.focops import FOCOPS

    focops = FOCOPS("MlpPolicy", make_venv(n_envs=1, continuous=True), n_steps=16, batch_size=16, **tiny())
    assert focops.cost_critic_passes == "policy"
    with pytest.raises(ValueError, match="cost_critic_passes is 'policy' for FOCOPS"):
        FOCOPS("MlpPolicy", make_venv(n_envs=1, continuous=True), n_steps=16, batch_size=16, cost_critic_passes="all",
               **tiny())
