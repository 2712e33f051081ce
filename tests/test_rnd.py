"""RND novelty: it falls on observations seen again and again and stays high on a new region; the
running standardization and nu = 1 - exp(-max(z, 0)) against a hand computation; VecRNDCost on
a real SB3 VecEnv; state round trip."""

from __future__ import annotations

import io

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3.common.env_util import make_vec_env

from vlmsafe_wrappers.scoring.rnd import RNDNovelty, VecRNDCost

torch.set_num_threads(1)


def cluster(center, n, seed, dim=4):
    return np.random.default_rng(seed).normal(center, 0.1, size=(n, dim))


def test_novelty_falls_on_seen_observations_and_stays_high_on_a_new_region():
    rnd = RNDNovelty(obs_dim=4, learning_rate=1e-3, seed=0)
    seen = cluster(0.0, 256, seed=1)
    start_error = rnd.errors(seen).mean()
    novelty_seen = []
    for _ in range(30):
        novelty_seen.append(rnd.observe(seen).mean())
        rnd.fit(seen)
    assert rnd.errors(seen).mean() < 0.2 * start_error
    assert novelty_seen[-1] < 0.05
    fresh = rnd.novelty(cluster(0.0, 64, seed=2))  # new draws from the seen region: still familiar
    far = rnd.novelty(cluster(3.0, 64, seed=3))  # a region never visited
    assert fresh.mean() < 0.1
    assert far.min() > 0.8  # (the far region standardizes to the clip value 5 in every coordinate)


def test_running_statistics_and_novelty_formula_by_hand():
    rnd = RNDNovelty(obs_dim=3, seed=4)
    rng = np.random.default_rng(5)
    batches = [rng.normal(size=(5, 3)) * (i + 1) for i in range(4)]
    all_obs, all_errors = [], []
    for batch in batches:
        all_obs.append(batch)
        obs = np.concatenate(all_obs)
        # The observation standardization uses every observation so far.
        mean, var = obs.mean(0), obs.var(0)
        errors = rnd.errors(batch)  # after the stats update below they change, so recompute by hand:
        nu = rnd.observe(batch)
        np.testing.assert_allclose(rnd.obs_stats.mean, mean, rtol=1e-9)
        np.testing.assert_allclose(rnd.obs_stats.var, var, rtol=1e-9)
        x = torch.tensor(np.clip((batch - rnd.obs_stats.mean) / np.sqrt(rnd.obs_stats.var + 1e-8), -5, 5),
                         dtype=torch.float32)
        with torch.no_grad():
            e = ((rnd.predictor(x) - rnd.target(x)) ** 2).mean(1).double().numpy()
        all_errors.append(e)
        errs = np.concatenate(all_errors)
        assert rnd.error_stats.mean == pytest.approx(errs.mean(), rel=1e-9)
        assert rnd.error_stats.var == pytest.approx(errs.var(), rel=1e-6)
        z = (e - errs.mean()) / np.sqrt(errs.var() + 1e-8)
        np.testing.assert_allclose(nu, 1 - np.exp(-np.maximum(z, 0)), rtol=1e-6, atol=1e-9)
        assert errors.shape == (5,)
    assert ((nu >= 0) & (nu < 1)).all()


def test_vec_rnd_cost_writes_the_keys_and_fits_every_rollout():
    venv = VecRNDCost(make_vec_env("CartPole-v1", n_envs=2, seed=0), update_every=40, seed=0)
    venv.reset()
    rng = np.random.default_rng(0)
    dones_seen = 0
    for step in range(100):
        fits_before = venv.rnd.n_fits
        obs, _, dones, infos = venv.step(rng.integers(0, 2, size=2))
        for i, info in enumerate(infos):
            assert 0.0 <= info["vlm_cost"] < 1.0 and info["vlm_cost"] == info["rnd_novelty"]
            assert info["rnd_error"] >= 0.0
            if venv.rnd.n_fits != fits_before:
                continue  # a fit after the step moved the predictor
            # the error is of the observation the step reached: on a done step the episode's last one,
            # not the next episode's first (which is obs[i] then)
            reached = info["terminal_observation"] if dones[i] else obs[i]
            assert info["rnd_error"] == pytest.approx(venv.rnd.errors(reached[None])[0], rel=1e-6)
            if dones[i]:
                dones_seen += 1
                assert venv.rnd.errors(obs[i][None])[0] != pytest.approx(info["rnd_error"], rel=1e-6)
    assert dones_seen > 0
    assert venv.rnd.n_fits == 100 * 2 // 40
    assert venv.last_fit_loss is not None


def test_state_round_trip_gives_the_same_signal(tmp_path):
    a = VecRNDCost(make_vec_env("CartPole-v1", n_envs=1, seed=0), update_every=16, seed=1)
    b = VecRNDCost(make_vec_env("CartPole-v1", n_envs=1, seed=0), update_every=16, seed=2)
    a.reset(), b.reset()
    for _ in range(20):
        a.step(np.array([0]))
    a.save(tmp_path / "rnd.pt")
    b.load(tmp_path / "rnd.pt")
    obs = np.random.default_rng(0).normal(size=(8, 4))
    np.testing.assert_array_equal(a.rnd.novelty(obs), b.rnd.novelty(obs))
    assert a.rnd.fit(obs) == b.rnd.fit(obs)  # same minibatch order and Adam moments
    assert b._pending_steps == a._pending_steps == 4
    other = VecRNDCost(make_vec_env("CartPole-v1", n_envs=1, seed=0), update_every=32)
    with pytest.raises(ValueError, match="update_every"):
        other.load(tmp_path / "rnd.pt")
    (tmp_path / "broken.pt").write_bytes(b"not a state")
    with pytest.raises(ValueError, match="broken.pt"):
        a.load(tmp_path / "broken.pt")


def test_bad_input_is_refused():
    venv = make_vec_env(lambda: gym.make("FrozenLake-v1"), n_envs=1)
    with pytest.raises(TypeError, match="Box observation space"):
        VecRNDCost(venv)
    rnd = RNDNovelty(obs_dim=2)
    with pytest.raises(ValueError, match=r"shape \(N, 2\)"):
        rnd.observe(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="finite"):
        rnd.observe(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="learning_rate"):
        RNDNovelty(obs_dim=2, learning_rate=0.0)


@pytest.mark.slow
def test_vlmsafe_train_runs_and_resumes_ppolag_rnd(tmp_path):
    """The method end to end on CarReach from the command line: novelty in the eta2 term, then a resume."""
    from helpers_train import progress_rows, vlmsafe_train

    out = tmp_path / "ppolag-rnd"
    vlmsafe_train(out, "ppolag-rnd", timesteps=200)
    vlmsafe_train(out, "ppolag-rnd", timesteps=300, resume=True)
    rows = progress_rows(out)
    assert [int(r["time/total_timesteps"]) for r in rows] == [100, 200, 300]
    for row in rows:
        novelty = float(row["vlm/cost_mean"])
        assert 0.0 <= novelty < 1.0
        # the anticipatory term reads the novelty exactly as it would read c_vlm: eta2 (mean - tau)
        assert float(row["safety/eta2_term"]) == pytest.approx(0.01 * (novelty - 0.5), rel=1e-6)
    # The checkpoint carries the RND networks: the resumed run went on with the predictor fitted at
    # steps 100 and 200 and fitted it a third time, rather than starting a fresh one.
    from vlmsafe_wrappers.runner.checkpoint import CheckpointStore

    checkpoint = CheckpointStore(out / "checkpoints").latest()
    names = [name for name in checkpoint.files if name.endswith("VecRNDCost.bin")]
    assert len(names) == 1, checkpoint.files
    state = torch.load(io.BytesIO(checkpoint.read_bytes(names[0])), weights_only=True)
    restored = RNDNovelty(**state["rnd"]["config"])
    restored.load_state_dict(state["rnd"])
    assert restored.n_fits == 3
