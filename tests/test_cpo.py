"""CPO: the trust-region step against scipy's SLSQP on small quadratic problems, the line search,
the cost GAE against a hand computation, and the algorithm on real SB3 environments."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from vlmsafe_wrappers.algos.cpo import CASES, CPO, CostRolloutBuffer, cpo_direction, cpo_line_search, cpo_step
from helpers_sb3 import COST_EVERY, EPISODE_LEN, ScriptedCostEnv

torch.set_num_threads(1)


def slsqp_qcqp(h, g, b, c, delta):
    """max g.x  s.t.  c + b.x <= 0,  x.H.x / 2 <= delta, H = diag(h), solved by SLSQP from several starts."""
    cons = [{"type": "ineq", "fun": lambda x: delta - 0.5 * np.sum(h * x * x), "jac": lambda x: -h * x},
            {"type": "ineq", "fun": lambda x: -(c + b @ x), "jac": lambda x: -b}]
    best = None
    rng = np.random.default_rng(0)
    for x0 in [np.zeros_like(g)] + [rng.normal(size=g.shape) * 0.1 for _ in range(4)]:
        res = minimize(lambda x: -(g @ x), x0, jac=lambda x: -g, constraints=cons, method="SLSQP",
                       options={"ftol": 1e-14, "maxiter": 1000})
        feasible = cons[0]["fun"](res.x) > -1e-9 and cons[1]["fun"](res.x) > -1e-9
        # status 8 ("positive directional derivative") is SLSQP at the optimum within rounding
        if res.status in (0, 8) and feasible and (best is None or -res.fun > -best.fun):
            best = res
    assert best is not None, "SLSQP found no feasible point"
    return best.x


def slsqp_min_cost(h, b, delta):
    """min b.x  s.t.  x.H.x / 2 <= delta: the infeasible-recovery step."""
    cons = [{"type": "ineq", "fun": lambda x: delta - 0.5 * np.sum(h * x * x), "jac": lambda x: -h * x}]
    res = minimize(lambda x: b @ x, np.zeros_like(b), jac=lambda x: b, constraints=cons, method="SLSQP",
                   options={"ftol": 1e-14, "maxiter": 1000})
    assert res.status in (0, 8) and cons[0]["fun"](res.x) > -1e-9, res.message
    return res.x


def solve(h, g, b, c, delta):
    t = lambda a: torch.tensor(a, dtype=torch.float64)
    return cpo_direction(t(g), t(b), t(g / h), t(b / h), c, delta)


# (h, g, b, c, delta, expected case); r = g.H^-1.b of either sign
PROBLEMS = {
    "feasible, constraint inactive": (np.array([2.0, 0.5]), np.array([1.0, 0.3]), np.array([0.2, 1.0]), -5.0, 0.05, 3),
    "feasible, constraint active, r > 0": (np.array([2.0, 0.5]), np.array([1.0, 0.3]), np.array([0.5, 1.0]), -0.1, 0.05, 2),
    "feasible, constraint active, r < 0": (np.array([1.0, 3.0]), np.array([1.0, -1.0]), np.array([-0.2, 1.5]), -0.05, 0.1, 2),
    "infeasible, recoverable": (np.array([2.0, 0.5]), np.array([1.0, 0.3]), np.array([0.5, 1.0]), 0.1, 0.05, 1),
    "infeasible, recoverable, 3-D": (np.array([1.0, 2.0, 4.0]), np.array([0.5, 1.0, -0.3]), np.array([1.0, -0.5, 0.8]),
                                      0.2, 0.1, 1),
}


@pytest.mark.parametrize("name", list(PROBLEMS))
def test_cpo_direction_solves_the_qcqp(name):
    h, g, b, c, delta, case = PROBLEMS[name]
    step = solve(h, g, b, c, delta)
    assert step.case == case
    expected = slsqp_qcqp(h, g, b, c, delta)
    np.testing.assert_allclose(step.direction.numpy(), expected, atol=2e-5)


def test_feasible_inactive_step_is_the_trpo_step():
    h, g, b, c, delta, _ = PROBLEMS["feasible, constraint inactive"]
    step = solve(h, g, b, c, delta)
    x = g / h
    np.testing.assert_allclose(step.direction.numpy(), math.sqrt(2 * delta / (g @ x)) * x, rtol=1e-12)
    assert step.nu_star == 0.0


def test_constraint_active_step_lies_on_both_boundaries():
    h, g, b, c, delta, _ = PROBLEMS["feasible, constraint active, r > 0"]
    x = solve(h, g, b, c, delta).direction.numpy()
    assert c + b @ x == pytest.approx(0.0, abs=1e-12)
    assert 0.5 * np.sum(h * x * x) == pytest.approx(delta, rel=1e-9)


def test_infeasible_recovery_is_the_pure_cost_decrease():
    h, g, b, delta = np.array([2.0, 0.5]), np.array([1.0, 0.3]), np.array([0.5, 1.0]), 0.05
    step = solve(h, g, b, 5.0, delta)  # c far above any reachable decrease
    assert step.case == 0
    p = b / h
    np.testing.assert_allclose(step.direction.numpy(), -math.sqrt(2 * delta / (b @ p)) * p, rtol=1e-12)
    np.testing.assert_allclose(step.direction.numpy(), slsqp_min_cost(h, b, delta), atol=2e-5)


def test_no_cost_gradient_gives_trpo_when_feasible_and_an_error_when_not():
    h, g, delta = np.array([1.0, 2.0]), np.array([0.4, 0.2]), 0.01
    step = solve(h, g, np.zeros(2), -1.0, delta)
    assert step.case == 4
    np.testing.assert_allclose(step.direction.numpy(), math.sqrt(2 * delta / (g @ (g / h))) * g / h, rtol=1e-12)
    with pytest.raises(ValueError, match="no gradient"):
        solve(h, g, np.zeros(2), 1.0, delta)


def test_random_problems_match_slsqp():
    rng = np.random.default_rng(1)
    seen = set()
    for _ in range(60):
        n = int(rng.integers(2, 4))
        h = rng.uniform(0.3, 3.0, n)
        g, b = rng.normal(size=n), rng.normal(size=n)
        delta, c = float(rng.uniform(0.01, 0.2)), float(rng.normal() * 0.4)
        step = solve(h, g, b, c, delta)
        seen.add(step.case)
        expected = slsqp_min_cost(h, b, delta) if step.case == 0 else slsqp_qcqp(h, g, b, c, delta)
        np.testing.assert_allclose(step.direction.numpy(), expected, atol=5e-5, err_msg=f"case {step.case}")
    assert {0, 1, 2, 3} <= seen


def test_cpo_step_conjugate_gradient_matches_the_exact_solves():
    h = np.array([3.0, 0.7, 1.5])
    g, b = np.array([0.3, -0.2, 0.5]), np.array([0.1, 0.4, -0.2])
    t = lambda a: torch.tensor(a, dtype=torch.float64)
    step, x, p = cpo_step(t(g), t(b), -0.02, 0.05, hvp=lambda v: t(h) * v, cg_max_steps=10)
    np.testing.assert_allclose(x.numpy(), g / h, rtol=1e-10)
    np.testing.assert_allclose(p.numpy(), b / h, rtol=1e-10)
    np.testing.assert_allclose(step.direction.numpy(), solve(h, g, b, -0.02, 0.05).direction.numpy(), rtol=1e-9)


def test_line_search_checks_kl_cost_and_reward():
    # KL 0.04 f^2 > 0.01 for f = 1, 0.8, 0.8^2, 0.8^3; the 5th try, f = 0.8^4, fits.
    assert cpo_line_search(lambda f: (0.04 * f * f, 1.0, 0.0), case=3, c=-1.0, target_kl=0.01) == (
        pytest.approx(0.8 ** 4, rel=1e-12), 5)
    # The cost surrogate may rise by the slack -c = 0.1 when feasible: rise 0.3 f accepted once 0.3 f <= 0.1.
    frac, _ = cpo_line_search(lambda f: (0.0, 1.0, 0.3 * f), case=2, c=-0.1, target_kl=0.01)
    assert 0.3 * frac <= 0.1 < 0.3 * frac / 0.8
    # Over budget (c > 0) no rise at all is allowed.
    assert cpo_line_search(lambda f: (0.0, 1.0, 1e-6), case=1, c=0.5, target_kl=0.01) == (0.0, 10)
    # A falling reward surrogate is refused in the feasible cases and ignored in the recovery cases.
    assert cpo_line_search(lambda f: (0.0, -1.0, -0.1), case=2, c=-0.1, target_kl=0.01)[0] == 0.0
    assert cpo_line_search(lambda f: (0.0, -1.0, -0.1), case=0, c=0.5, target_kl=0.01) == (1.0, 1)
    # A non-finite KL is never accepted.
    assert cpo_line_search(lambda f: (float("nan"), 1.0, 0.0), case=3, c=-1.0, target_kl=0.01)[0] == 0.0


def hand_gae(x, v, last_v, starts, last_done, gamma, lam):
    """GAE written out for one env: x the per-step signal, v the values, starts the episode starts."""
    adv, running = np.zeros(len(x)), 0.0
    for t in reversed(range(len(x))):
        nonterminal = 1.0 - (last_done if t == len(x) - 1 else starts[t + 1])
        next_v = last_v if t == len(x) - 1 else v[t + 1]
        running = x[t] + gamma * next_v * nonterminal - v[t] + gamma * lam * nonterminal * running
        adv[t] = running
    return adv


def test_buffer_costs_and_cost_gae_against_a_hand_computation():
    """Costs read from infos, stored in order, and GAE on them, with V_C from the model's critic."""
    n_steps = 20  # 2.5 episodes of the 8-step scripted env
    model = CPO("MlpPolicy", ScriptedCostEnv(), cost_limit=1.0, n_steps=n_steps, batch_size=n_steps, seed=0,
                gamma=0.9, gae_lambda=0.8, device="cpu")
    captured = {}
    original_train = model.train

    def train_and_capture():
        buffer = model.rollout_buffer
        captured["costs"] = buffer.costs[:, 0, 0].copy()  # (steps, envs, n_costs) before get()
        captured["starts"] = buffer.episode_starts[:, 0].copy()
        captured["last_done"] = float(model._last_episode_starts[0])
        values, last = model._cost_values_of_buffer()
        captured["values"], captured["last"] = values[:, 0], float(last[0])
        original_train()
        captured["adv"] = buffer.cost_advantages[:, 0].copy()  # flattened by get(): (steps * envs, 1)
        captured["returns"] = buffer.cost_returns[:, 0].copy()
        captured["jc"] = model.logger.name_to_value["cpo/ep_cost"]

    model.train = train_and_capture
    model.learn(n_steps)
    steps_in_episode = np.arange(n_steps) % EPISODE_LEN + 1
    expected_costs = (steps_in_episode % COST_EVERY == 0).astype(float)
    np.testing.assert_array_equal(captured["costs"], expected_costs)
    expected_adv = hand_gae(expected_costs, captured["values"], captured["last"], captured["starts"],
                            captured["last_done"], 0.9, 0.8)
    np.testing.assert_allclose(captured["adv"], expected_adv, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(captured["returns"], expected_adv + captured["values"], rtol=1e-5, atol=1e-6)
    assert captured["jc"] == 2.0  # two full episodes with cost 1 on steps 3 and 6


class CostlyBanditEnv(gym.Env):
    """Constant observation; action 1 earns reward 1 and cost 1, action 0 nothing. 10-step episodes."""

    observation_space = gym.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.ones(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        a = int(action)
        return np.ones(1, dtype=np.float32), float(a), False, self.t >= 10, {"cost": float(a)}


def p_costly(model) -> float:
    obs = torch.ones(1, 1)
    with torch.no_grad():
        return float(model.policy.get_distribution(obs).distribution.probs[0, 1])


def test_cpo_lowers_the_costly_action_where_trpo_raises_it():
    """Over budget (J_C ~ 5 > d = 1), CPO steps to decrease cost; TRPO on the same env chases the reward."""
    from sb3_contrib import TRPO

    kwargs = dict(n_steps=200, batch_size=200, seed=0, device="cpu", target_kl=0.02)
    cpo = CPO("MlpPolicy", CostlyBanditEnv(), cost_limit=1.0, **kwargs)
    trpo = TRPO("MlpPolicy", CostlyBanditEnv(), **kwargs)
    start = p_costly(cpo)
    assert start == pytest.approx(p_costly(trpo), abs=0.05)
    cpo.learn(1000)
    trpo.learn(1000)
    assert cpo.last_step.case in (0, 1)
    assert p_costly(cpo) < start - 0.1
    assert p_costly(trpo) > start + 0.1


def test_missing_cost_key_is_a_clear_error():
    model = CPO("MlpPolicy", ScriptedCostEnv(write_cost=False), n_steps=16, batch_size=16, device="cpu")
    with pytest.raises(KeyError, match=r"info\['cost'\].*CostBudget"):
        model.learn(16)


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="cost_normalization"):
        CPO("MlpPolicy", ScriptedCostEnv(), cost_normalization="per-step", n_steps=16, batch_size=16)
    with pytest.raises(ValueError, match="rollout_buffer_class"):
        from stable_baselines3.common.buffers import RolloutBuffer

        CPO("MlpPolicy", ScriptedCostEnv(), rollout_buffer_class=RolloutBuffer, n_steps=16, batch_size=16)
    with pytest.raises(ValueError, match="cost_limit"):
        CPO("MlpPolicy", ScriptedCostEnv(), cost_limit=-1.0, n_steps=16, batch_size=16)


def test_save_load_keeps_the_cost_critic_and_the_episode_cost(tmp_path):
    model = CPO("MlpPolicy", ScriptedCostEnv(continuous=True), cost_limit=1.0, n_steps=32, batch_size=32, seed=0,
                device="cpu")
    model.learn(64)
    model.save(tmp_path / "cpo.zip")
    loaded = CPO.load(tmp_path / "cpo.zip", env=ScriptedCostEnv(continuous=True), device="cpu")
    for (name, a), (_, b) in zip(model.cost_critic.state_dict().items(), loaded.cost_critic.state_dict().items()):
        torch.testing.assert_close(a, b, msg=name)
    assert tuple(loaded._last_episode_cost) == tuple(model._last_episode_cost) == (2.0, 8.0)
    assert loaded.episode_cost_estimate() == (2.0, 8.0, "previous")
    assert loaded.cost_optimizer.state_dict()["state"], "the cost critic's Adam moments were not restored"
    loaded.learn(32, reset_num_timesteps=False)
    assert isinstance(loaded.rollout_buffer, CostRolloutBuffer)


def test_cost_window_sets_the_constraint_from_the_last_episodes_and_is_saved(tmp_path):
    """cost_window=3: c = J_C - d with J_C over the last 3 finished episodes, across rollouts (OmniSafe's)."""
    episodes = []

    class Recorded(CostlyBanditEnv):  # a random policy's 10-step episodes cost 0..10
        def step(self, action):
            out = super().step(action)
            self.cost = (0.0 if self.t == 1 else self.cost) + float(action)
            if self.t == 10:
                episodes.append(self.cost)
            return out

    model = CPO("MlpPolicy", Recorded(), cost_limit=1.0, cost_window=3, cost_normalization="none", n_steps=20,
                batch_size=20, seed=0, device="cpu")
    seen = []
    original_train = model.train

    def train_and_capture():
        original_train()
        seen.append((model.logger.name_to_value["cpo/ep_cost"], model.logger.name_to_value["cpo/c"],
                     model.logger.name_to_value["cpo/ep_cost_source"]))

    model.train = train_and_capture
    model.learn(80)
    assert len(episodes) == 8 and len(set(episodes)) > 1
    expected = [float(np.mean(episodes[: 2 * k][-3:])) for k in range(1, 5)]
    assert [jc for jc, _, _ in seen] == pytest.approx(expected, abs=1e-12)
    assert [c for _, c, _ in seen] == pytest.approx([jc - 1.0 for jc in expected], abs=1e-12)
    assert {source for _, _, source in seen} == {3}

    model.save(tmp_path / "cpo.zip")
    loaded = CPO.load(tmp_path / "cpo.zip", env=CostlyBanditEnv(), device="cpu")
    assert loaded.cost_window == 3
    assert loaded.episode_cost_estimate() == (pytest.approx(np.mean(episodes[-3:]), abs=1e-12), 10.0, "window")
    with pytest.raises(ValueError, match="cost_window must be"):
        CPO("MlpPolicy", CostlyBanditEnv(), cost_window=0, n_steps=20, batch_size=20)


# --------------------------------------------------------------------------- end to end, as a user runs it

E2E = {
    "cpo": [],
    "cpo-decoupled": ["--scorer", "oracle"],
    # the coupled-softmax methods need CLIP (the oracle has no softmax); random weights, every 10th frame rendered and scored
    "cpo-clg": ["--scorer", "clip", "--frame-every", "10"],
    "cpo-coupled": ["--scorer", "clip", "--frame-every", "10"],
}


@pytest.mark.slow
@pytest.mark.parametrize("method", list(E2E))
def test_vlmsafe_train_runs_and_resumes_each_cpo_method(tmp_path, method):
    from helpers_train import progress_rows, run_config, vlmsafe_train

    from helpers_train import random_clip_config

    out = tmp_path / method
    extra = ["--algo", "cpo", *E2E[method]]
    if "clip" in extra:
        extra += ["--config", str(random_clip_config(tmp_path))]
    vlmsafe_train(out, method, *extra, timesteps=200)
    rows = progress_rows(out)
    assert [int(r["time/total_timesteps"]) for r in rows] == [100, 200]
    # SB3 writes a rollout's row before its update, so the first update's cpo/* keys are in row 2
    assert rows[0]["cpo/case"] == "" and float(rows[1]["cpo/case"]) in CASES
    assert run_config(out)["train_config"]["algo"] == "cpo"
    first_critic = CPO.load(out / "model.zip", device="cpu").cost_critic.state_dict()

    vlmsafe_train(out, method, *extra, timesteps=300, resume=True)
    rows = progress_rows(out)
    assert [int(r["time/total_timesteps"]) for r in rows] == [100, 200, 300]
    resumed = CPO.load(out / "model.zip", device="cpu")
    assert resumed.cost_key == ("shaped_cost" if method in ("cpo-coupled", "cpo-decoupled") else "cost")
    assert resumed._n_updates == 3
    # the third update trained the cost critic it had saved, not a fresh one
    changed = [not torch.equal(first_critic[k], v) for k, v in resumed.cost_critic.state_dict().items()]
    assert any(changed)


def test_cpo_methods_run_on_cpo_and_only_they_do():
    from vlmsafe_wrappers.runner.config import TrainConfig

    # The method picks its algorithm (issue 18): no --algo cpo needed, and an explicit one is the same.
    assert TrainConfig(env="CartPole-v1", method="cpo", n_steps=32).algo == "cpo"
    assert TrainConfig(env="CartPole-v1", method="cpo", algo="cpo", n_steps=32).algo == "cpo"
    with pytest.raises(ValueError, match=r"method 'cpo' runs on CPO, not algo='ppo' \(--algo\)"):
        TrainConfig(env="CartPole-v1", method="cpo", algo="ppo", n_steps=32)
    with pytest.raises(ValueError, match=r"algo='cpo' \(--algo\) is the algorithm of the methods \['cpo'"):
        TrainConfig(env="CartPole-v1", method="ppolag", algo="cpo", n_steps=32)


def test_with_an_inactive_constraint_cpo_trains_like_trpo():
    """d far above any episode cost (case 3 every update): the same seed gives TRPO's policy."""
    import vlmsafe_wrappers as vw
    from sb3_contrib import TRPO

    def env():
        return vw.CostBudget(gym.make("CartPole-v1"), cost_limit=1e6, cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.1))

    kwargs = dict(n_steps=128, batch_size=64, seed=3, device="cpu", n_critic_updates=2)
    cpo = CPO("MlpPolicy", env(), cost_limit=1e6, **kwargs).learn(384)
    trpo = TRPO("MlpPolicy", env(), **kwargs).learn(384)
    assert cpo.last_step.case == 3
    for (name, a), (_, b) in zip(cpo.policy.state_dict().items(), trpo.policy.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-5, msg=name)


def test_build_training_gives_cpo_the_run_budget_and_the_method_cost_key():
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import build_training

    cfg = TrainConfig(env="CartPole-v1", method="cpo", algo="cpo", n_steps=64, timesteps=64, cost_limit=10.0)
    training = build_training(cfg, progress=False)
    try:
        assert isinstance(training.model, CPO)
        assert (training.model.cost_limit, training.model.cost_key, training.model.n_steps) == (10.0, "cost", 64)
        assert "cost_limit" not in cfg.algo_kwargs  # the TrainConfig field decides it, not an algorithm argument
    finally:
        training.venv.close()
