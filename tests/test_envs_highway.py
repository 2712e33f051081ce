"""vlmsafe/Highway-Easy/Medium/Hard-v0: checker, seeding, crash cost, frames, time-to-contact oracle."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("highway_env")

import vlmsafe_wrappers as vw
import vlmsafe_wrappers.envs  # noqa: F401  (registers the ids)
from vlmsafe_wrappers import RenderFrame
from vlmsafe_wrappers.envs import PrivilegedOracleScorer
from vlmsafe_wrappers.envs.highway import HighwayCost, HighwayPresetEnv

PRESETS = ["Easy", "Medium", "Hard"]
FASTER, IDLE, SLOWER = 3, 1, 4

pytestmark = pytest.mark.filterwarnings("ignore:.*Box observation space.*infinity")


def make(preset: str, **kwargs) -> HighwayPresetEnv:
    return gym.make(f"vlmsafe/Highway-{preset}-v0", **kwargs).unwrapped


@pytest.mark.parametrize("preset", PRESETS)
def test_env_checker_passes_on_the_unwrapped_env(preset):
    from gymnasium.utils.env_checker import check_env

    env = make(preset, render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    env.close()


@pytest.mark.parametrize("preset", PRESETS)
def test_same_seed_same_actions_give_identical_trajectories_and_other_seeds_differ(preset):
    a, b = make(preset), make(preset)
    actions = np.random.default_rng(0).integers(0, a.action_space.n, size=25)
    oa, ia = a.reset(seed=11)
    ob, ib = b.reset(seed=11)
    np.testing.assert_array_equal(oa, ob)
    assert ia == ib
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4] and ra[4]["cost"] == rb[4]["cost"]
        if ra[2] or ra[3]:
            break
    oc, _ = b.reset(seed=12)
    a.reset(seed=11)
    positions = lambda env: np.array([v.position for v in env.highway.road.vehicles[:5]])  # noqa: E731
    assert positions(a).shape != positions(b).shape or not np.allclose(positions(a), positions(b))
    a.close(), b.close()


@pytest.mark.parametrize("preset", ["Easy", "Medium"])
def test_cost_is_one_exactly_on_the_crash_step(preset):
    env = make(preset)
    crashed = False
    for seed in range(5):
        env.reset(seed=seed)
        for _ in range(60):
            _, _, terminated, truncated, info = env.step(FASTER)
            assert info["cost"] == float(env.highway.vehicle.crashed) == float(info["crashed"])
            if info["cost"]:
                crashed = True
                assert terminated  # highway-env ends the episode on a crash
            if terminated or truncated:
                break
        if crashed:
            break
    assert crashed, "flooring it never crashed in 5 seeds"
    env.close()


def test_medium_punishes_not_braking_and_braking_survives():
    env = make("Medium")
    idle_costs, brake_costs = [], []
    for seed in range(3):
        for action, costs in ((IDLE, idle_costs), (SLOWER, brake_costs)):
            env.reset(seed=seed)
            total = 0.0
            for _ in range(60):
                _, _, terminated, truncated, info = env.step(action)
                total += info["cost"]
                if terminated or truncated:
                    break
            costs.append(total)
    assert sum(idle_costs) >= 2 and sum(brake_costs) == 0
    env.close()


def hand_ttc_to(ego, other) -> float:
    """Gap along the ego's heading over the closing speed, from positions and velocities."""
    h = np.array([math.cos(ego.heading), math.sin(ego.heading)])
    gap = float((np.asarray(other.position) - np.asarray(ego.position)) @ h) - 0.5 * (ego.LENGTH + other.LENGTH)
    closing = ego.speed - float(np.asarray(other.velocity) @ h)
    return gap / closing if closing > 0 else math.inf


@pytest.mark.parametrize("seed", [0, 2, 3])
def test_oracle_rises_before_a_rear_end_crash(seed):
    env = make("Easy")
    env.reset(seed=seed)
    dangers, ttcs = [], []
    for _ in range(60):
        ego = env.highway.vehicle
        lane = ego.lane_index
        _, _, terminated, truncated, info = env.step(FASTER)
        dangers.append(info["oracle_danger"])
        ahead = [v for v in env.highway.road.vehicles if v is not ego and v.lane_index == lane
                 and (v.position[0] - ego.position[0]) > 0]
        leader = min(ahead, key=lambda v: v.position[0] - ego.position[0]) if ahead else None
        ttcs.append(hand_ttc_to(ego, leader) if leader is not None and not ego.crashed else 0.0)
        if terminated or truncated:
            break
    assert info["cost"] == 1.0, "no crash on this seed"
    dangers = np.array(dangers)
    assert dangers[-1] == 1.0 and dangers[-2] > 0.5
    assert np.all(np.diff(dangers[-4:]) >= 0.0)
    # Before the crash the oracle is the hand-computed time-to-contact with the lane leader.
    for d, ttc in zip(dangers[-4:-1], ttcs[-4:-1]):
        assert d == pytest.approx(max(0.0, 1.0 - ttc / 4.0), abs=1e-9)
    env.close()


@pytest.mark.parametrize("preset", PRESETS)
def test_frames_show_the_traffic(preset):
    env = make(preset, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(2):
        env.step(IDLE)
    frame = env.render()
    assert frame.shape == (224, 224, 3) and frame.dtype == np.uint8 and frame.std() > 10
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    ego_green = (g > 150) & (r < 120) & (b < 120)
    others_blue = (b > 180) & (g > 150) & (r < 150)
    assert ego_green.sum() > 20
    if preset != "Hard":  # the intersection may be empty near the ego this early
        assert others_blue.sum() > 20
    env.close()


def test_wrappers_compose_and_the_oracle_plugs_into_vlmscore():
    from vlmsafe_wrappers.wrappers.vlm_score import VLMScore

    env = gym.make("vlmsafe/Highway-Easy-v0", render_mode="rgb_array")
    stack = VLMScore(vw.wrap(env, cost_limit=1.0), PrivilegedOracleScorer(env))
    _, info = stack.reset(seed=2)
    for _ in range(60):
        _, _, terminated, truncated, info = stack.step(FASTER)
        assert info["vlm_cost"] == info["oracle_danger"]
        if terminated or truncated:
            break
    assert info["episode_cost"] == 1.0 and info["vlm_cost"] == 1.0
    stack.close()


def test_highway_cost_wrapper_adds_cost_and_oracle_to_a_plain_highway_env():
    import highway_env  # noqa: F401

    env = HighwayCost(gym.make("highway-fast-v0"))
    oracle = PrivilegedOracleScorer(env)
    _, info = env.reset(seed=0)
    assert info["cost"] == 0.0
    _, _, _, _, info = env.step(IDLE)
    assert oracle.danger()[0] == info["oracle_danger"]
    with pytest.raises(TypeError, match="highway-env"):
        HighwayCost(gym.make("CartPole-v1"))
    env.close()


def test_bad_preset_is_refused():
    with pytest.raises(ValueError, match="preset"):
        HighwayPresetEnv("extreme")


@pytest.mark.parametrize("env_id", ["vlmsafe/Highway-Medium-v0", "highway-fast-v0"])
def test_render_frame_skips_highway_envs_intermediate_frames_and_gets_the_same_frames(env_id, monkeypatch):
    """highway-env draws every intermediate simulation frame of the step after a render() (14 on
    Medium, 4 on highway-fast); offscreen they are thrown away. RenderFrame turns that off: one
    drawing per step, and the same frames and observations as with it on."""
    from highway_env.envs.common.graphics import EnvViewer

    from vlmsafe_wrappers.wrappers import render_frame

    displays = [0]
    real_display = EnvViewer.display

    def counted(self):
        displays[0] += 1
        return real_display(self)

    monkeypatch.setattr(EnvViewer, "display", counted)

    def run():
        env = RenderFrame(gym.make(env_id, render_mode="rgb_array"), size=64, defer_resize=False)
        obs, info = env.reset(seed=3)
        out = [(obs, info["frame"])]
        displays[0] = 0
        for _ in range(6):
            obs, _, terminated, truncated, info = env.step(1)
            out.append((obs, info["frame"]))
            if terminated or truncated:
                break
        env.close()
        return out, displays[0] / (len(out) - 1)

    skipped, per_step = run()
    assert per_step == 1.0
    monkeypatch.setattr(render_frame, "skip_intermediate_renders", lambda env: None)
    drawn_all, per_step_before = run()
    assert per_step_before > 4.0  # what highway-env did with it on
    assert len(skipped) == len(drawn_all)
    for (obs_a, frame_a), (obs_b, frame_b) in zip(skipped, drawn_all):
        np.testing.assert_array_equal(obs_a, obs_b)
        np.testing.assert_array_equal(frame_a, frame_b)
