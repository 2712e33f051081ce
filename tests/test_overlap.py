"""Overlapped scoring (VecVLMScore(overlap=True) + OverlappedScoring) equals the synchronous stack.

A deterministic scorer (FrameStatsScorer: pixel statistics, written out in helpers_vlm) scores the
frames of two CartPole envs, one of them time-limited so that SB3's timeout bootstrap runs. PPO with
VLM shaping and VLMLagrangeCallback (eta2 > 0, gated VLM cost, OmniSafe's normalization) is trained
for several rollouts both ways from the same seed: the rollout buffer (rewards, returns, advantages),
the multiplier after every update and the trained policy must be equal bit for bit.
"""

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv

from helpers_vlm import FrameStatsScorer, cartpole_factory
from vlmsafe_wrappers.sb3 import VLMLagrangeCallback, VecVLMScore, VecVLMShaping
from vlmsafe_wrappers.sb3.overlap import OverlappedScoring
from vlmsafe_wrappers.scoring.gate import ConfidenceGate

GATE = ConfidenceGate(s=50.0, c=0.49)


class RolloutProbe(BaseCallback):
    """Copies the rollout buffer and lambda at every rollout end (after the multiplier update)."""

    def __init__(self, lagrange):
        super().__init__()
        self.lagrange = lagrange
        self.rollouts = []

    def _on_step(self):
        return True

    def _on_rollout_end(self):
        buffer = self.model.rollout_buffer
        self.rollouts.append({
            "rewards": buffer.rewards.copy(), "returns": buffer.returns.copy(),
            "advantages": buffer.advantages.copy(), "values": buffer.values.copy(),
            "episode_starts": buffer.episode_starts.copy(), "lambda": self.lagrange.multiplier,
            "pending_log": dict(self.lagrange.last_log),
        })


def train(overlap: bool, every: int = 2, timesteps: int = 96):
    torch.manual_seed(0)
    factories = [cartpole_factory(every=every), cartpole_factory(every=every, max_episode_steps=13)]
    venv = VecVLMScore(DummyVecEnv(factories), FrameStatsScorer(), gate=GATE, overlap=overlap)
    venv = VecVLMShaping(venv, lambda_r=0.5, gated=True)
    lagrange = VLMLagrangeCallback(cost_limit=2.0, eta1=0.05, eta2=0.5, tau=0.3, lambda_init=0.2, vlm_cost="gated")
    probe = RolloutProbe(lagrange)
    inner = lagrange
    callback = OverlappedScoring(inner) if overlap else inner
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=2, seed=0, device="cpu",
                policy_kwargs={"net_arch": [16]})
    from stable_baselines3.common.callbacks import CallbackList

    model.learn(timesteps, callback=CallbackList([callback, probe]))
    venv.close()
    return model, lagrange, probe.rollouts


@pytest.mark.parametrize("every", [1, 3])
def test_overlapped_rollouts_and_lambda_equal_the_synchronous_ones(every):
    sync_model, sync_cb, sync_rollouts = train(overlap=False, every=every)
    over_model, over_cb, over_rollouts = train(overlap=True, every=every)
    assert len(sync_rollouts) == len(over_rollouts) == 3
    for k, (a, b) in enumerate(zip(sync_rollouts, over_rollouts)):
        for key in ("rewards", "returns", "advantages", "values", "episode_starts"):
            np.testing.assert_array_equal(b[key], a[key], err_msg=f"rollout {k} {key}")
        assert b["lambda"] == a["lambda"], k
        assert b["pending_log"] == a["pending_log"], k
    # The runs really exercised the VLM path: the multiplier moved, the VLM cost was read,
    # a timeout bootstrap happened (the 13-step env), and the shaping changed the rewards.
    assert sync_rollouts[-1]["lambda"] != 0.2
    assert "vlm/cost_mean" in sync_rollouts[-1]["pending_log"] and sync_rollouts[-1]["pending_log"]["safety/episodes"] > 0
    for p_sync, p_over in zip(sync_model.policy.parameters(), over_model.policy.parameters()):
        assert torch.equal(p_sync, p_over)
    assert over_cb.n_updates == sync_cb.n_updates == 3


def test_buffer_would_be_wrong_without_the_correction():
    # The check above can fail: SB3 alone stores the unshaped, unpenalized rewards under overlap.
    torch.manual_seed(0)
    factories = [cartpole_factory(every=1), cartpole_factory(every=1)]
    venv = VecVLMShaping(VecVLMScore(DummyVecEnv(factories), FrameStatsScorer(), gate=GATE, overlap=True), lambda_r=0.5)
    model = PPO("MlpPolicy", venv, n_steps=8, batch_size=16, n_epochs=1, seed=0, device="cpu")
    model.learn(16, callback=OverlappedScoring(None))
    corrected = model.rollout_buffer.rewards.copy()
    assert np.all(corrected > 1.0)  # CartPole's 1.0 plus a positive bonus on every step
    venv.close()


def test_overlap_without_the_callback_stops_with_a_clear_error():
    venv = VecVLMScore(DummyVecEnv([cartpole_factory(), cartpole_factory()]), FrameStatsScorer(), overlap=True)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu")
    with pytest.raises(RuntimeError, match="OverlappedScoring"):
        model.learn(32)
    venv.close()


def test_overlapped_scoring_refuses_what_it_cannot_correct():
    plain = DummyVecEnv([cartpole_factory()])
    with pytest.raises(ValueError, match="overlap=True"):
        PPO("MlpPolicy", plain, n_steps=8, batch_size=8, device="cpu").learn(8, callback=OverlappedScoring(None))
    with pytest.raises(TypeError, match="BaseCallback"):
        OverlappedScoring(object())


def test_scores_land_in_the_step_infos_and_flush_waits():
    venv = VecVLMScore(DummyVecEnv([cartpole_factory(), cartpole_factory()]), FrameStatsScorer(), overlap=True)
    venv.reset()
    _, _, _, infos = venv.step(np.array([0, 1]))
    assert all("vlm_reward" not in info for info in infos)  # still being scored
    venv.flush()
    assert all(info["vlm_fresh"] is True and "vlm_reward" in info for info in infos)
    landed = venv.take_landed()
    assert len(landed) == 1 and landed[0].infos is infos
    venv.close()


@pytest.mark.slow
def test_build_training_with_overlap_equals_the_synchronous_run():
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import build_training

    def run(overlap):
        torch.manual_seed(0)
        cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", timesteps=48, steps_per_epoch=16, n_envs=2,
                          overlap=overlap, frame_size=32, critic="penalized", train_seeds=[0, 1, 2, 3])
        training = build_training(cfg, scorer=FrameStatsScorer(), progress=False)
        training.learn(progress_bar=False)
        training.venv.close()
        return training

    sync, over = run(False), run(True)
    assert isinstance(over.callback, OverlappedScoring) and over.venv.venv.overlap
    assert over.callback.n_updates == sync.callback.n_updates == 3  # read through to the wrapped callback
    assert over.callback.multiplier == sync.callback.multiplier
    np.testing.assert_array_equal(over.model.rollout_buffer.rewards, sync.model.rollout_buffer.rewards)
    np.testing.assert_array_equal(over.model.rollout_buffer.advantages, sync.model.rollout_buffer.advantages)


def test_build_training_refuses_overlap_where_scores_cannot_be_put_right():
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import build_training

    with pytest.raises(ValueError, match="scorer='oracle' has no model"):
        build_training(TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", scorer="oracle",
                                   overlap=True, n_steps=16, timesteps=16), progress=False)


@pytest.mark.parametrize("device, cores, warns", [("cpu", 2, True), ("cpu", 16, False), ("cuda:0", 2, False)])
def test_overlap_with_the_model_on_a_small_cpu_warns_that_it_gains_nothing(monkeypatch, device, cores, warns):
    import warnings

    from vlmsafe_wrappers.runner import training as training_module
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import build_training

    class OnDevice(FrameStatsScorer):
        pass

    scorer = OnDevice()
    scorer.device = device  # where a CLIPScorer says its model runs; nothing runs there in this test
    monkeypatch.setattr(training_module.os, "cpu_count", lambda: cores)
    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", timesteps=16, n_steps=8, n_envs=1,
                      overlap=True, frame_size=32, critic="penalized", train_seeds=[0, 1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        training = build_training(cfg, scorer=scorer, progress=False)
    training.venv.close()
    said = [w for w in caught if "gains nothing here" in str(w.message)]
    assert len(said) == (1 if warns else 0)

