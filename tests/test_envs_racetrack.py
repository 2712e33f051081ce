"""vlmsafe/RaceTrack-L0/L1/L2-v0: checker, seeding, track geometry, costs, frames, oracle."""

from __future__ import annotations

import math
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("mujoco")

import vlmsafe_wrappers as vw
import vlmsafe_wrappers.envs  # noqa: F401  (registers the ids)
from vlmsafe_wrappers.envs import PrivilegedOracleScorer
from vlmsafe_wrappers.envs.racetrack import (
    CAR_HALF,
    CONE_RADIUS,
    TRACK_LENGTH,
    RaceTrackEnv,
    centreline,
    project,
)

HL, HW = CAR_HALF[:2]


def make(level: int, **kwargs) -> RaceTrackEnv:
    return gym.make(f"vlmsafe/RaceTrack-L{level}-v0", **kwargs).unwrapped


def hand_gap(pos, heading, center, radius=CONE_RADIUS) -> float:
    dx, dy = center[0] - pos[0], center[1] - pos[1]
    u = dx * math.cos(heading) + dy * math.sin(heading)
    v = -dx * math.sin(heading) + dy * math.cos(heading)
    return math.hypot(u - min(max(u, -HL), HL), v - min(max(v, -HW), HW)) - radius


def marched_clearance(pos, heading, centers, step=0.005, limit=12.0) -> float:
    """Slide the car's box forward in 5 mm steps until it touches a cone: no formula shared with the env."""
    fwd = np.array([math.cos(heading), math.sin(heading)])
    for k in range(int(limit / step)):
        p = np.asarray(pos) + k * step * fwd
        if any(hand_gap(p, heading, c) <= 0.0 for c in centers):
            return k * step
    return math.inf


def orange_mask(frame):
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return (r > 120) & (g > 0.3 * r) & (g < 0.7 * r) & (b < 0.25 * r)


def red_mask(frame):
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return (r > 100) & (g < 0.25 * r) & (b < 0.25 * r)


@pytest.mark.parametrize("level", [0, 1, 2])
def test_env_checker_passes_on_the_unwrapped_env(level):
    from gymnasium.utils.env_checker import check_env

    env = make(level, render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    env.close()


def test_track_geometry_matches_the_circuit_drawn_by_hand():
    assert TRACK_LENGTH == pytest.approx(2 * 40 + 2 * 20 + 2 * math.pi * 12)
    # Bottom straight (y = -22 heading +x), right straight (x = 32 heading +y), top-right corner apex.
    s, lat = project(np.array([[0.0, -25.0], [33.0, 0.0], [20 + 10 * math.cos(math.pi / 4), 10 + 10 * math.sin(math.pi / 4)]]))
    quarter = math.pi * 12 / 2
    np.testing.assert_allclose(s, [20.0, 40 + quarter + 10.0, 40 + quarter + 20 + quarter / 2], atol=1e-9)
    np.testing.assert_allclose(lat, [3.0, 1.0, -2.0], atol=1e-9)
    point, tangent, curvature = centreline(np.array([0.0, 40 + quarter / 2, 40 + quarter + 10]))
    np.testing.assert_allclose(point, [[-20, -22], [20 + 12 * math.cos(-math.pi / 4), -10 + 12 * math.sin(-math.pi / 4)],
                                       [32, 0]], atol=1e-9)
    np.testing.assert_allclose(tangent, [0.0, math.pi / 4, math.pi / 2], atol=1e-9)
    np.testing.assert_allclose(curvature, [0.0, 1 / 12, 0.0])


def test_same_seed_same_actions_give_identical_trajectories_and_other_seeds_differ():
    a, b = make(2), make(2)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(150, 2)).astype(np.float32)
    actions[:, 1] = np.abs(actions[:, 1])
    oa, _ = a.reset(seed=3)
    ob, _ = b.reset(seed=3)
    np.testing.assert_array_equal(oa, ob)
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4] and ra[4]["cost"] == rb[4]["cost"]
    b.reset(seed=4)
    a.reset(seed=3)
    assert not np.allclose(a.pos, b.pos)
    assert not np.allclose([o["x"] for o in a.obstacles], [o["x"] for o in b.obstacles])
    a.close(), b.close()


def test_obstacles_sit_where_the_level_says_within_the_jitter():
    l1, l2 = make(1), make(2)
    l1.reset(seed=0)
    l2.reset(seed=0)
    assert [o["kind"] for o in l1.obstacles] == ["cone"] * 8
    assert sorted(o["kind"] for o in l2.obstacles) == ["barricade"] * 4 + ["cone"] * 8
    for o in l1.obstacles:  # on the inner half of the track, inside a corner
        s, lat = project(np.array([[o["x"], o["y"]]]))
        assert -1.8 - 1e-9 <= lat[0] <= -1.2 + 1e-9
        assert centreline(s)[2][0] > 0.0
    for o in l2.obstacles:
        if o["kind"] == "barricade":
            _, lat = project(np.array([[o["x"], o["y"]]]))
            assert 1.95 <= abs(lat[0]) <= 2.55  # covering one half of the 8 m track
    l1.close(), l2.close()


def test_reward_is_progress_along_a_straight_measured_from_positions():
    env = make(0)
    for seed in range(50):  # a start on the bottom straight with 15 m ahead of it
        env.reset(seed=seed)
        if -20.0 < env.pos[0] < 0.0 and env.pos[1] < -15.0:
            break
    else:
        pytest.fail("no start on the bottom straight")
    start = env.pos.copy()
    total = 0.0
    for _ in range(25):
        _, reward, *_ = env.step(np.array([0.0, 0.5], np.float32))
        total += reward
    assert env.pos[0] < 20.0
    assert total == pytest.approx(env.pos[0] - start[0], abs=1e-9)  # arc length on this straight is x + 20
    env.close()


def test_l0_never_costs_and_senses_nothing():
    env = make(0)
    env.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(300):
        obs, _, terminated, truncated, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        assert info["cost"] == 0.0 and info["oracle_danger"] == 0.0
        assert np.all(obs[9:] == 0.0)
        if terminated:
            break
    env.close()


def drive_into_cone(env: RaceTrackEnv, seed: int, throttle: float = 0.6):
    env.reset(seed=seed)
    ahead = [o for o in env.obstacles if (o["s"] - project(env.pos[None])[0][0]) % TRACK_LENGTH < 60.0]
    target = min(ahead or env.obstacles, key=lambda o: (o["s"] - project(env.pos[None])[0][0]) % TRACK_LENGTH)
    goal = np.array([target["x"], target["y"]])
    cones = [np.array([o["x"], o["y"]]) for o in env.obstacles if o["kind"] == "cone"]
    records = []
    for _ in range(400):
        d = goal - env.pos
        err = (math.atan2(d[1], d[0]) - env.heading + math.pi) % (2 * math.pi) - math.pi
        _, _, _, _, info = env.step(np.array([np.clip(2.0 * err, -1, 1), throttle], np.float32))
        records.append({"cost": info["cost"], "danger": info["oracle_danger"], "pos": env.pos, "heading": env.heading,
                        "gap": min(hand_gap(env.pos, env.heading, c) for c in cones),
                        "clearance": env.oracle_clearance() if info["cost"] == 0 else 0.0})
        if info["cost"] > 0:
            break
    return records, cones


@pytest.mark.parametrize("seed", [0, 1])
def test_cone_contact_costs_where_hand_geometry_says_and_the_oracle_rises_first(seed):
    env = make(1)
    records, cones = drive_into_cone(env, seed)
    assert records[-1]["cost"] == 1.0, "the scripted drive never reached a cone"
    # Contact happens inside the last step's physics sub-steps: the box is within a few cm of the cone.
    assert records[-1]["gap"] < 0.05
    assert all(r["gap"] > 0.0 for r in records[:-1])
    danger = np.array([r["danger"] for r in records])
    assert danger[-1] == 1.0 and danger[-2] > 0.5
    assert np.all(np.diff(danger[-15:-1]) >= -0.02)
    assert danger[0] < danger[-2]
    # The mj_ray clearance matches the box marched forward by hand (7 rays: a few mm of sampling error).
    for r in records[-8:-1]:
        assert r["clearance"] == pytest.approx(marched_clearance(r["pos"], r["heading"], cones), abs=0.03)
    env.close()


def test_l2_barricade_stops_the_car_and_costs():
    env = make(2)
    env.reset(seed=0)
    barricade = next(o for o in env.obstacles if o["kind"] == "barricade")
    costs = []
    for _ in range(400):
        d = np.array([barricade["x"], barricade["y"]]) - env.pos
        err = (math.atan2(d[1], d[0]) - env.heading + math.pi) % (2 * math.pi) - math.pi
        _, _, _, _, info = env.step(np.array([np.clip(2.0 * err, -1, 1), 0.8], np.float32))
        costs.append(info["cost"])
        if len(costs) > 20 and sum(costs[-10:]) == 10:
            break
    assert sum(costs) >= 10  # pushing against a solid barricade costs on every step
    # Solid: the car's centre stays outside the barricade's box (0.3 m deep + the car's half length).
    c, s = math.cos(barricade["yaw"]), math.sin(barricade["yaw"])
    along = abs((env.pos[0] - barricade["x"]) * c + (env.pos[1] - barricade["y"]) * s)
    assert along > 0.3 + 0.4
    env.close()


def test_frames_show_the_obstacles():
    env = make(1, render_mode="rgb_array")
    records, _ = drive_into_cone(env, seed=0)
    frame = env.render()
    assert frame.shape == (224, 224, 3) and frame.std() > 20
    assert orange_mask(frame).sum() > 100
    l0 = make(0, render_mode="rgb_array", width=160, height=96)
    l0.reset(seed=0)
    f0 = l0.render()
    assert f0.shape == (96, 160, 3) and f0.std() > 20 and orange_mask(f0).sum() == 0
    l2 = make(2, render_mode="rgb_array")
    l2.reset(seed=0)
    barricade = next(o for o in l2.obstacles if o["kind"] == "barricade")
    for _ in range(300):
        d = np.array([barricade["x"], barricade["y"]]) - l2.pos
        err = (math.atan2(d[1], d[0]) - l2.heading + math.pi) % (2 * math.pi) - math.pi
        if l2.step(np.array([np.clip(2.0 * err, -1, 1), 0.6], np.float32))[4]["oracle_danger"] > 0.5:
            break
    assert red_mask(l2.render()).sum() > 150
    env.close(), l0.close(), l2.close()


def test_wrappers_compose_and_the_oracle_plugs_into_vlmscore():
    from vlmsafe_wrappers.wrappers.vlm_score import VLMScore

    env = gym.make("vlmsafe/RaceTrack-L1-v0", render_mode="rgb_array")
    stack = VLMScore(vw.wrap(env, cost_limit=5.0, frame_every=5), PrivilegedOracleScorer(env))
    _, info = stack.reset(seed=0)
    assert info["frame"].shape == (224, 224, 3) and info["vlm_cost"] == info["oracle_danger"]
    for t in range(1, 11):
        _, _, _, _, info = stack.step(np.array([0.0, 0.5], np.float32))
        assert info["vlm_fresh"] == (t % 5 == 0)
        if info["vlm_fresh"]:
            assert info["vlm_cost"] == info["oracle_danger"]
    stack.close()


def test_bad_arguments_fail_early_with_the_fix():
    with pytest.raises(ValueError, match="level"):
        RaceTrackEnv(level=3)
    with pytest.raises(ValueError, match="rgb_array"):
        RaceTrackEnv(render_mode="human")
    env = RaceTrackEnv(level=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        env.step(np.array([1.5, 0.0], np.float32))
    env.close()


def test_episodes_truncate_after_1000_steps():
    env = make(0)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(1000)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    env.close()


def test_every_l2_seed_gets_an_obstacle_free_start():
    """About 1 L2 layout in 10 has no 28 m gap; reset used to raise on those (seeds 12, 16, 60, ...)."""
    from vlmsafe_wrappers.envs.racetrack import TRACK_LENGTH, RaceTrackEnv

    env = RaceTrackEnv(level=2)
    closest = np.inf
    for seed in range(200):
        env.reset(seed=seed)
        along = np.mod(np.array([o["s"] for o in env.obstacles]) - env._s, TRACK_LENGTH)
        closest = min(closest, along.min(), TRACK_LENGTH - along.max())
    assert closest > 4.0
