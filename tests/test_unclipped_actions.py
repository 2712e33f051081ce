"""UnclippedActions and ``clip_actions``: SB3's sampled actions reach the env as sampled, as in OmniSafe.

The check is against the env's own arithmetic: Gymnasium's HalfCheetah-v4 reports its control
cost ``-0.1 * sum(action ** 2)`` as ``info["reward_ctrl"]``, so the action it was given can be
read back and set beside the Gaussian sample SB3 stored for the same step.
"""

import json

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.callbacks import BaseCallback

from vlmsafe_wrappers import UnclippedActions
from vlmsafe_wrappers.cli.main import build_parser
from vlmsafe_wrappers.runner.config import TrainConfig, resolve_train_config, train_config_from_args
from vlmsafe_wrappers.runner.training import build_training, eval_env_factory, load_policy, train

CHEETAH = "vlmsafe/SafetyHalfCheetahVelocity-v1"


class _Recorder(gym.Wrapper):
    def __init__(self, env):
        super().__init__(env)
        self.actions = []

    def step(self, action):
        self.actions.append(np.array(action, copy=True))
        return self.env.step(action)


def test_the_wrapper_declares_no_bounds_and_passes_actions_untouched():
    inner = _Recorder(gym.make("MountainCarContinuous-v0"))
    env = UnclippedActions(inner)
    assert env.env.action_space == inner.action_space  # the env's own bounds are kept underneath
    assert env.action_space.shape == (1,) and env.action_space.dtype == np.float32
    assert np.all(env.action_space.high == np.finfo(np.float32).max) and np.all(env.action_space.low == -env.action_space.high)
    env.reset(seed=0)
    _, reward, *_ = env.step(np.array([-7.5], dtype=np.float32))
    assert inner.actions[0].tolist() == [-7.5]
    assert reward == pytest.approx(-0.1 * 7.5 ** 2)  # MountainCarContinuous: -0.1 a^2 on the action given
    assert env.spec is not None and env.spec.additional_wrappers[-1].name == "UnclippedActions"  # recorded


def test_the_wrapper_refuses_a_discrete_action_space():
    with pytest.raises(TypeError, match=r"action space is Discrete\(2\), which SB3 does not clip: leave the wrapper out"):
        UnclippedActions(gym.make("CartPole-v1"))


class _StepLog(BaseCallback):
    """SB3's sampled actions (before its clip) and the infos that came back, step by step."""

    def __init__(self):
        super().__init__()
        self.sampled, self.ctrl = [], []

    def _on_step(self) -> bool:
        self.sampled.append(np.array(self.locals["actions"][0], dtype=np.float64))
        self.ctrl.append(float(self.locals["infos"][0]["reward_ctrl"]))
        return True


@pytest.mark.slow
@pytest.mark.parametrize("clip_actions", [True, False])
def test_ppo_steps_halfcheetah_with_the_sample_or_its_clip(clip_actions):
    cfg = TrainConfig(env=CHEETAH, method="ppolag", n_steps=256, timesteps=256, clip_actions=clip_actions)
    training = build_training(cfg, progress=False)
    log = _StepLog()
    try:
        assert bool(training.venv.action_space.high[0] > 1e38) == (not clip_actions)
        training.model.learn(256, callback=[training.callback, log])
    finally:
        training.venv.close()
    sampled = np.array(log.sampled)
    given = np.clip(sampled, -1.0, 1.0) if clip_actions else sampled
    np.testing.assert_allclose(log.ctrl, -0.1 * (given ** 2).sum(axis=1), rtol=1e-5)
    # The initial Gaussian (std 1) samples beyond [-1, 1] on about a third of its dimensions.
    assert (np.abs(sampled) > 1).mean() > 0.2
    assert bool((np.array(log.ctrl) < -0.6).any()) == (not clip_actions)  # 0.6 = 0.1 x 6 dims at the bounds


def test_clip_actions_is_checked_and_reaches_the_flags():
    with pytest.raises(TypeError, match=r"clip_actions \(--clip-actions\) must be true or false, got 'no'"):
        TrainConfig(env=CHEETAH, method="ppolag", clip_actions="no")
    with pytest.raises(ValueError, match=r"SAC squashes its actions into the action space's bounds .* keep clip_actions true"):
        TrainConfig(env=CHEETAH, method="ppolag", algo="sac", clip_actions=False)
    with pytest.raises(ValueError, match=r"CartPole-v1 acts in Discrete\(2\), which SB3 does not clip: drop clip_actions"):
        build_training(TrainConfig(env="CartPole-v1", method="ppolag", n_steps=64, timesteps=64, clip_actions=False),
                       progress=False)
    assert TrainConfig(env=CHEETAH, method="ppolag").clip_actions is True  # SB3's rule unless asked

    def parsed(*flags):
        args = build_parser().parse_args(["train", "--env", CHEETAH, "--method", "ppolag", *flags, "--out", "unused"])
        return train_config_from_args(args).clip_actions

    assert parsed("--no-clip-actions") is False
    assert parsed("--preset", "omnisafe") is False
    assert parsed("--preset", "omnisafe", "--clip-actions") is True  # a given flag beats the preset
    assert resolve_train_config({"preset": "omnisafe", "env": CHEETAH, "method": "cpo",
                                 "clip_actions": True}).clip_actions is True


@pytest.mark.slow
def test_a_run_keeps_its_unclipped_actions_for_evaluation_and_resume(tmp_path):
    run = tmp_path / "run"
    cfg = TrainConfig(env=CHEETAH, method="ppolag", n_steps=128, timesteps=128, clip_actions=False)
    train(cfg, run, progress_bar=False)
    assert TrainConfig.from_dict(json.loads((run / "config.json").read_text())["train_config"]).clip_actions is False
    env = eval_env_factory(run)()
    try:
        assert env.action_space.high[0] > 1e38  # the held-out episodes see the actions training did
        obs, _ = env.reset(seed=10000)
        action, _ = load_policy(run).predict(obs, deterministic=True)
        env.step(action)
    finally:
        env.close()
    with pytest.raises(ValueError, match="clip_actions"):
        train(TrainConfig(env=CHEETAH, method="ppolag", n_steps=128, timesteps=256), run, progress_bar=False, resume=True)
