"""VecObsNormalize and ObsNormalizedPolicy: OmniSafe's observation normalization, saved and frozen for evaluation.

Real envs (Gymnasium's Pendulum, the HalfCheetah velocity task on MuJoCo) and SB3's real PPO; the
statistics are checked against numpy over the raw observations, the normalized values against
the formula. Resuming a normalized run exactly is tested in test_resume.py.
"""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3.common.env_util import make_vec_env  # noqa: E402

from vlmsafe_wrappers.fileio import StateFileError  # noqa: E402
from vlmsafe_wrappers.runner.checkpoint import CheckpointStore  # noqa: E402
from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402
from vlmsafe_wrappers.runner.training import load_policy, train  # noqa: E402
from vlmsafe_wrappers.sb3.vec_obs_normalize import ObsNormalizedPolicy, VecObsNormalize  # noqa: E402


def _venv(n_envs=2):
    return make_vec_env("Pendulum-v1", n_envs=n_envs, seed=0)


def test_statistics_are_the_running_mean_and_variance_of_every_observation_seen():
    venv = VecObsNormalize(_venv(), clip_obs=5.0)
    seen = [venv.reset()]
    raw = [venv.get_original_obs()]
    rng = np.random.default_rng(0)
    for _ in range(300):  # past Pendulum's 200-step episodes: the auto-reset observations count too
        obs, _, _, _ = venv.step(rng.uniform(-2, 2, size=(2, 1)).astype(np.float32))
        seen.append(obs)
        raw.append(venv.get_original_obs())
    raw_all = np.concatenate(raw)
    # SB3's RunningMeanStd starts from mean 0, variance 1 with weight 1e-4: negligible against 602 samples.
    np.testing.assert_allclose(venv.obs_rms.mean, raw_all.mean(axis=0), atol=1e-5)
    np.testing.assert_allclose(venv.obs_rms.var, raw_all.var(axis=0), rtol=1e-4, atol=1e-5)
    assert venv.obs_rms.count == pytest.approx(1e-4 + raw_all.shape[0])
    # The last observations are normalized with the statistics that include them.
    expected = np.clip((raw[-1] - venv.obs_rms.mean) / np.sqrt(venv.obs_rms.var + 1e-8), -5, 5)
    np.testing.assert_allclose(seen[-1], expected, rtol=1e-6)


def test_normalized_observations_are_clipped_at_clip_obs():
    venv = VecObsNormalize(_venv(), clip_obs=0.5)
    venv.reset()
    obs = np.concatenate([venv.step(np.full((2, 1), 2.0, np.float32))[0] for _ in range(50)])
    assert np.abs(obs).max() == pytest.approx(0.5) and (np.abs(obs) <= 0.5).all()


def test_state_bytes_round_trip_exactly_and_the_next_reset_does_not_count_twice():
    venv = VecObsNormalize(_venv())
    venv.reset()
    for _ in range(30):
        venv.step(np.zeros((2, 1), np.float32))
    data = venv.state_bytes()
    other = VecObsNormalize(_venv())
    other.load_bytes(data, name="venv-0.bin")
    assert np.array_equal(other.obs_rms.mean, venv.obs_rms.mean) and np.array_equal(other.obs_rms.var, venv.obs_rms.var)
    assert other.obs_rms.count == venv.obs_rms.count == pytest.approx(1e-4 + 2 * 31)
    other.reset()  # a resumed run's first reset: its observations were counted before the checkpoint
    assert other.obs_rms.count == venv.obs_rms.count
    other.reset()  # later resets count as usual
    assert other.obs_rms.count == pytest.approx(venv.obs_rms.count + 2)


@pytest.mark.parametrize("change, match", [
    (lambda s: {**s, "mean": s["mean"][:2], "var": s["var"][:2]}, r"shape \(2,\), this env's are \(3,\)"),
    (lambda s: {**s, "clip_obs": 10.0}, "saved with clip_obs=10.0"),
    (lambda s: {**s, "var": [-1.0, 1.0, 1.0]}, "variance >= 0"),
    (lambda s: {k: v for k, v in s.items() if k != "count"}, "not a VecObsNormalize statistics file"),
])
def test_broken_or_foreign_statistics_are_refused_naming_the_file(change, match):
    venv = VecObsNormalize(_venv())
    stats = json.loads(venv.state_bytes())
    with pytest.raises(ValueError, match=match) as error:
        VecObsNormalize(_venv()).load_bytes(json.dumps(change(stats)).encode(), name="ckpt/venv-0.bin")
    assert "ckpt/venv-0.bin" in str(error.value)
    with pytest.raises(ValueError, match="not a VecObsNormalize statistics file"):
        venv.load_bytes(b"{truncated", name="x.bin")


def test_the_policy_acts_on_observations_normalized_with_frozen_statistics():
    from stable_baselines3 import PPO

    venv = VecObsNormalize(_venv(1))
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=32, n_epochs=1, seed=0)
    model.learn(128)
    policy = ObsNormalizedPolicy(model, venv.stats())
    raw = np.array([0.3, -0.9, 4.0], dtype=np.float32)
    normalized = np.clip((raw - venv.obs_rms.mean) / np.sqrt(venv.obs_rms.var + 1e-8), -5, 5)
    expected, _ = model.predict(normalized, deterministic=True)
    got, _ = policy.predict(raw, deterministic=True)
    assert np.array_equal(got, expected)
    count = venv.obs_rms.count
    policy.predict(raw)
    assert venv.obs_rms.count == count  # frozen: acting does not move the statistics
    assert policy.policy is model.policy and policy.observation_space == model.observation_space


@pytest.fixture(scope="module")
def normalized_run(tmp_path_factory):
    cfg = TrainConfig(env="vlmsafe/SafetyHalfCheetahVelocity-v1", method="ppolag", timesteps=512, steps_per_epoch=256,
                      obs_normalize=True, obs_clip=5.0, checkpoint_every=256,
                      algo_kwargs={"batch_size": 64, "n_epochs": 1})
    return train(cfg, tmp_path_factory.mktemp("obsnorm") / "run", progress_bar=False).root


def test_a_normalized_runs_checkpoints_hold_the_statistics_and_load_policy_applies_them(normalized_run):
    checkpoint = CheckpointStore(normalized_run / "checkpoints").latest()
    assert checkpoint.step == 512
    names = [name for name in checkpoint.files if name.endswith("VecObsNormalize.bin")]
    assert len(names) == 1
    saved = json.loads(checkpoint.read_bytes(names[0]))
    # 512 steps of one env and the first reset; HalfCheetah's 17 numbers per observation.
    assert saved["count"] == pytest.approx(1e-4 + 513) and len(saved["mean"]) == 17 and saved["clip_obs"] == 5.0
    policy = load_policy(normalized_run)
    assert isinstance(policy, ObsNormalizedPolicy)
    assert np.array_equal(policy.stats["mean"], saved["mean"]) and np.array_equal(policy.stats["var"], saved["var"])
    config = json.loads((normalized_run / "config.json").read_text())["train_config"]
    assert config["obs_normalize"] is True and config["obs_clip"] == 5.0


def test_a_normalized_run_without_a_verifying_checkpoint_is_refused(normalized_run, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(normalized_run, copy)
    shutil.rmtree(copy / "checkpoints")
    with pytest.raises(StateFileError, match="trained on normalized observations, whose statistics only its "
                                              "checkpoints hold"):
        load_policy(copy)


def test_obs_normalize_is_refused_for_observations_that_are_not_vectors(tmp_path):
    cfg = TrainConfig(env="FrozenLake-v1", method="ppo", timesteps=64, n_steps=64, obs_normalize=True)
    with pytest.raises(ValueError, match=r"obs_normalize \(--obs-normalize\) normalizes vector \(Box\) observations; "
                                         r"FrozenLake-v1 observes Discrete\(16\)"):
        train(cfg, tmp_path / "run", progress_bar=False)


def test_obs_clip_without_obs_normalize_is_refused_as_ignored():
    with pytest.raises(ValueError, match=r"obs_clip \(--obs-clip\) = 3.0 clips normalized observations, but "
                                         r"obs_normalize \(--obs-normalize\) is off"):
        TrainConfig(env="CartPole-v1", method="ppo", obs_clip=3.0)
    with pytest.raises(TypeError, match="obs_normalize"):
        TrainConfig(env="CartPole-v1", method="ppo", obs_normalize="yes")


def test_the_cli_flags_reach_the_config(tmp_path):
    from vlmsafe_wrappers.cli.main import build_parser
    from vlmsafe_wrappers.runner.config import train_config_from_args

    args = build_parser().parse_args(["train", "--env", "CartPole-v1", "--method", "ppo", "--obs-normalize",
                                      "--obs-clip", "10", "--out", str(tmp_path / "x")])
    cfg = train_config_from_args(args)
    assert (cfg.obs_normalize, cfg.obs_clip) == (True, 10.0)
    args = build_parser().parse_args(["train", "--env", "vlmsafe/SafetyHalfCheetahVelocity-v1", "--method", "ppolag",
                                      "--preset", "omnisafe", "--no-obs-normalize", "--out", str(tmp_path / "y")])
    assert train_config_from_args(args).obs_normalize is False
