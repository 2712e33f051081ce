"""FOCOPS, CUP and P3O (OmniSafe's first-order safe baselines on SB3's PPO) against their formulas.

Each loss is checked on fixed tensors against the formula written out here; each algorithm's
``train()`` against one optimizer step on that formula, computed by hand on a copy of the policy
from the rollout buffer's raw arrays; then the multiplier (OmniSafe's Adam Lagrange through the
callback), the KL early stop, save / load, and real training runs through ``train`` and
``vlmsafe train``. The scripted env (tests/helpers_sb3.py) has 8-step episodes with cost 1 on
steps 3 and 6, so J_C = 2 in every rollout whatever the policy does.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.callbacks import CallbackList

from helpers_sb3 import make_venv
from helpers_train import CARREACH, progress_rows, run_config
from vlmsafe_wrappers.algos.cup import CUP, cup_cost_coefficient, cup_projection_loss
from vlmsafe_wrappers.algos.first_order import (
    lagrangian_advantages,
    omnisafe_lagrange,
    per_sample_kl,
    ppo_clip_loss,
)
from vlmsafe_wrappers.algos.focops import FOCOPS, focops_loss
from vlmsafe_wrappers.algos.p3o import P3O, p3o_cost_penalty
from vlmsafe_wrappers.algos.ppolag import NoMultiplierWarning
from vlmsafe_wrappers.lagrange import AnticipatoryLagrange
from vlmsafe_wrappers.sb3.callback import VLMLagrangeCallback

GAMMA, GAE_LAMBDA = 0.9, 0.8
N_ENVS, N_STEPS = 2, 12  # 24 samples per rollout; one 8-step episode finishes in each env


def tiny(**kwargs) -> dict:
    return dict(policy_kwargs=dict(net_arch=[8]), device="cpu", seed=0, gamma=GAMMA, gae_lambda=GAE_LAMBDA,
                n_steps=N_STEPS, **kwargs)


def collect_one_rollout(model) -> None:
    """One rollout through the model's own collect_rollouts, as learn() runs it, without train()."""
    _, callback = model._setup_learn(model.n_steps * model.n_envs, CallbackList([]), reset_num_timesteps=False)
    callback.on_training_start(locals(), globals())
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=model.n_steps)


# ----------------------------------------------------------------------------- the formulas on fixed tensors


def gaussian_kl(mu_p, sd_p, mu_q, sd_q):
    """KL(N(mu_p, sd_p) || N(mu_q, sd_q)) per sample, summed over dimensions, written out."""
    per_dim = th.log(sd_q / sd_p) + (sd_p**2 + (mu_p - mu_q) ** 2) / (2 * sd_q**2) - 0.5
    return per_dim.sum(dim=-1)


def test_per_sample_kl_is_the_closed_form():
    from stable_baselines3.common.distributions import CategoricalDistribution, DiagGaussianDistribution

    mu_p, mu_q = th.tensor([[0.0, 1.0], [0.5, -0.5]]), th.tensor([[1.0, 1.0], [0.0, 0.0]])
    log_sd_p, log_sd_q = th.tensor([0.0, math.log(2.0)]), th.tensor([math.log(0.5), 0.0])
    p = DiagGaussianDistribution(2).proba_distribution(mu_p, log_sd_p)
    q = DiagGaussianDistribution(2).proba_distribution(mu_q, log_sd_q)
    # Row 0: dim 0: log(0.5/1) + (1 + 1)/(2 * 0.25) - 0.5; dim 1: log(1/2) + (4 + 0)/2 - 0.5.
    row0 = (math.log(0.5) + 4.0 - 0.5) + (math.log(0.5) + 2.0 - 0.5)
    row1 = (math.log(0.5) + (1 + 0.25) / 0.5 - 0.5) + (math.log(0.5) + (4 + 0.25) / 2 - 0.5)
    np.testing.assert_allclose(per_sample_kl(p, q).numpy(), [row0, row1], rtol=1e-6)

    logits_p, logits_q = th.log(th.tensor([[0.2, 0.8]])), th.log(th.tensor([[0.5, 0.5]]))
    cp = CategoricalDistribution(2).proba_distribution(logits_p)
    cq = CategoricalDistribution(2).proba_distribution(logits_q)
    expected = 0.2 * math.log(0.2 / 0.5) + 0.8 * math.log(0.8 / 0.5)
    np.testing.assert_allclose(per_sample_kl(cp, cq).numpy(), [expected], rtol=1e-6)


def test_ppo_clip_loss_and_the_lagrangian_mix():
    ratio = th.tensor([0.5, 1.1, 1.5, 0.7])
    adv = th.tensor([1.0, -2.0, 2.0, -1.0])
    # min(r A, clip(r) A): 0.5; min(-2.2, -2.2) = -2.2; min(3.0, 2.4) = 2.4; min(-0.7, -0.8) = -0.8
    assert float(ppo_clip_loss(ratio, adv, 0.2)) == pytest.approx(-(0.5 - 2.2 + 2.4 - 0.8) / 4)
    adv_r, adv_c = th.tensor([1.0, -1.0]), th.tensor([[2.0, 1.0], [0.0, -1.0]])
    lam = th.tensor([0.5, 0.25])
    expected = [(1.0 - 0.5 * 2.0 - 0.25 * 1.0) / 1.75, (-1.0 - 0.0 + 0.25) / 1.75]
    np.testing.assert_allclose(lagrangian_advantages(adv_r, adv_c, lam).numpy(), expected, rtol=1e-6)


def test_focops_loss_drops_states_beyond_the_kl_bound_from_the_gradient():
    ratio = th.tensor([1.0, 1.2, 0.9], requires_grad=True)
    kl = th.tensor([0.01, 0.05, 0.0], requires_grad=True)
    adv = th.tensor([2.0, -1.0, 0.5])
    loss = focops_loss(ratio, kl, adv, focops_lam=1.5, focops_eta=0.02)
    # State 1 has KL 0.05 > 0.02: it leaves the sum, but the mean is still over all 3 states.
    expected = ((0.01 - 1.0 * 2.0 / 1.5) + 0.0 + (0.0 - 0.9 * 0.5 / 1.5)) / 3
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    np.testing.assert_allclose(ratio.grad.numpy(), [-2.0 / 1.5 / 3, 0.0, -0.5 / 1.5 / 3], rtol=1e-6)
    np.testing.assert_allclose(kl.grad.numpy(), [1 / 3, 0.0, 1 / 3], rtol=1e-6)


def _omnisafe_loss_pi(distribution, p_dist, logp_, logp, adv, focops_lam, focops_eta):
    """OmniSafe's FOCOPS._loss_pi (omnisafe @ 15603dd7, first_order/focops.py), transcribed line by line."""
    ratio = th.exp(logp_ - logp)
    kl = th.distributions.kl_divergence(distribution, p_dist).sum(-1, keepdim=True)
    loss = (kl - (1 / focops_lam) * ratio * adv) * (kl.detach() <= focops_eta).type(th.float32)
    return loss.mean()


def test_focops_loss_omnisafe_is_omnisafes_broadcast_computation():
    th.manual_seed(0)
    n, dims = 15, 3
    mean_old, mean = th.randn(n, dims), th.randn(n, dims) * 0.1
    mean.requires_grad_(True)
    std = th.full((n, dims), 0.5)
    old = th.distributions.Normal(mean_old + 0.0, std)
    new = th.distributions.Normal(mean_old + mean, std)
    act = old.sample()
    logp, logp_ = old.log_prob(act).sum(-1), new.log_prob(act).sum(-1)
    adv = th.randn(n)
    reference = _omnisafe_loss_pi(new, old, logp_, logp, adv, 1.5, 0.02)
    ratio = th.exp(logp_ - logp)
    kl = th.distributions.kl_divergence(new, old).sum(-1)
    ours = focops_loss(ratio, kl, adv, 1.5, 0.02, variant="omnisafe")
    assert float(ours) == pytest.approx(float(reference), abs=1e-7)
    per_sample = focops_loss(ratio, kl, adv, 1.5, 0.02)
    assert abs(float(per_sample) - float(ours)) > 1e-4  # the two computations are not the same loss
    outside = (kl.detach() > 0.02)
    assert outside.any()
    # OmniSafe's keeps the advantage gradient of the states outside the KL bound; the per-sample loss drops it.
    g_omni = th.autograd.grad(ours, mean, retain_graph=True)[0]
    g_sample = th.autograd.grad(per_sample, mean)[0]
    assert (g_omni[outside].abs().sum(-1) > 0).all() and (g_sample[outside].abs().sum(-1) == 0).all()


def test_focops_loss_refuses_an_unknown_variant():
    with pytest.raises(ValueError, match="focops_loss must be one of"):
        focops_loss(th.ones(2), th.zeros(2), th.ones(2), 1.5, 0.02, variant="paper")


def test_cup_projection_loss_and_coefficient():
    assert cup_cost_coefficient(0.99, 0.95) == pytest.approx((1 - 0.99 * 0.95) / (1 - 0.99))
    ratio, kl = th.tensor([1.0, 0.8]), th.tensor([0.0, 0.02])
    adv_c, lam = th.tensor([[1.0, 2.0], [-0.5, 0.0]]), th.tensor([0.5, 0.1])
    coef = (1 - 0.9 * 0.8) / (1 - 0.9)
    expected = ((coef * 1.0 * (0.5 * 1.0 + 0.1 * 2.0) + 0.0) + (coef * 0.8 * (0.5 * -0.5) + 0.02)) / 2
    got = cup_projection_loss(ratio, kl, adv_c, lam, cup_cost_coefficient(0.9, 0.8))
    assert float(got) == pytest.approx(expected, rel=1e-6)
    with pytest.raises(ValueError, match="gamma in \\[0, 1\\)"):
        cup_cost_coefficient(1.0, 0.95)


def test_p3o_penalty_is_zero_below_the_budget_and_linear_above():
    ratio, adv_c = th.tensor([1.0, 1.5]), th.tensor([0.2, -0.4])
    surrogate = (1.0 * 0.2 + 1.5 * -0.4) / 2  # -0.2
    assert float(p3o_cost_penalty(ratio, adv_c, 20.0, violation=3.0)) == pytest.approx(20.0 * (surrogate + 3.0))
    assert float(p3o_cost_penalty(ratio, adv_c, 20.0, violation=0.1)) == 0.0  # -0.2 + 0.1 < 0


# ----------------------------------------------------------------------------- train() against a hand step


def rollout_arrays(model):
    """The rollout's arrays, time-major and flat, copied before train() flattens the buffer."""
    buf = model.rollout_buffer
    n = buf.buffer_size * buf.n_envs
    return {
        "obs": th.as_tensor(buf.observations.reshape(n, -1).copy()),
        "actions": th.as_tensor(buf.actions.reshape(n, -1).copy()),
        "old_logp": th.as_tensor(buf.log_probs.reshape(n).copy()),
        "returns": th.as_tensor(buf.returns.reshape(n).copy()),
        "cost_returns": th.as_tensor(buf.cost_returns.reshape(n, -1).copy()),
        "adv_r": buf.advantages.reshape(n).astype(np.float64),
        "adv_c": buf.cost_advantages.reshape(n).astype(np.float64),
    }


def standardized(arrays):
    """OmniSafe's buffer: A_R to zero mean / unit population std over the rollout, A_C centred."""
    adv_r, adv_c = arrays["adv_r"], arrays["adv_c"]
    a_r = (adv_r - adv_r.mean()) / (np.sqrt(((adv_r - adv_r.mean()) ** 2).mean()) + 1e-8)
    return th.as_tensor(a_r, dtype=th.float32), th.as_tensor(adv_c - adv_c.mean(), dtype=th.float32)


def gaussian_params(policy, obs):
    dist = policy.get_distribution(obs).distribution
    return dist.mean, dist.stddev


def hand_step(policy, loss, max_grad_norm):
    policy.optimizer.zero_grad()
    loss.backward()
    th.nn.utils.clip_grad_norm_(policy.parameters(), max_grad_norm)
    policy.optimizer.step()


def hand_main_loss(model, policy, arrays, actor_loss):
    """The main loop's loss: actor + ent_coef * (-entropy) + vf_coef * MSE(returns, V)."""
    entropy = policy.get_distribution(arrays["obs"]).entropy().mean()
    values = policy.predict_values(arrays["obs"]).flatten()
    value_loss = ((arrays["returns"] - values) ** 2).mean()
    return actor_loss - model.ent_coef * entropy + model.vf_coef * value_loss


def hand_cost_critic(model, arrays):
    critic, optimizer = copy.deepcopy((model.cost_critic, model.cost_critic_optimizer))  # one memo: bound together
    loss = ((critic(arrays["obs"]) - arrays["cost_returns"]) ** 2).mean()
    optimizer.zero_grad()
    loss.backward()
    th.nn.utils.clip_grad_norm_(critic.parameters(), model.max_grad_norm)
    optimizer.step()
    return critic


def assert_same_parameters(a, b):
    for (name, p), q in zip(a.named_parameters(), b.parameters()):
        np.testing.assert_allclose(p.detach().numpy(), q.detach().numpy(), rtol=2e-5, atol=1e-7, err_msg=name)


def new_model(cls, **kwargs):
    model = cls("MlpPolicy", make_venv(n_envs=N_ENVS, continuous=True), batch_size=N_ENVS * N_STEPS, n_epochs=1,
                target_kl=None, ent_coef=0.01, **tiny(**kwargs))
    collect_one_rollout(model)
    return model


def test_focops_update_is_one_step_on_its_formula():
    # A large step, so that the KL after it is far above float32's rounding of the KL formula.
    model = new_model(FOCOPS, focops_lam=1.3, focops_eta=0.05, learning_rate=0.03)
    nu = 0.7
    model.set_lagrange_multipliers([nu])
    arrays = rollout_arrays(model)
    a_r, a_c = standardized(arrays)
    old, policy = copy.deepcopy(model.policy), copy.deepcopy(model.policy)
    mu0, sd0 = (t.detach() for t in gaussian_params(old, arrays["obs"]))

    dist = policy.get_distribution(arrays["obs"])
    ratio = th.exp(dist.log_prob(arrays["actions"]) - arrays["old_logp"])
    mu, sd = gaussian_params(policy, arrays["obs"])
    kl = gaussian_kl(mu, sd, mu0, sd0)  # KL(pi || pi_old) per state
    advantage = (a_r - nu * a_c) / (1 + nu)
    inside = (kl.detach() <= 0.05).float()
    actor = ((kl - ratio * advantage / 1.3) * inside).mean()
    hand_step(policy, hand_main_loss(model, policy, arrays, actor), model.max_grad_norm)
    critic = hand_cost_critic(model, arrays)

    model.train()
    assert_same_parameters(model.policy, policy)
    assert_same_parameters(model.cost_critic, critic)
    # The early-stop statistic: mean KL(pi_old || pi) over the rollout after the pass.
    with th.no_grad():
        mu1, sd1 = (t.double() for t in gaussian_params(policy, arrays["obs"]))
        rollout_kl = float(gaussian_kl(mu0.double(), sd0.double(), mu1, sd1).mean())
    assert rollout_kl > 1e-4
    assert model.logger.name_to_value["train/kl"] == pytest.approx(rollout_kl, rel=1e-3)
    assert model.logger.name_to_value["train/lagrange_multiplier"] == nu


def test_cup_update_is_improvement_then_projection():
    model = new_model(CUP)
    nu = 0.6
    model.set_lagrange_multipliers([nu])
    arrays = rollout_arrays(model)
    a_r, a_c = standardized(arrays)
    policy = copy.deepcopy(model.policy)

    # Stage 1: PPO's clipped surrogate on A_R alone (the multiplier does not enter it).
    dist = policy.get_distribution(arrays["obs"])
    ratio = th.exp(dist.log_prob(arrays["actions"]) - arrays["old_logp"])
    clipped = th.clamp(ratio, 0.8, 1.2)
    actor = -th.min(ratio * a_r, clipped * a_r).mean()
    hand_step(policy, hand_main_loss(model, policy, arrays, actor), model.max_grad_norm)
    critic = hand_cost_critic(model, arrays)

    # Stage 2: stay near pi_half, ratio against the behaviour policy, cost advantage weighted by nu.
    mu_half, sd_half = (t.detach() for t in gaussian_params(policy, arrays["obs"]))
    dist = policy.get_distribution(arrays["obs"])
    ratio = th.exp(dist.log_prob(arrays["actions"]) - arrays["old_logp"])
    mu, sd = gaussian_params(policy, arrays["obs"])
    coef = (1 - GAMMA * GAE_LAMBDA) / (1 - GAMMA)
    projection = (nu * coef * ratio * a_c + gaussian_kl(mu, sd, mu_half, sd_half)).mean()
    hand_step(policy, projection, model.max_grad_norm)

    model.train()
    assert_same_parameters(model.policy, policy)
    assert_same_parameters(model.cost_critic, critic)
    assert model.logger.name_to_value["cup/cost_coefficient"] == pytest.approx(coef)


def test_p3o_update_is_one_step_on_the_exact_penalty():
    model = new_model(P3O, cost_limit=1.0, p3o_kappa=3.0)
    assert model.episode_cost_estimate() == (2.0, "finished")  # J_C = 2 > d = 1: the penalty is active
    arrays = rollout_arrays(model)
    a_r, a_c = standardized(arrays)
    policy = copy.deepcopy(model.policy)
    dist = policy.get_distribution(arrays["obs"])
    ratio = th.exp(dist.log_prob(arrays["actions"]) - arrays["old_logp"])
    reward = -th.min(ratio * a_r, th.clamp(ratio, 0.8, 1.2) * a_r).mean()
    penalty = 3.0 * th.clamp((ratio * a_c).mean() + (2.0 - 1.0), min=0.0)
    hand_step(policy, hand_main_loss(model, policy, arrays, reward + penalty), model.max_grad_norm)
    critic = hand_cost_critic(model, arrays)

    model.train()
    assert_same_parameters(model.policy, policy)
    assert_same_parameters(model.cost_critic, critic)
    logged = model.logger.name_to_value
    assert logged["p3o/violation"] == 1.0 and logged["p3o/ep_cost_source"] == 0
    assert logged["p3o/cost_penalty"] == pytest.approx(penalty.item(), rel=1e-5)
    # The rollout's episodes are consumed: with none finished next time, the last estimate stands.
    assert model.episode_cost_estimate() == (2.0, "previous")


def test_the_kl_early_stop_ends_each_stage_after_the_pass_that_crossed_it():
    def passes(cls, target_kl):
        model = cls("MlpPolicy", make_venv(n_envs=N_ENVS, continuous=True), batch_size=6, n_epochs=4,
                    target_kl=target_kl, **tiny())
        collect_one_rollout(model)
        model.set_lagrange_multipliers([0.5])
        before = model._n_updates
        model.train()
        return model._n_updates - before, model.logger.name_to_value

    assert passes(FOCOPS, None)[0] == 4
    n, logged = passes(FOCOPS, 1e-12)  # any move crosses it
    assert n == 1 and logged["train/stop_epoch"] == 1 and logged["train/kl"] > 1e-12
    n, logged = passes(CUP, 1e-12)
    assert n == 1 and logged["cup/projection_epochs"] == 1
    assert passes(CUP, None)[1]["cup/projection_epochs"] == 4


# ----------------------------------------------------------------------------- the multiplier, errors, save / load


def test_callback_runs_omnisafes_adam_lagrange_for_focops_and_cup():
    for cls in (FOCOPS, CUP):
        model = cls("MlpPolicy", make_venv(n_envs=1), batch_size=6, n_epochs=1, **tiny())
        callback = VLMLagrangeCallback(rule=omnisafe_lagrange(cost_limit=1.0))
        model.learn(3 * N_STEPS, callback=callback)
        # Adam (betas 0.9, 0.999, eps 1e-8, lr 0.035) on loss -nu (J_C - d): gradient -(2 - 1) each epoch.
        nu, m, v = 0.001, 0.0, 0.0
        for t in (1, 2, 3):  # every 12-step rollout ends an 8-step episode (J_C = 2)
            g = -(2.0 - 1.0)
            m, v = 0.9 * m + 0.1 * g, 0.999 * v + 0.001 * g * g
            nu = min(max(nu - 0.035 * (m / (1 - 0.9**t)) / (math.sqrt(v / (1 - 0.999**t)) + 1e-8), 0.0), 2.0)
        assert callback.multiplier == pytest.approx(nu, rel=1e-9)
        assert model.lagrange_multipliers == (callback.multiplier,)


def test_focops_without_a_multiplier_source_warns_and_p3o_refuses_one():
    model = FOCOPS("MlpPolicy", make_venv(n_envs=1), batch_size=12, n_epochs=1, **tiny())
    with pytest.warns(NoMultiplierWarning, match="omnisafe_lagrange"):
        model.learn(N_STEPS)
    p3o = P3O("MlpPolicy", make_venv(n_envs=1), batch_size=12, n_epochs=1, cost_limit=1.0, **tiny())
    with pytest.raises(ValueError, match="P3O has no Lagrange multiplier"):
        p3o.learn(N_STEPS, callback=VLMLagrangeCallback(cost_limit=1.0, eta2=0.0))
    p3o.learn(N_STEPS, callback=VLMLagrangeCallback(rule=AnticipatoryLagrange(cost_limit=1.0, eta1=0.0, eta2=0.0,
                                                                              init=0.0)))


@pytest.mark.parametrize("make, match", [
    (lambda v: FOCOPS("MlpPolicy", v, focops_lam=0.0), "focops_lam"),
    (lambda v: FOCOPS("MlpPolicy", v, focops_eta=-0.1), "focops_eta"),
    (lambda v: FOCOPS("MlpPolicy", v, target_kl=0.0), "target_kl"),
    (lambda v: CUP("MlpPolicy", v, gamma=1.0), "gamma in \\[0, 1\\)"),
    (lambda v: P3O("MlpPolicy", v, p3o_kappa=0.0), "p3o_kappa"),
    (lambda v: P3O("MlpPolicy", v, cost_limit=-1.0), "cost_limit"),
    (lambda v: P3O("MlpPolicy", v, vlm_cost="mean"), "one cost"),
])
def test_bad_arguments_are_refused_at_construction(make, match):
    with pytest.raises(ValueError, match=match):
        make(make_venv(n_envs=1))


@pytest.mark.parametrize("cls", [FOCOPS, CUP, P3O])
def test_save_and_load_keep_each_algorithms_own_state(tmp_path, cls):
    own = {FOCOPS: dict(focops_lam=1.1, focops_eta=0.03), CUP: {}, P3O: dict(p3o_kappa=7.0, cost_limit=1.0)}[cls]
    model = cls("MlpPolicy", make_venv(n_envs=1), batch_size=12, n_epochs=2, **tiny(**own))
    rule = (AnticipatoryLagrange(cost_limit=1.0, eta1=0.0, eta2=0.0, init=0.0) if cls is P3O
            else omnisafe_lagrange(cost_limit=1.0))
    model.learn(2 * N_STEPS, callback=VLMLagrangeCallback(rule=rule))
    model.save(tmp_path / "model.zip")
    loaded = cls.load(tmp_path / "model.zip", env=make_venv(n_envs=1), device="cpu")
    assert type(loaded) is cls
    for key, value in own.items():
        assert getattr(loaded, key) == value
    assert loaded.lagrange_multipliers == model.lagrange_multipliers
    if cls is CUP:
        assert loaded.cost_coefficient == pytest.approx((1 - GAMMA * GAE_LAMBDA) / (1 - GAMMA))
    if cls is P3O:
        assert loaded._last_episode_cost == model._last_episode_cost == 2.0
    assert (loaded.n_epochs, loaded.target_kl, loaded.max_grad_norm) == (model.n_epochs, model.target_kl, 40.0)
    for a, b in ((model.policy, loaded.policy), (model.cost_critic, loaded.cost_critic)):
        for (name, p), q in zip(a.state_dict().items(), b.state_dict().values()):
            assert th.equal(p, q), name
    assert loaded.cost_critic_optimizer.state_dict()["state"].keys() == \
        model.cost_critic_optimizer.state_dict()["state"].keys()
    loaded.learn(N_STEPS, reset_num_timesteps=False, callback=VLMLagrangeCallback(rule=copy.deepcopy(rule)))


# ----------------------------------------------------------------------------- the toolkit: config, training, CLI


def test_methods_resolve_to_their_algorithms_with_omnisafes_defaults():
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import make_rule

    expected = {"focops": (40, 0.02), "cup": (40, 0.01), "p3o": (10, 0.02)}
    for name, (n_epochs, target_kl) in expected.items():
        cfg = TrainConfig(env=CARREACH, method=name, n_steps=128)
        assert (cfg.algo, cfg.critic) == (name, "separate")
        kwargs = cfg.algo_kwargs
        assert (kwargs["n_epochs"], kwargs["target_kl"], kwargs["max_grad_norm"], kwargs["learning_rate"],
                kwargs["batch_size"], kwargs["gamma"], kwargs["gae_lambda"]) == \
            (n_epochs, target_kl, 40.0, 3e-4, 64, 0.99, 0.95)
        assert cfg.policy_kwargs == {"activation": "tanh", "net_arch": [64, 64]}
    omnisafe = omnisafe_lagrange(cost_limit=25.0).config()
    assert omnisafe == {"cost_limit": 25.0, "eta1": 0.035, "eta2": 0.0, "tau": 0.5, "init": 0.001, "upper": 2.0,
                        "optimizer": "adam"}
    for name in ("focops", "cup"):
        assert make_rule(TrainConfig(env=CARREACH, method=name).get_method()).config() == omnisafe
    assert make_rule(TrainConfig(env=CARREACH, method="p3o").get_method()).values == (0.0,)
    with pytest.raises(ValueError, match="focops_lam \\(in --hyper\\)"):
        TrainConfig(env=CARREACH, method="focops", algo_kwargs={"focops_lam": 2.0})


def test_a_sweep_grid_over_focops_lam_resolves_each_method_to_its_algorithm():
    from vlmsafe_wrappers.runner.sweep import SweepConfig

    sweep = SweepConfig.from_dict({"envs": [CARREACH], "methods": ["ppolag", "focops", "cup", "p3o"],
                                   "train": {"preset": "paper"}, "grid": {"focops_lam": [1.0, 1.5]}})
    trials = sweep.trials()
    algos = {t.method: t.train_config["algo"] for t in trials}
    assert algos == {"ppolag": "ppo", "focops": "focops", "cup": "cup", "p3o": "p3o"}
    assert sorted(t.train_config["hyper"]["focops_lam"] for t in trials if t.method == "focops") == [1.0, 1.5]
    assert [t.method for t in trials].count("cup") == 1


@pytest.mark.slow
@pytest.mark.parametrize("method", ["focops", "cup", "p3o"])
def test_train_writes_a_run_of_each_method_on_carreach(tmp_path, method):
    from vlmsafe_wrappers.runner.checkpoint import CheckpointStore
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import load_policy, train

    hyper = {"focops": {"focops_lam": 1.2}, "cup": {}, "p3o": {"p3o_kappa": 5.0}}[method]
    cfg = TrainConfig(env=CARREACH, method=method, n_steps=64, timesteps=128, hyper=hyper, checkpoint_every=64,
                      algo_kwargs={"n_epochs": 2}, env_kwargs={"max_episode_steps": 40})
    out = tmp_path / method
    train(cfg, out, progress_bar=False)
    model = load_policy(out)
    assert type(model).__name__ == {"focops": "FOCOPS", "cup": "CUP", "p3o": "P3O"}[method]
    for key, value in hyper.items():
        assert getattr(model, key) == value
    rows = progress_rows(out)
    assert len(rows) == 2 and all(row["train/kl"] != "" for row in rows[1:])
    lagrange = CheckpointStore(out / "checkpoints").latest().read_json("lagrange.json")
    assert lagrange["rule"]["config"]["optimizer"] == ("sgd" if method == "p3o" else "adam")


@pytest.mark.slow
def test_vlmsafe_train_method_focops_and_resume(tmp_path):
    import json

    from vlmsafe_wrappers.cli.main import main

    out = tmp_path / "focops"

    def vlmsafe_train(timesteps: int, *extra: str) -> None:  # in this process: the CLI without its start-up
        assert main(["train", "--env", CARREACH, "--method", "focops", "--timesteps", str(timesteps), "--n-steps",
                     "50", "--n-epochs", "2", "--cost-limit", "0.5", "--env-kwargs",
                     json.dumps({"max_episode_steps": 40}), "--out", str(out), "--no-progress", *extra]) == 0

    vlmsafe_train(100)  # --method focops picks FOCOPS, no --algo
    config = run_config(out)
    assert config["train_config"]["algo"] == "focops"
    assert config["method_config"]["hyper"]["focops_eta"] == 0.02
    vlmsafe_train(150, "--resume")
    rows = progress_rows(out)
    assert [int(r["time/total_timesteps"]) for r in rows] == [50, 100, 150]
    # OmniSafe's Lagrange across the resume: Adam on -nu (J_C - d), the moments restored from lagrange.json.
    nu, m, v = 0.001, 0.0, 0.0
    for t, row in enumerate(rows, start=1):
        g = -(float(row["safety/ep_cost_mean"]) - 0.5)  # 40-step episodes end in every 50-step rollout
        m, v = 0.9 * m + 0.1 * g, 0.999 * v + 0.001 * g * g
        nu = min(max(nu - 0.035 * (m / (1 - 0.9**t)) / (math.sqrt(v / (1 - 0.999**t)) + 1e-8), 0.0), 2.0)
        assert float(row["safety/lambda"]) == pytest.approx(nu, abs=1e-9)
