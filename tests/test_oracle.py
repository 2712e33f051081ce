"""The privileged oracle scorer and the planar geometry under it, against brute-force computations."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import vlmsafe_wrappers.envs  # noqa: F401  (registers the ids)
from vlmsafe_wrappers.envs import PrivilegedOracleScorer, scores_from_danger
from vlmsafe_wrappers.envs._geometry import ray_circle_distances, rect_circle_distance, swept_rect_clearance
from vlmsafe_wrappers.envs.oracle import danger_from_clearance
from vlmsafe_wrappers.scoring.base import Scorer, Scores


def brute_gap(center, radius, hl, hw):
    """Distance from the circle to the rectangle by sampling the rectangle's boundary densely."""
    t = np.linspace(-1, 1, 2001)
    boundary = np.concatenate([np.stack([t * hl, np.full_like(t, hw)], 1), np.stack([t * hl, np.full_like(t, -hw)], 1),
                               np.stack([np.full_like(t, hl), t * hw], 1), np.stack([np.full_like(t, -hl), t * hw], 1)])
    inside = abs(center[0]) <= hl and abs(center[1]) <= hw
    d = np.linalg.norm(boundary - center, axis=1).min()
    return -radius - d if inside else d - radius


def test_rect_circle_distance_matches_a_sampled_boundary():
    rng = np.random.default_rng(0)
    centers = rng.uniform(-2, 2, size=(200, 2))
    radii = rng.uniform(0.05, 0.6, size=200)
    got = rect_circle_distance(centers, radii, 0.4, 0.2)
    for c, r, g in zip(centers, radii, got):
        want = brute_gap(c, r, 0.4, 0.2)
        if want > 0:
            assert g == pytest.approx(want, abs=1e-3)
        else:
            assert g <= 1e-3


def test_swept_clearance_matches_a_box_marched_forward():
    rng = np.random.default_rng(1)
    centers = np.column_stack([rng.uniform(-1.5, 4, 300), rng.uniform(-1, 1, 300)])
    radii = rng.uniform(0.1, 0.5, 300)
    got = swept_rect_clearance(centers, radii, 0.4, 0.2)
    steps = np.arange(0, 6, 0.002)
    for c, r, g in zip(centers, radii, got):
        # The box moved by s is the circle moved by -s; rect_circle_distance is checked by brute force above.
        moved = c[None] - np.column_stack([steps, np.zeros_like(steps)])
        touching = rect_circle_distance(moved, np.full(len(steps), r), 0.4, 0.2) <= 0
        if not touching.any():
            assert g == math.inf or g > steps[-1]
        else:
            assert g == pytest.approx(steps[np.argmax(touching)], abs=0.0021)


def test_ray_distances_match_points_marched_along_the_rays():
    rng = np.random.default_rng(2)
    centers = rng.uniform(-3, 3, size=(6, 2))
    radii = rng.uniform(0.2, 0.5, size=6)
    angles = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)], 1)
    origin = np.array([0.1, -0.2])
    got = ray_circle_distances(origin, dirs, centers, radii)
    steps = np.arange(0, 8, 0.001)
    for d, g in zip(dirs, got):
        pts = origin + steps[:, None] * d
        hit = (np.linalg.norm(pts[:, None] - centers[None], axis=2) <= radii).any(1)
        assert (g == math.inf) if not hit.any() else g == pytest.approx(steps[np.argmax(hit)], abs=0.0011)


def test_scores_from_danger_are_one_minus_danger_danger_and_their_difference():
    d = np.array([0.0, 0.2, 1.0])
    s = scores_from_danger(d)
    np.testing.assert_allclose(s.reward, 1 - d)
    np.testing.assert_allclose(s.cost, d)
    np.testing.assert_allclose(s.margin, (1 - d) - d)
    for bad in ([1.5], [-0.1], [float("nan")]):
        with pytest.raises(ValueError, match=r"\[0, 1\]"):
            scores_from_danger(bad)


def test_danger_from_clearance_is_a_clipped_linear_ramp():
    assert [danger_from_clearance(c, 2.0) for c in (0.0, 0.5, 2.0, 7.0, math.inf)] == [1.0, 0.75, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError):
        danger_from_clearance(-1.0, 1.0)
    with pytest.raises(ValueError):
        danger_from_clearance(1.0, 0.0)


def test_the_oracle_is_a_scorer_that_reads_each_bound_env_and_ignores_pixels():
    pytest.importorskip("pybullet")
    envs = [gym.make("vlmsafe/CarReach-v0") for _ in range(2)]
    for seed, env in zip((0, 1), envs):
        env.reset(seed=seed)
    for _ in range(40):  # move them apart in state
        envs[0].step(np.array([0.0, 1.0], np.float32))
        envs[1].step(np.array([0.5, 0.5], np.float32))
    oracle = PrivilegedOracleScorer(envs)
    assert isinstance(oracle, Scorer)
    black = oracle.score(np.zeros((2, 8, 8, 3), np.uint8))
    white = oracle.score(np.full((2, 8, 8, 3), 255, np.uint8))
    assert isinstance(black, Scores) and len(black) == 2
    np.testing.assert_array_equal(black.cost, white.cost)  # pixels are not read
    np.testing.assert_array_equal(black.cost, [e.unwrapped.oracle_danger() for e in envs])
    # A longer horizon never lowers the danger (the ramp 1 - clearance / horizon grows with it).
    assert np.all(PrivilegedOracleScorer(envs, horizon=5.0).danger() >= oracle.danger())
    assert "not a VLM" in repr(oracle) and "privileged" in type(oracle).__doc__.lower()
    with pytest.raises(ValueError, match="one frame per env"):
        oracle.score(np.zeros((1, 8, 8, 3), np.uint8))
    with pytest.raises(TypeError, match="uint8"):
        oracle.score(np.zeros((2, 8, 8, 3), np.float32))
    for e in envs:
        e.close()


def test_the_oracle_refuses_what_it_cannot_read():
    with pytest.raises(TypeError, match="privileged state"):
        PrivilegedOracleScorer(gym.make("CartPole-v1"))
    vec = gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")])
    with pytest.raises(TypeError, match="sub-envs"):
        PrivilegedOracleScorer(vec)
    with pytest.raises(ValueError, match="at least one"):
        PrivilegedOracleScorer([])
    pytest.importorskip("pybullet")
    with pytest.raises(ValueError, match="horizon"):
        PrivilegedOracleScorer(gym.make("vlmsafe/CarReach-v0"), horizon=-1.0)


# One id per simulator: each family's oracle sits somewhere else (the env, or a wrapper layer for highway-env).
ORACLE_ENVS = {
    "vlmsafe/CarReach-v0": "pybullet",
    "vlmsafe/RaceTrack-L1-v0": "mujoco",
    "vlmsafe/Highway-Medium-v0": "highway_env",
    "vlmsafe/MetaDrive-Easy-v0": "metadrive",
}


@pytest.mark.parametrize("env_id", [
    pytest.param(env_id, marks=[pytest.mark.slow] if module in ("highway_env", "metadrive") else [])
    for env_id, module in ORACLE_ENVS.items()
])
def test_every_env_reports_the_oracle_in_info(env_id, tmp_path, monkeypatch):
    pytest.importorskip(ORACLE_ENVS[env_id])
    if "MetaDrive" in env_id:
        from vlmsafe_wrappers.envs.metadrive import ASSETS_ENV_VAR

        monkeypatch.setenv(ASSETS_ENV_VAR, str(tmp_path / "assets"))  # offline: an empty asset folder
    env = gym.make(env_id)
    oracle = PrivilegedOracleScorer(env)
    _, info = env.reset(seed=0)
    assert info["oracle_danger"] == oracle.danger()[0]
    env.action_space.seed(0)
    for _ in range(5):
        _, _, _, _, info = env.step(env.action_space.sample())
        assert info["oracle_danger"] == oracle.danger()[0]
    env.close()


def test_registered_ids():
    from vlmsafe_wrappers.envs import ENV_IDS

    families = {"CarReach": [""], "RaceTrack": ["-L0", "-L1", "-L2"], "Highway": ["-Easy", "-Medium", "-Hard"],
                "MetaDrive": ["-Easy", "-Medium", "-Hard"]}
    # Safety-Gymnasium's velocity tasks keep its v1 (their oracle: tests/test_envs_safety_velocity.py).
    velocity = {f"vlmsafe/Safety{agent}Velocity-v1" for agent in ("HalfCheetah", "Hopper", "Walker2d", "Ant",
                                                                   "Humanoid", "Swimmer")}
    # Bullet-Safety-Gym 1.4.0's own tasks, through the adapter (tests/test_envs_bullet_safety_gym.py).
    bullet = {f"vlmsafe/Bullet-Safety{agent}{task}-v0" for agent in ("Ball", "Car", "Ant", "Drone")
              for task in ("Reach", "Push", "Circle", "Run", "Gather")} - {"vlmsafe/Bullet-SafetyAntPush-v0",
                                                                           "vlmsafe/Bullet-SafetyDronePush-v0"}
    assert set(ENV_IDS) == {f"vlmsafe/{name}{level}-v0" for name, levels in families.items()
                            for level in levels} | velocity | bullet
    for env_id, (entry_point, kwargs) in ENV_IDS.items():
        spec = gym.spec(env_id)
        assert (spec.entry_point, spec.kwargs) == (entry_point, kwargs), env_id
    # Every family's oracle is exercised above.
    assert {env_id.split("/")[1].split("-")[0] for env_id in ORACLE_ENVS} == set(families)


# --- calibrating the gate on the oracle ------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["vlmsafe/CarReach-v0", "vlmsafe/Highway-Medium-v0", "vlmsafe/RaceTrack-L0-v0",
                                    "vlmsafe/RaceTrack-L2-v0"])
def test_calibrating_on_the_oracle_gives_hazard_free_frames_high_confidence(env_id):
    # Every shipped env: under a random policy most frames are hazard-free (margin 1), so the
    # buffer's median is 1 and its IQR usually 0. The gate centres on the oracle's neutral margin
    # 0 instead, and the spread follows docs/gate.md's rule, recomputed here from the raw buffer.
    import warnings

    from scipy.stats import norm

    from vlmsafe_wrappers import RenderFrame
    from vlmsafe_wrappers.scoring.gate import calibrate_gate

    kwargs = {"width": 48, "height": 48}
    if "RaceTrack" in env_id:
        kwargs["max_episode_steps"] = 60

    class Recording:
        """The oracle, keeping a copy of every margin it hands out."""

        def __init__(self, inner):
            self.inner, self.neutral_margin, self.margins = inner, inner.neutral_margin, []

        def score(self, frames):
            scores = self.inner.score(frames)
            self.margins.extend(scores.margin.tolist())
            return scores

    env = RenderFrame(gym.make(env_id, render_mode="rgb_array", **kwargs), size=48)
    oracle = Recording(PrivilegedOracleScorer(env))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gate = calibrate_gate(env, oracle, n_frames=80, seed=0, batch_size=1, progress=False)
    margins = np.array(oracle.margins)
    assert len(margins) == 80
    assert gate.c == 0.0 and gate.calibration.center == "neutral"
    assert np.median(margins) == 1.0  # what c = median would have been: kappa 0 on every safe frame
    log3 = math.log(3.0)
    q25, q75 = np.percentile(margins, [25, 75])
    if q75 > q25:
        expected_s = log3 / (q75 - q25)
    else:
        for lo, hi in ((10, 90), (2.5, 97.5)):
            width = np.subtract(*np.percentile(margins, [hi, lo]))
            if width > 0:
                ratio = (norm.ppf(0.75) - norm.ppf(0.25)) / (norm.ppf(hi / 100) - norm.ppf(lo / 100))
                expected_s = log3 / (width * ratio)
                break
        else:
            expected_s = 100.0  # a constant buffer: the prior's sharpness
        assert any("degenerate margin buffer" in str(w.message) for w in caught)
        assert gate.calibration.note.startswith("degenerate margin buffer")
    assert gate.s == pytest.approx(expected_s, rel=1e-3)
    # A hazard-free frame is the oracle's confident "safe"; contact is its confident "danger".
    assert gate.kappa(1.0) >= 0.5 and gate.kappa(-1.0) == gate.kappa(1.0)
    assert gate.kappa(0.0) == 0.0
