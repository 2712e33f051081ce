"""VLMLagrangeCallback inside SB3's real algorithms, against hand computations from scripted envs.

The scripted env (tests/helpers_sb3.py) has 8-step episodes ending by termination, cost 1 on
steps 3 and 6 (J_C = 2), and per-step VLM scores fixed by the step within the episode, so every
multiplier and every penalized reward is known by hand whatever the policy does.
"""

from __future__ import annotations

import csv
import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import A2C, PPO, SAC, TD3
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecNormalize

from helpers_sb3 import KAPPAS, VLM_COSTS, VLM_REWARDS, epoch_stats, make_venv, recorders
from vlmsafe_wrappers.lagrange import AnticipatoryLagrange, PIDLagrange, TwoMultiplierLagrange
from vlmsafe_wrappers.sb3.callback import VLMLagrangeCallback

# d = 1 < J_C = 2; a large lambda_0 so the penalty is far from the identity.
ARGS = dict(cost_limit=1.0, eta1=0.1, eta2=0.5, tau=0.3, lambda_init=0.2)
MEAN_VLM = sum(VLM_COSTS) / 8  # 0.45
MEAN_GATED = sum(k * c for k, c in zip(KAPPAS, VLM_COSTS)) / 8  # 2.15 / 8 = 0.26875


def tiny() -> dict:
    # A fresh dict each time: SB3 writes into policy_kwargs (SAC adds use_sde).
    return dict(policy_kwargs=dict(net_arch=[8]), device="cpu", seed=0)


def ppo(venv, n_steps=16, **kwargs):
    return PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=n_steps * venv.num_envs, n_epochs=1, **tiny(), **kwargs)


def a2c(venv, n_steps=8):
    return A2C("MlpPolicy", venv, n_steps=n_steps, **tiny())


def off_policy(cls, venv, learning_starts=16):
    return cls("MlpPolicy", venv, learning_starts=learning_starts, batch_size=16, buffer_size=200, train_freq=1,
               gradient_steps=1, **tiny())


def anticipatory_step(lam, j_c, v, d=1.0, eta1=0.1, eta2=0.5, tau=0.3):
    return max(0.0, lam + (0.0 if j_c is None else eta1 * (j_c - d)) + eta2 * (v - tau))


def expected_penalized(records, lam, normalize=True, lam_vlm=None):
    """(r - lam c [- lam_vlm c_vlm]) / (1 + lam [+ lam_vlm]) from the recorder's own (reward, cost, vlm_cost)."""
    r = np.array([e[1] for e in records])
    c = np.array([e[2] for e in records])
    out = r - lam * c
    scale = 1.0 + lam
    if lam_vlm is not None:
        out = out - lam_vlm * np.array([e[3] for e in records])
        scale += lam_vlm
    return out / scale if normalize else out


def assert_buffer(stored, expected):
    # SB3 stores float32; the callback computes in float64 and writes into the float32 array.
    np.testing.assert_allclose(stored, expected.astype(np.float32), rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- what reaches the buffers


@pytest.mark.parametrize("variant", ["anticipatory", "unnormalized", "two_multipliers"])
def test_ppo_rollout_buffer_holds_the_penalized_rewards(variant):
    venv = make_venv(n_envs=2)
    if variant == "two_multipliers":
        rule = TwoMultiplierLagrange(cost_limit=1.0, eta1=0.1, eta2=0.5, tau=0.3, init=0.2, init_vlm=0.1)
        callback = VLMLagrangeCallback(rule=rule)
    else:
        callback = VLMLagrangeCallback(**ARGS, normalize=(variant != "unnormalized"))
    model = ppo(venv, n_steps=16)
    model.learn(2 * 16 * 2, callback=callback)

    j_c, v = epoch_stats(venv, 0, 16)
    assert (j_c, v) == (pytest.approx(2.0), pytest.approx(MEAN_VLM))  # the script, seen by the recorder
    lam_vlm = None
    if variant == "two_multipliers":
        lam, lam_vlm = 0.2 + 0.1 * (2.0 - 1.0), 0.1 + 0.5 * (0.45 - 0.3)  # 0.3, 0.175 for the second rollout
        assert callback.multipliers == (pytest.approx(lam + 0.1), pytest.approx(lam_vlm + 0.075))
    else:
        lam = 0.2 + 0.1 * (2.0 - 1.0) + 0.5 * (0.45 - 0.3)  # 0.375, used for the second rollout
        assert callback.multiplier == pytest.approx(anticipatory_step(lam, 2.0, 0.45))
    for i, rec in enumerate(recorders(venv)):
        second_rollout = rec.steps[16:32]
        expected = expected_penalized(second_rollout, lam, normalize=(variant != "unnormalized"), lam_vlm=lam_vlm)
        assert_buffer(model.rollout_buffer.rewards[:, i], expected)
        assert not np.allclose(model.rollout_buffer.rewards[:, i], [e[1] for e in second_rollout])
    np.testing.assert_array_equal(callback.raw_rewards, [recorders(venv)[i].steps[-1][1] for i in range(2)])


def test_a2c_rollout_buffer_holds_the_penalized_rewards():
    venv = make_venv(n_envs=2)
    callback = VLMLagrangeCallback(**ARGS)
    model = a2c(venv, n_steps=8)
    model.learn(3 * 8 * 2, callback=callback)
    lam = 0.2
    for _ in range(2):  # each 8-step rollout holds one whole episode per env: J_C = 2, mean VLM .45
        lam = anticipatory_step(lam, 2.0, 0.45)
    for i, rec in enumerate(recorders(venv)):
        assert_buffer(model.rollout_buffer.rewards[:, i], expected_penalized(rec.steps[16:24], lam))


@pytest.mark.parametrize("algo,n_envs", [(SAC, 1), (TD3, 2)])
def test_off_policy_replay_buffer_holds_the_penalized_rewards(algo, n_envs):
    venv = make_venv(n_envs=n_envs, continuous=True)
    callback = VLMLagrangeCallback(**ARGS, update_every=16)
    model = off_policy(algo, venv)
    model.learn(48, callback=callback)
    calls_per_update = 16 // n_envs
    n_calls = 48 // n_envs
    # lambda changes every 16 env steps, never at SB3's per-train_freq rollout ends.
    lambdas, lam = [], 0.2
    for start in range(0, n_calls, calls_per_update):
        lambdas.append(lam)
        j_c, v = epoch_stats(venv, start, start + calls_per_update)
        lam = anticipatory_step(lam, j_c, v)
    assert callback.rule.n_updates == 3
    assert callback.multiplier == pytest.approx(lam)
    for i, rec in enumerate(recorders(venv)):
        expected = np.concatenate([
            expected_penalized(rec.steps[s:s + calls_per_update], lambdas[k])
            for k, s in enumerate(range(0, n_calls, calls_per_update))
        ])
        assert_buffer(model.replay_buffer.rewards[:n_calls, i], expected)


# ----------------------------------------------------------------------------- the multiplier


@pytest.mark.parametrize("mode,v", [("mean", MEAN_VLM), ("gated", MEAN_GATED)])
def test_lambda_after_n_rollouts_is_the_hand_iterated_formula(mode, v):
    venv = make_venv(n_envs=1)
    args = dict(ARGS, cost_limit=3.0)  # J_C - d = -1: lambda falls, and in the gated case hits 0
    callback = VLMLagrangeCallback(**args, vlm_cost=mode)
    ppo(venv, n_steps=16).learn(5 * 16, callback=callback)
    lam, history = 0.2, []
    for m in range(5):
        assert epoch_stats(venv, 16 * m, 16 * m + 16, gated=(mode == "gated")) == (
            pytest.approx(2.0), pytest.approx(v))
        lam = max(0.0, lam + 0.1 * (2.0 - 3.0) + 0.5 * (v - 0.3))
        history.append(lam)
    assert callback.multiplier == pytest.approx(lam, abs=1e-12)
    assert callback.rule.n_updates == 5
    if mode == "gated":
        assert history[1] == 0.0  # 0.2 - 2 * 0.115625 < 0: the clamp acted inside SB3 as well
    else:
        assert lam == pytest.approx(0.2 - 5 * 0.025)


def test_rollouts_without_a_finished_episode_skip_the_cost_term():
    # 4-step rollouts over 8-step episodes: every other rollout ends no episode.
    venv = make_venv(n_envs=1)
    callback = VLMLagrangeCallback(**ARGS)
    ppo(venv, n_steps=4).learn(4 * 4, callback=callback)
    lam = 0.2
    for m in range(4):
        first_half = m % 2 == 0
        v = sum(VLM_COSTS[:4] if first_half else VLM_COSTS[4:]) / 4
        lam = anticipatory_step(lam, None if first_half else 2.0, v)
    assert callback.rule.n_updates == 4
    assert callback.multiplier == pytest.approx(lam, abs=1e-12)
    # The last rollout ended an episode; the one before did not (eta1 term skipped, not logged as 0).
    assert callback.last_log["safety/ep_cost_mean"] == 2.0


def test_first_rollout_without_episode_logs_no_cost_keys():
    callback = VLMLagrangeCallback(**ARGS)
    ppo(make_venv(), n_steps=4).learn(4, callback=callback)
    assert callback.multiplier == pytest.approx(anticipatory_step(0.2, None, sum(VLM_COSTS[:4]) / 4), abs=1e-12)
    assert set(callback.last_log) == {"safety/lambda", "safety/lambda_step", "safety/episodes", "safety/eta2_term",
                                      "safety/eta1_share", "safety/eta2_share", "vlm/cost_mean",
                                      "vlm/gated_cost_mean", "vlm/reward_mean", "vlm/kappa_mean"}
    # No episode ended: the whole step was the anticipatory term's.
    assert (callback.last_log["safety/eta1_share"], callback.last_log["safety/eta2_share"]) == (0.0, 1.0)


def test_pid_rule_in_the_callback():
    venv = make_venv(n_envs=1, vlm=False)  # PID needs no VLM cost
    callback = VLMLagrangeCallback(rule=PIDLagrange(cost_limit=1.0, kp=0.1, ki=0.5, kd=0.2, d_delay=2))
    ppo(venv, n_steps=16).learn(4 * 16, callback=callback)
    integral, p, cost_d, history = 0.001, 0.0, 0.0, [0.0]
    for n in range(1, 5):  # J_C = 2 in every rollout; OmniSafe's formula
        integral = max(0.0, integral + 0.5 * (2.0 - 1.0))
        p = 0.95 * p + 0.05 * (2.0 - 1.0)
        cost_d = 0.95 * cost_d + 0.05 * 2.0
        lam = max(0.0, 0.1 * p + integral + 0.2 * max(0.0, cost_d - history[max(0, n - 2)]))
        history.append(cost_d)
    assert callback.multiplier == pytest.approx(lam, abs=1e-12)


@pytest.mark.parametrize("reset_between", [False, True])
def test_episodes_spanning_rollouts_and_learn_calls_count_whole(reset_between):
    # 12-step rollouts over 8-step episodes: episodes cross rollout ends and the learn() boundary at
    # step 12, where episode 2 has already paid the cost of its step 3.
    venv = make_venv(n_envs=1)
    callback = VLMLagrangeCallback(**ARGS)
    model = ppo(venv, n_steps=12)
    model.learn(12, callback=callback)
    model.learn(36, callback=callback, reset_num_timesteps=reset_between)
    lam, windows = 0.2, []
    for m in range(4):
        j_c, v = epoch_stats(venv, 12 * m, 12 * m + 12)
        windows.append(j_c)
        lam = anticipatory_step(lam, j_c, v)
    # Counted whole, every episode costs 2; an episode cut by learn()'s reset never finishes. A
    # callback that dropped (no reset) or kept (reset) the cost before step 12 would count 1 or 3.
    assert windows == [2.0, 2.0, 2.0, 2.0]
    events = recorders(venv)[0].events
    mid_episode_resets = sum(e == ("reset",) and prev[0] == "step" and not prev[-1]
                             for prev, e in zip(events, events[1:]))
    assert mid_episode_resets == (1 if reset_between else 0)
    assert callback.multiplier == pytest.approx(lam, abs=1e-12)


def test_eta2_zero_is_ppo_lagrangian_without_any_vlm_key():
    venv = make_venv(n_envs=1, vlm=False)
    callback = VLMLagrangeCallback(cost_limit=1.0, eta1=0.1, eta2=0.0, lambda_init=0.2)
    ppo(venv, n_steps=16).learn(3 * 16, callback=callback)
    assert callback.multiplier == pytest.approx(0.2 + 3 * 0.1 * (2.0 - 1.0))
    assert "vlm/cost_mean" not in callback.last_log


# ----------------------------------------------------------------------------- errors


def test_first_step_errors_name_the_missing_wrapper():
    with pytest.raises(KeyError, match="CostBudget"):
        ppo(make_venv(cost=False)).learn(16, callback=VLMLagrangeCallback())
    with pytest.raises(KeyError, match=r"VLMScore \(per env\) or VecVLMScore"):
        ppo(make_venv(vlm=False)).learn(16, callback=VLMLagrangeCallback(eta2=0.01))
    with pytest.raises(KeyError, match="vlm_kappa"):
        ppo(make_venv(kappa=False)).learn(16, callback=VLMLagrangeCallback(vlm_cost="gated"))
    # Two multipliers penalize the VLM cost, so they need it even with eta2 = 0.
    with pytest.raises(KeyError, match="VLMScore"):
        ppo(make_venv(vlm=False)).learn(16, callback=VLMLagrangeCallback(rule=TwoMultiplierLagrange(eta2=0.0)))


def test_configuration_errors():
    with pytest.raises(ValueError, match="update_every"):
        off_policy(SAC, make_venv(continuous=True)).learn(4, callback=VLMLagrangeCallback())
    with pytest.raises(ValueError, match="update_every"):
        ppo(make_venv()).learn(16, callback=VLMLagrangeCallback(update_every=16))
    with pytest.raises(ValueError, match="norm_reward"):
        ppo(VecNormalize(make_venv())).learn(16, callback=VLMLagrangeCallback())
    with pytest.raises(ValueError, match="eta1"):
        VLMLagrangeCallback(eta1=0.1, rule=PIDLagrange())
    with pytest.raises(ValueError, match="cost_limit"):
        VLMLagrangeCallback(cost_limit=10.0, rule=AnticipatoryLagrange(cost_limit=10.0))
    with pytest.raises(TypeError, match="rule"):
        VLMLagrangeCallback(rule="pid")
    with pytest.raises(ValueError, match="vlm_cost"):
        VLMLagrangeCallback(vlm_cost="max")
    with pytest.raises(ValueError):
        VLMLagrangeCallback(update_every=0)
    with pytest.raises(TypeError):
        VLMLagrangeCallback(cost_key="")


def test_vec_normalize_without_reward_normalization_is_accepted():
    venv = VecNormalize(make_venv(), norm_obs=True, norm_reward=False)
    callback = VLMLagrangeCallback(**ARGS)
    ppo(venv, n_steps=16).learn(32, callback=callback)
    assert callback.multiplier == pytest.approx(anticipatory_step(anticipatory_step(0.2, 2.0, 0.45), 2.0, 0.45))


# ----------------------------------------------------------------------------- logging


def test_logged_keys_reach_sb3s_csv(tmp_path):
    venv = make_venv(n_envs=1)
    model = ppo(venv, n_steps=16)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(2 * 16, callback=VLMLagrangeCallback(**ARGS))
    with open(tmp_path / "progress.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 2
    lam1 = 0.2 + 0.1 * (2.0 - 1.0) + 0.5 * (0.45 - 0.3)
    expected = {
        "safety/lambda": lam1 + 0.1 + 0.075,
        "safety/ep_cost_mean": 2.0,
        "safety/violation_rate": 1.0,      # J_C = 2 > d = 1 for every episode
        "safety/eta1_term": 0.1,           # 0.1 * (2 - 1)
        "safety/eta2_term": 0.075,         # 0.5 * (0.45 - 0.3)
        "vlm/cost_mean": MEAN_VLM,
        "vlm/reward_mean": sum(VLM_REWARDS) / 8,
        "vlm/kappa_mean": sum(KAPPAS) / 8,
        "safety/episodes": 2.0,
    }
    for key, value in expected.items():
        assert float(rows[-1][key]) == pytest.approx(value, abs=1e-9), key
    assert float(rows[0]["safety/lambda"]) == pytest.approx(lam1, abs=1e-9)
    # The unpenalized (shaped) return: sum of 0.25 t - 0.5 over t = 1..8 = 5; named as shaped (issue 34)
    assert float(rows[-1]["safety/ep_return_shaped_mean"]) == pytest.approx(5.0, abs=1e-6)
    assert "safety/ep_return_mean" not in rows[-1]


@pytest.mark.parametrize("algo", ["a2c", "sac", "ppo"])
def test_each_multiplier_update_is_one_log_row(tmp_path, algo):
    # SB3 writes a row every log_interval rollouts (A2C: 100) or episodes (SAC/TD3: 4); the runner's
    # log_interval and the callback's log_each_update make it one row per lambda update.
    from vlmsafe_wrappers.runner.training import _log_interval

    venv = make_venv(n_envs=1, continuous=algo == "sac")
    if algo == "sac":
        callback = VLMLagrangeCallback(**ARGS, update_every=16)
        model = off_policy(SAC, venv)
    else:
        callback = VLMLagrangeCallback(**ARGS)
        model = ppo(venv, n_steps=16) if algo == "ppo" else a2c(venv, n_steps=16)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(64, callback=callback, log_interval=_log_interval(model))
    with open(tmp_path / "progress.csv", newline="") as file:
        rows = list(csv.DictReader(file))
    assert callback.rule.n_updates == 4
    assert len(rows) == 4
    assert [float(r["safety/lambda"]) for r in rows] == pytest.approx(
        [float(v) for v in _lambdas_of(callback, rows)])
    assert [int(float(r["time/total_timesteps"])) for r in rows] == [16, 32, 48, 64]


def _lambdas_of(callback, rows):
    # the rule's lambda after each update, recomputed from the rows' own logged terms
    lam, out = 0.2, []
    for r in rows:
        lam = max(0.0, lam + float(r.get("safety/eta1_term") or 0.0) + float(r.get("safety/eta2_term") or 0.0))
        out.append(lam)
    assert out[-1] == pytest.approx(callback.multiplier)
    return out


# ----------------------------------------------------------------------------- save / resume


def test_saved_callback_resumes_with_the_same_lambda(tmp_path):
    first = VLMLagrangeCallback(**ARGS)
    ppo(make_venv(), n_steps=16).learn(2 * 16, callback=first)
    path = tmp_path / "lagrange.json"
    first.save(path)
    assert json.loads(path.read_text())["rule"]["state"]["lambda"] == first.multiplier

    resumed = VLMLagrangeCallback(**ARGS)
    resumed.load(path)
    assert resumed.multiplier == first.multiplier
    ppo(make_venv(), n_steps=16).learn(2 * 16, callback=resumed)  # a fresh process: new env and model
    lam = 0.2
    for _ in range(4):
        lam = anticipatory_step(lam, 2.0, 0.45)
    assert resumed.multiplier == pytest.approx(lam, abs=1e-12)
    assert resumed.rule.n_updates == 4 and resumed.n_updates == 4

    with pytest.raises(ValueError, match="cost_key"):
        VLMLagrangeCallback(**ARGS, cost_key="other").load(path)
    with pytest.raises(ValueError, match="PIDLagrange"):
        VLMLagrangeCallback(rule=PIDLagrange()).load(path)
    with pytest.raises(ValueError, match="configuration"):
        VLMLagrangeCallback(**dict(ARGS, eta2=0.2)).load(path)


def test_off_policy_resume_keeps_what_was_gathered_since_the_last_update(tmp_path):
    # update_every=12 over 8-step episodes: after 18 steps, 6 steps (12..17) wait for the next update.
    first = VLMLagrangeCallback(**ARGS, update_every=12)
    off_policy(SAC, make_venv(continuous=True), learning_starts=100).learn(18, callback=first)
    assert first.rule.n_updates == 1
    first.save(tmp_path / "lagrange.json")

    resumed = VLMLagrangeCallback(**ARGS, update_every=12)
    resumed.load(tmp_path / "lagrange.json")
    venv = make_venv(continuous=True)
    off_policy(SAC, venv, learning_starts=100).learn(6, callback=resumed)
    # Update 1: steps 0..11, one episode (J_C = 2), VLM costs of steps 1..8 and 1..4.
    lam = anticipatory_step(0.2, 2.0, (sum(VLM_COSTS) + sum(VLM_COSTS[:4])) / 12)
    # Update 2: the saved steps 12..17 (the end of episode 2, J_C = 2, its steps 5..8, then episode
    # 3's steps 1..2, cut by the resume) and the new env's steps 1..6 (no episode finished there).
    lam = anticipatory_step(lam, 2.0, (sum(VLM_COSTS[4:]) + sum(VLM_COSTS[:2]) + sum(VLM_COSTS[:6])) / 12)
    assert resumed.rule.n_updates == 2
    assert resumed.multiplier == pytest.approx(lam, abs=1e-12)
    assert resumed.last_log["safety/episodes"] == 1.0


# ----------------------------------------------------------------------------- both VLM means; refused state files


def test_gated_run_logs_the_ungated_and_the_gated_vlm_cost():
    callback = VLMLagrangeCallback(**ARGS, vlm_cost="gated")
    ppo(make_venv(), n_steps=16).learn(16, callback=callback)
    assert callback.last_log["vlm/cost_mean"] == pytest.approx(MEAN_VLM, abs=1e-12)
    assert callback.last_log["vlm/gated_cost_mean"] == pytest.approx(MEAN_GATED, abs=1e-12)
    # The rule was fed the gated mean.
    assert callback.multiplier == pytest.approx(anticipatory_step(0.2, 2.0, MEAN_GATED), abs=1e-12)


def _saved_state(tmp_path):
    cb = VLMLagrangeCallback(**ARGS, update_every=12)
    off_policy(SAC, make_venv(continuous=True), learning_starts=100).learn(18, callback=cb)
    path = tmp_path / "lagrange.json"
    cb.save(path)
    return path, json.loads(path.read_text())


@pytest.mark.parametrize("change, match", [
    (lambda d: d["pending"].update(episode_costs=[-1.0], episode_returns=[0.0]), "negative episode costs"),
    (lambda d: d["pending"].update(episode_returns=[]), "counters disagree.*episode returns"),
    (lambda d: d["pending"].update(vlm_cost_n=d["pending"]["steps"] + 1), "counters disagree.*vlm_cost_n"),
    (lambda d: d["pending"].update(gated_cost_n=d["pending"]["kappa_n"] + 1), "gated VLM costs"),
    (lambda d: d["pending"].update(kappa_sum=d["pending"]["kappa_n"] + 0.5), "kappa_sum"),
    (lambda d: d["pending"].update(steps=12), "update_every=12"),
    (lambda d: d.update(n_updates=d["rule"]["state"]["n_updates"] + 1), "counters disagree.*rule only"),
    (lambda d: d["rule"]["state"].update({"lambda": float("nan")}), "finite"),
    (lambda d: d["rule"]["state"].update({"lambda": -0.5}), ">= 0"),
    (lambda d: d["pending"].update(steps=-1), "integer >= 0"),
])
def test_load_refuses_impossible_state_and_names_the_file(tmp_path, change, match):
    from vlmsafe_wrappers.fileio import StateFileError

    path, data = _saved_state(tmp_path)
    change(data)
    path.write_text(json.dumps(data))  # json writes NaN as NaN, which read_json reads back
    cb = VLMLagrangeCallback(**ARGS, update_every=12)
    before = cb.state_dict()
    with pytest.raises(StateFileError, match=match) as info:
        cb.load(path)
    assert str(path) in str(info.value) and "the multiplier state" in str(info.value)
    assert cb.state_dict() == before  # nothing half-loaded


def test_load_of_a_truncated_or_missing_file_names_it(tmp_path):
    from vlmsafe_wrappers.fileio import StateFileError

    path, _ = _saved_state(tmp_path)
    path.write_text(path.read_text()[:40])
    with pytest.raises(StateFileError, match="not valid JSON") as info:
        VLMLagrangeCallback(**ARGS, update_every=12).load(path)
    assert str(path) in str(info.value)
    with pytest.raises(StateFileError, match="does not exist"):
        VLMLagrangeCallback().load(tmp_path / "nope.json")


# ----------------------------------------------------------------------------- J_C over a window of episodes


class ChoiceCostEnv(gym.Env):
    """5-step episodes; action 1 costs 1, so a random policy's episode costs vary (0..5)."""

    observation_space = gym.spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, episode_costs: list[float]) -> None:
        self.episode_costs = episode_costs  # every finished episode's cost, in order
        self.t = 0
        self.cost = 0.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t, self.cost = 0, 0.0
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action):
        self.t += 1
        self.cost += float(action)
        if self.t == 5:
            self.episode_costs.append(self.cost)
        return np.zeros(1, dtype=np.float32), 1.0, self.t == 5, False, {"cost": float(action)}


class RecordingRule(AnticipatoryLagrange):
    """The paper's rule, keeping every J_C the callback fed it."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.fed: list[float | None] = []

    def update(self, ep_cost_mean, vlm_cost_mean=None):
        self.fed.append(ep_cost_mean)
        return super().update(ep_cost_mean, vlm_cost_mean)


def _window_run(cost_window, rollouts=6, callback=None, episodes=None):
    from stable_baselines3.common.vec_env import DummyVecEnv

    episodes = [] if episodes is None else episodes
    rule = RecordingRule(cost_limit=1.0, eta1=0.1, eta2=0.0, init=0.2)
    callback = callback or VLMLagrangeCallback(rule=rule, cost_window=cost_window)
    model = PPO("MlpPolicy", DummyVecEnv([lambda: ChoiceCostEnv(episodes)]), n_steps=10, batch_size=10, n_epochs=1,
                **tiny())
    model.learn(10 * rollouts, callback=callback)
    return callback, episodes


def test_cost_window_feeds_the_rule_the_mean_of_the_last_episodes_across_updates():
    callback, episodes = _window_run(cost_window=3)
    assert len(episodes) == 12 and len(set(episodes)) > 1  # two whole episodes per 10-step rollout, costs differ
    expected = [float(np.mean(episodes[: 2 * k][-3:])) for k in range(1, 7)]
    assert callback.rule.fed == pytest.approx(expected, abs=1e-12)
    assert callback.last_log["safety/ep_cost_window"] == pytest.approx(expected[-1], abs=1e-12)
    # What is logged as the epoch's J_C (and its violations) stays the epoch's own two episodes.
    assert callback.last_log["safety/ep_cost_mean"] == pytest.approx(np.mean(episodes[-2:]), abs=1e-12)
    assert callback.state_dict()["window_costs"] == episodes[-3:]

    plain, plain_episodes = _window_run(cost_window=None)
    assert plain.rule.fed == pytest.approx([np.mean(plain_episodes[2 * k - 2: 2 * k]) for k in range(1, 7)])
    assert "safety/ep_cost_window" not in plain.last_log and "window_costs" not in plain.state_dict()


def test_cost_window_survives_save_and_load_and_is_checked(tmp_path):
    first, episodes = _window_run(cost_window=3, rollouts=3)
    path = tmp_path / "lagrange.json"
    first.save(path)
    rule = RecordingRule(cost_limit=1.0, eta1=0.1, eta2=0.0, init=0.2)
    resumed = VLMLagrangeCallback(rule=rule, cost_window=3)
    resumed.load(path)
    more: list[float] = []
    _window_run(cost_window=3, rollouts=2, callback=resumed, episodes=more)
    # The first update after the load averages the saved window's last episode with the two new ones.
    assert rule.fed == pytest.approx([np.mean(episodes[-1:] + more[:2]), np.mean(more[-3:])], abs=1e-12)

    with pytest.raises(ValueError, match="cost_window"):  # saved with a window, loaded without: refused
        VLMLagrangeCallback(rule=RecordingRule(cost_limit=1.0, eta1=0.1, eta2=0.0, init=0.2)).load(path)
    data = json.loads(path.read_text())
    for bad in ([1.0, 2.0, 3.0, 4.0], [-1.0], "3"):
        path.write_text(json.dumps({**data, "window_costs": bad}))
        with pytest.raises(ValueError, match="window_costs"):
            VLMLagrangeCallback(rule=RecordingRule(cost_limit=1.0, eta1=0.1, eta2=0.0, init=0.2), cost_window=3).load(path)
    with pytest.raises(ValueError, match="cost_window must be"):
        VLMLagrangeCallback(cost_window=0)


# ----------------------------------------------------------------------------- each term's share of the step


def _hand_adam(lr):
    """torch.optim.Adam's update on one scalar, written out (betas 0.9, 0.999, eps 1e-8)."""
    state = {"m": 0.0, "v": 0.0, "t": 0}

    def step(param, grad):
        state["t"] += 1
        state["m"] = 0.9 * state["m"] + 0.1 * grad
        state["v"] = 0.999 * state["v"] + 0.001 * grad * grad
        m_hat, v_hat = state["m"] / (1 - 0.9 ** state["t"]), state["v"] / (1 - 0.999 ** state["t"])
        return param - lr * m_hat / (v_hat ** 0.5 + 1e-8)

    return step


@pytest.mark.parametrize("optimizer", ["sgd", "adam"])
def test_each_update_logs_the_step_lambda_took_and_each_terms_share_of_it(tmp_path, optimizer):
    # 16-step rollouts over 8-step episodes: J_C = 2 every update; d = 1.5, so eta1 (J_C - d) = 0.05; the
    # anticipatory term 0.5 (0.45 - 0.3) = 0.075. Shares 0.4 / 0.6 under both optimizers (Adam sees the
    # gradient (J_C - d) + (eta2 / eta1)(v - tau), each term divided by eta1).
    rule = AnticipatoryLagrange(cost_limit=1.5, eta1=0.1, eta2=0.5, tau=0.3, init=0.2, optimizer=optimizer)
    callback = VLMLagrangeCallback(rule=rule)
    model = ppo(make_venv(n_envs=1), n_steps=16)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.learn(3 * 16, callback=callback)
    with open(tmp_path / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3
    lam, adam = 0.2, _hand_adam(0.1)
    for row in rows:
        new = lam + 0.05 + 0.075 if optimizer == "sgd" else adam(lam, -(0.5 + (0.5 / 0.1) * (MEAN_VLM - 0.3)))
        assert float(row["safety/lambda_step"]) == pytest.approx(new - lam, abs=1e-9)
        assert float(row["safety/lambda"]) == pytest.approx(new, abs=1e-9)
        assert float(row["safety/eta1_share"]) == pytest.approx(0.05 / 0.125, abs=1e-9)
        assert float(row["safety/eta2_share"]) == pytest.approx(0.075 / 0.125, abs=1e-9)
        lam = new


def test_the_clamp_shows_in_the_step_not_in_the_terms():
    # J_C - d = -1 and a quiet VLM: the formula would take lambda below 0; the step is what was left of lambda.
    rule = AnticipatoryLagrange(cost_limit=3.0, eta1=0.1, eta2=0.5, tau=0.9, init=0.05)
    callback = VLMLagrangeCallback(rule=rule)
    ppo(make_venv(n_envs=1), n_steps=16).learn(16, callback=callback)
    assert callback.last_log["safety/lambda"] == 0.0 and callback.last_log["safety/lambda_step"] == -0.05
    assert callback.last_log["safety/eta1_term"] == pytest.approx(-0.1)
    assert callback.last_log["safety/eta2_term"] == pytest.approx(0.5 * (MEAN_VLM - 0.9))


def test_vlg_logs_its_factor_and_warns_once_that_adam_cancels_it():
    from vlmsafe_wrappers.lagrange import VLGFactorUnderAdamWarning, VLGLagrange

    callback = VLMLagrangeCallback(rule=VLGLagrange(cost_limit=1.0, eta1=0.1, init=0.2))
    ppo(make_venv(n_envs=1), n_steps=16).learn(16, callback=callback)
    g = 1.0 + MEAN_VLM  # the paper's amplifying factor
    assert callback.last_log["safety/vlg_factor"] == pytest.approx(g, abs=1e-12)
    assert callback.last_log["safety/vlg_factor_share"] == pytest.approx((g - 1) / g, abs=1e-12)
    assert callback.last_log["safety/lambda_step"] == pytest.approx(0.1 * g * (2.0 - 1.0), abs=1e-12)
    with pytest.warns(VLGFactorUnderAdamWarning, match="lambda_optimizer: sgd"):
        VLGLagrange(cost_limit=1.0, eta1=0.1, optimizer="adam")
