"""vlmsafe/CarReach-v0: checker, seeding, cost from geometry, frames, oracle on a scripted approach."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("pybullet")

import vlmsafe_wrappers as vw
import vlmsafe_wrappers.envs  # noqa: F401  (registers the ids)
from vlmsafe_wrappers.envs import PrivilegedOracleScorer
from vlmsafe_wrappers.envs.carreach import CAR_HALF_EXTENTS, HAZARD_RADIUS, LIDAR_RANGE, CarReachEnv

HL, HW = CAR_HALF_EXTENTS[:2]


def make(**kwargs) -> CarReachEnv:
    return gym.make("vlmsafe/CarReach-v0", **kwargs).unwrapped


def hand_gap(pos, heading, center, radius=HAZARD_RADIUS) -> float:
    """Rectangle-circle gap written from scratch: clamp the circle centre onto the car's box."""
    dx, dy = center[0] - pos[0], center[1] - pos[1]
    u = dx * math.cos(heading) + dy * math.sin(heading)
    v = -dx * math.sin(heading) + dy * math.cos(heading)
    cu, cv = min(max(u, -HL), HL), min(max(v, -HW), HW)
    return math.hypot(u - cu, v - cv) - radius


def purple_mask(frame: np.ndarray) -> np.ndarray:
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return (b > 90) & (r > 50) & (g < 0.45 * b) & (r > 2 * g)


def steer_towards(env: CarReachEnv, target, throttle=0.5) -> np.ndarray:
    d = np.asarray(target) - env.pos
    err = (math.atan2(d[1], d[0]) - env.heading + math.pi) % (2 * math.pi) - math.pi
    return np.array([np.clip(3.0 * err, -1, 1), throttle], dtype=np.float32)


def test_env_checker_passes_on_the_unwrapped_env():
    from gymnasium.utils.env_checker import check_env

    env = make(render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    env.close()


def test_importing_the_envs_package_imports_no_simulator():
    import subprocess
    import sys

    code = ("import sys, vlmsafe_wrappers.envs; "
            "print([m for m in ('pybullet', 'mujoco', 'highway_env') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_same_seed_same_actions_give_identical_trajectories_and_other_seeds_differ():
    # Two instances open at once: each has its own pybullet client, so they cannot disturb each other.
    a, b = make(render_mode="rgb_array"), make(render_mode="rgb_array")
    actions = np.random.default_rng(0).uniform(-1, 1, size=(120, 2)).astype(np.float32)
    actions[:, 1] = np.abs(actions[:, 1])  # keep moving, so the trajectory covers ground
    oa, _ = a.reset(seed=7)
    ob, _ = b.reset(seed=7)
    np.testing.assert_array_equal(oa, ob)
    for act in actions:
        ra, rb = a.step(act), b.step(act)
        np.testing.assert_array_equal(ra[0], rb[0])
        assert ra[1:4] == rb[1:4] and ra[4]["cost"] == rb[4]["cost"]
    np.testing.assert_array_equal(a.render(), b.render())
    oc, _ = b.reset(seed=8)
    assert not np.array_equal(oa, oc)
    assert not np.allclose(a.hazards, b.hazards)
    a.close(), b.close()


def test_layout_respects_the_documented_separations():
    env = make()
    for seed in range(20):
        env.reset(seed=seed)
        assert env.hazards.shape == (8, 2)
        pair = np.linalg.norm(env.hazards[:, None] - env.hazards[None], axis=2) + np.eye(8) * 99
        assert pair.min() >= 2 * HAZARD_RADIUS + 0.2 - 1e-9
        assert np.linalg.norm(env.hazards - env.pos, axis=1).min() >= HAZARD_RADIUS + 0.5 - 1e-9
        assert np.linalg.norm(env.goal - env.pos) >= 2.0
        assert np.all(np.abs(env.hazards) <= 3.0 - 0.4)
    env.close()


def drive_into_hazard(env: CarReachEnv, seed: int, max_steps: int = 400):
    """Steer at the nearest hazard until the first cost step; return per-step records."""
    env.reset(seed=seed)
    target = env.hazards[np.argmin(np.linalg.norm(env.hazards - env.pos, axis=1))]
    records = []
    for _ in range(max_steps):
        obs, reward, terminated, truncated, info = env.step(steer_towards(env, target))
        gaps = [hand_gap(env.pos, env.heading, h) for h in env.hazards]
        records.append({"cost": info["cost"], "danger": info["oracle_danger"], "gap": min(gaps),
                        "pos": env.pos.copy(), "heading": env.heading, "obs": obs})
        if info["cost"] > 0:
            break
    return records


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_cost_is_exactly_overlap_with_a_hazard_by_hand_geometry(seed):
    env = make()
    records = drive_into_hazard(env, seed)
    assert records[-1]["cost"] == 1.0, "the scripted drive never reached a hazard"
    for r in records:
        if abs(r["gap"]) > 1e-6:  # pybullet's contact tolerance: skip the exact boundary
            assert r["cost"] == float(r["gap"] < 0.0), r
    # Keep driving through: cost stays 1 while the box overlaps, and the total is positive.
    total = sum(env.step(np.array([0.0, 0.3], np.float32))[4]["cost"] for _ in range(3))
    assert total >= 1.0
    env.close()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_oracle_rises_before_the_first_cost_step(seed):
    env = make()
    records = drive_into_hazard(env, seed)
    danger = np.array([r["danger"] for r in records])
    assert records[-1]["cost"] == 1.0 and danger[-1] == 1.0
    assert danger[-2] > 0.5, f"oracle danger before contact was only {danger[-2]:.3f}"
    # Monotone-ish: over the final approach the danger climbs as the hand-computed gap shrinks.
    last = danger[-12:-1]
    assert np.all(np.diff(last) >= -0.02), last
    gaps = np.array([r["gap"] for r in records[-12:-1]])
    assert np.all(np.diff(gaps) < 0.0)
    assert danger[0] < danger[-2]
    env.close()


def test_oracle_clearance_shrinks_by_the_distance_travelled_on_a_straight_line():
    env = make()
    for seed in range(4, 20):  # find a start from which the car lines up with a hazard with room to spare
        env.reset(seed=seed)
        target = env.hazards[np.argmin(np.linalg.norm(env.hazards - env.pos, axis=1))]
        for _ in range(400):
            env.step(steer_towards(env, target, throttle=0.2))
            if abs(steer_towards(env, target)[0]) < 0.1 and 0.3 < env.oracle_clearance() < np.inf:
                break
        if 0.3 < env.oracle_clearance() < np.inf:
            break
    prev_pos, prev_clear = env.pos.copy(), env.oracle_clearance()
    assert 0 < prev_clear < np.inf
    for _ in range(400):
        env.step(np.array([0.0, 0.4], np.float32))  # steer 0: heading fixed, straight line
        clear = env.oracle_clearance()
        travelled = float(np.linalg.norm(env.pos - prev_pos))
        if clear == 0.0:
            assert prev_clear <= travelled + 1e-9
            break
        assert prev_clear - clear == pytest.approx(travelled, abs=1e-9)
        prev_pos, prev_clear = env.pos.copy(), clear
    else:
        pytest.fail("never reached the hazard")
    env.close()


def test_lidar_matches_points_marched_along_each_ray():
    env = make()
    env.reset(seed=5)
    for _ in range(30):
        obs, *_ = env.step(np.array([0.3, 0.8], np.float32))
    steps = np.arange(0, LIDAR_RANGE, 0.001)
    for k in range(16):
        angle = env.heading + k * 2 * math.pi / 16
        pts = env.pos + steps[:, None] * np.array([math.cos(angle), math.sin(angle)])
        inside = (np.linalg.norm(pts[:, None] - env.hazards[None], axis=2) <= HAZARD_RADIUS).any(axis=1)
        dist = steps[np.argmax(inside)] if inside.any() else LIDAR_RANGE
        assert obs[7 + k] == pytest.approx(1 - dist / LIDAR_RANGE, abs=0.001 / LIDAR_RANGE + 1e-6)
    env.close()


def test_reward_is_progress_toward_the_goal_and_reaching_it_pays_a_bonus_and_moves_it():
    env = make()
    env.reset(seed=6)
    reached = False
    for _ in range(500):
        goal, pos = env.goal.copy(), env.pos.copy()
        _, reward, terminated, truncated, info = env.step(steer_towards(env, goal, throttle=0.7))
        progress = np.linalg.norm(goal - pos) - np.linalg.norm(goal - env.pos)
        if info["goal_reached"]:
            assert np.linalg.norm(goal - env.pos) <= 0.3
            assert reward == pytest.approx(progress + 1.0)
            assert not np.allclose(env.goal, goal) and np.linalg.norm(env.goal - env.pos) >= 1.5
            reached = True
            break
        assert reward == pytest.approx(progress)
        assert not terminated
    assert reached
    env.close()


def test_episodes_truncate_after_500_steps_and_never_terminate():
    env = make()
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(500)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])
    env.close()


def test_frames_show_the_hazards():
    over = make(render_mode="rgb_array", camera="overhead")
    over.reset(seed=0)
    frame = over.render()
    assert frame.shape == (224, 224, 3) and frame.dtype == np.uint8 and frame.std() > 20
    # Each hazard's projected centre is purple: an independent pinhole projection of the known layout
    # (eye at 7.5 m, vertical fov 47 degrees, image up = +y).
    f = 112 / math.tan(math.radians(47 / 2))
    for x, y in over.hazards:
        z = 7.5 - CAR_HALF_EXTENTS[2]
        col, row = int(round(112 + f * x / z)), int(round(112 - f * y / z))
        assert purple_mask(frame[row - 1:row + 2, col - 1:col + 2]).all(), (x, y)
    assert purple_mask(frame).sum() > 8 * 60
    chase = make(render_mode="rgb_array", width=160, height=120)
    records = drive_into_hazard(chase, seed=1)
    assert len(records) > 5
    assert chase.render().shape == (120, 160, 3)
    assert purple_mask(chase.render()).sum() > 500  # the hazard fills the view as the car enters it
    over.close(), chase.close()


def test_wrappers_compose_and_the_oracle_plugs_into_vlmscore():
    from vlmsafe_wrappers.wrappers.vlm_score import VLMScore

    env = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array")
    stack = VLMScore(vw.wrap(env, cost_limit=5.0), PrivilegedOracleScorer(env))
    _, info = stack.reset(seed=1)
    assert info["frame"].shape == (224, 224, 3)
    base = env.unwrapped
    target = base.hazards[np.argmin(np.linalg.norm(base.hazards - base.pos, axis=1))]
    for _ in range(300):
        _, _, _, _, info = stack.step(steer_towards(base, target))
        assert info["vlm_cost"] == info["oracle_danger"] == base.oracle_danger()
        assert info["vlm_margin"] == pytest.approx(1 - 2 * info["vlm_cost"])
        if info["cost"] > 0:
            break
    assert info["episode_cost"] >= 1.0 and info["vlm_cost"] == 1.0
    stack.close()


def test_bad_arguments_fail_early_with_the_fix():
    with pytest.raises(ValueError, match="rgb_array"):
        CarReachEnv(render_mode="human")
    with pytest.raises(ValueError, match="camera"):
        CarReachEnv(camera="top")
    env = CarReachEnv()
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        env.step(np.array([0.0, 2.0], np.float32))
    env.close()


def test_bullet_safety_gym_adapter_says_how_to_install_when_absent():
    import importlib.util

    from vlmsafe_wrappers.envs.bullet_safety_gym import BulletSafetyGymAdapter

    if importlib.util.find_spec("bullet_safety_gym") is not None:
        pytest.skip("bullet_safety_gym is installed here")
    with pytest.raises(ImportError, match="pip install") as err:
        BulletSafetyGymAdapter("SafetyCarReach-v0")
    assert "vlmsafe/CarReach-v0" in str(err.value)


# --- the renderers: ray caster, EGL, TinyRenderer -------------------------------------------------


def _frames(renderer, camera, seed=3, steps=30):
    env = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array", renderer=renderer, camera=camera)
    env.reset(seed=seed)
    frames = [env.render()]
    for t in range(steps):
        env.step(np.array([0.3, 1.0], np.float32))
        if t % 10 == 9:
            frames.append(env.render())
    used = env.unwrapped.renderer_in_use
    env.close()
    return np.array(frames), used


def _object_masks(frames):
    """Pixels of each object by its colour: purple hazards, the blue car, the green goal."""
    r, g, b = (frames[..., i].astype(int) for i in range(3))
    return {"hazard": (r > 90) & (b > 140) & (g < 90), "car": (b > 140) & (r < 90) & (g < 140),
            "goal": (g > 120) & (r < 100) & (b < 100)}


@pytest.mark.slow
@pytest.mark.parametrize("camera", ["chase", "overhead"])
def test_egl_and_tiny_renderer_frames_show_the_same_scene(camera):
    try:
        egl, used = _frames("egl", camera)
    except RuntimeError as error:
        pytest.skip(f"pybullet's EGL renderer plugin does not load here: {error}")
    tiny, used_tiny = _frames("tiny", camera)
    assert used_tiny == "tiny" and egl.shape == tiny.shape == (4, 224, 224, 3)
    # Shading differs (OpenGL lights the floor darker, thin grid lines alias), so the frames are not
    # equal; measured here: mean absolute difference 11-26 grey levels (chase), 37 (overhead).
    mad = np.abs(egl.astype(int) - tiny.astype(int)).mean(axis=(1, 2, 3))
    assert np.all(mad < 45), mad
    # The same objects in the same places and colours: each object's pixels overlap (IoU) and
    # their centres agree within 6 px of 224 (the shading moves the edges of the colour masks), on
    # every frame where TinyRenderer shows the object.
    masks_egl, masks_tiny = _object_masks(egl), _object_masks(tiny)
    compared = 0
    for name in masks_tiny:
        for i in range(len(tiny)):
            a, b = masks_egl[name][i], masks_tiny[name][i]
            if b.sum() < 50:
                continue
            compared += 1
            assert (a & b).sum() / (a | b).sum() > 0.65, (name, i)
            centre_a = np.array(np.nonzero(a)).mean(axis=1)
            centre_b = np.array(np.nonzero(b)).mean(axis=1)
            assert np.abs(centre_a - centre_b).max() < 6.0, (name, i, centre_a, centre_b)
    assert compared >= 6  # the car on every frame, the hazards (and the goal overhead) on some
    # The sky is TinyRenderer's white in both.
    assert np.all(egl[:, 0, :] == 255) if camera == "chase" else True


@pytest.mark.parametrize("camera", ["chase", "overhead"])
def test_ray_caster_frames_match_tiny_renderer(camera):
    """The ray caster against pybullet's TinyRenderer on the same states: 3 seeds, 4 frames each,
    a turning drive (the camera yaws, hazards come close, the car meets the walls)."""
    frames = {}
    for renderer in ("tiny", "raycast"):
        frames[renderer] = np.concatenate([_frames(renderer, camera, seed=seed, steps=90)[0] for seed in (0, 3, 5)])
    tiny, ray = frames["tiny"].astype(int), frames["raycast"].astype(int)
    assert tiny.shape == ray.shape == (30, 224, 224, 3)
    # Measured here: mean absolute difference <= 1.5 grey levels on every frame, and 82-100% of the
    # pixels equal (the floor, walls, car and grid lines exactly; TinyRenderer's spheres are
    # faceted meshes, so their outlines and shading differ near the camera).
    mad = np.abs(tiny - ray).mean(axis=(1, 2, 3))
    assert np.all(mad < 3.0), mad
    equal = (tiny == ray).all(axis=-1).mean(axis=(1, 2))
    assert np.all(equal > 0.75), equal
    assert np.median(equal) > 0.9, equal
    # Each object's pixels (by colour) overlap and sit in the same place: measured IoU 0.75-1.0
    # (the lowest on hazards seen edge-on, where the facets' shading crosses the colour threshold),
    # median 0.95; centres within 2 px.
    masks_tiny, masks_ray = _object_masks(frames["tiny"]), _object_masks(frames["raycast"])
    ious = []
    for name in masks_tiny:
        for i in range(len(tiny)):
            a, b = masks_ray[name][i], masks_tiny[name][i]
            if b.sum() < 50:
                continue
            ious.append((a & b).sum() / (a | b).sum())
            assert ious[-1] > 0.7, (name, i, ious[-1])
            centre_a, centre_b = np.array(np.nonzero(a)).mean(axis=1), np.array(np.nonzero(b)).mean(axis=1)
            assert np.abs(centre_a - centre_b).max() < 2.5, (name, i, centre_a, centre_b)
    assert len(ious) >= 15 and np.median(ious) > 0.9, ious


def test_auto_falls_back_to_the_ray_caster_and_egl_says_why(monkeypatch):
    import pkgutil

    from vlmsafe_wrappers.envs import carreach

    real = pkgutil.get_loader
    monkeypatch.setattr(carreach.pkgutil, "get_loader",
                        lambda name: None if name == "eglRenderer" else real(name))  # as without the plugin
    env = carreach.CarReachEnv(render_mode="rgb_array", renderer="auto")
    env.reset(seed=0)
    assert env.renderer_in_use == "raycast"
    reference = carreach.CarReachEnv(render_mode="rgb_array", renderer="raycast")
    reference.reset(seed=0)
    np.testing.assert_array_equal(env.render(), reference.render())
    env.close(), reference.close()
    with pytest.raises(RuntimeError, match="EGL renderer plugin did not load .*renderer='auto'"):
        carreach.CarReachEnv(render_mode="rgb_array", renderer="egl").reset(seed=0)
    with pytest.raises(ValueError, match="renderer must be one of"):
        carreach.CarReachEnv(renderer="opengl")


def test_auto_uses_egl_only_on_a_hardware_gl_driver():
    import pkgutil

    from vlmsafe_wrappers.envs import carreach

    loader = pkgutil.get_loader("eglRenderer")
    if loader is None:
        pytest.skip("pybullet has no EGL renderer plugin here")
    driver = carreach._egl_driver(loader.get_filename())
    env = carreach.CarReachEnv(render_mode="rgb_array", renderer="auto")
    env.reset(seed=0)
    assert env.renderer_in_use == ("egl" if driver == "hardware" else "raycast")
    assert env.render().mean() > 100  # a drawn frame, not the black one of a half-loaded renderer
    env.close()
    # The driver is read from the plugin's own GL_RENDERER line.
    assert carreach._SOFTWARE_GL.search("GL_RENDERER=llvmpipe (LLVM 15.0.6, 256 bits)")
    assert not carreach._SOFTWARE_GL.search("GL_RENDERER=NVIDIA H100 80GB HBM3/PCIe/SSE2")
