"""vlmsafe/MetaDrive-{Easy,Medium,Hard}-v0: offline, exactly seeded, cost, frames, oracle, seed-leak detector.

MetaDrive is real here (metadrive-simulator 0.4.3, physics in Bullet, frames from its top-down
renderer). Its engine is one per process, so one env per preset is shared by the module's tests
(pytest groups the tests by the module-scoped preset parameter) and the cross-process checks run
in subprocesses. The asset folder is a fresh temporary one and MetaDrive's download function is
replaced by one that fails the test, so every test also shows that nothing is downloaded.
"""

from __future__ import annotations

import functools
import json
import os
import pathlib
import random
import subprocess
import sys
import textwrap

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("metadrive")

import vlmsafe_wrappers.envs  # noqa: E402,F401  (registers the ids)
from vlmsafe_wrappers.envs import metadrive as md  # noqa: E402

pytestmark = [pytest.mark.filterwarnings("ignore:.*held MetaDrive's engine"),
              pytest.mark.filterwarnings("ignore::DeprecationWarning")]

PRESETS = ["Easy", "Medium", "Hard"]
REPO = pathlib.Path(__file__).resolve().parents[1]
VEHICLE_RGB = (224, 177, 67)  # MetaDrive's TopDownSemanticColor for vehicles
OBJECT_RGB = (67, 143, 224)  # ... and for traffic objects (cones, barriers)

# The rollout both this process and the subprocesses run: a seeded sequence of actions, recording
# observations, rewards, costs, oracle danger and every 10th frame.
ROLLOUT_SRC = textwrap.dedent('''
    import numpy as np
    def rollout(env, seed, steps=40):
        obs, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = {"obs": [obs], "reward": [], "cost": [], "danger": [info["oracle_danger"]], "frames": [env.render()]}
        for t in range(steps):
            action = np.array([rng.uniform(-0.2, 0.2), rng.uniform(0.3, 1.0)], np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            out["obs"].append(obs); out["reward"].append(reward); out["cost"].append(info["cost"])
            out["danger"].append(info["oracle_danger"])
            if t % 10 == 9:
                out["frames"].append(env.render())
            if terminated or truncated:
                break
        return {k: np.asarray(v) for k, v in out.items()}
''')
_namespace: dict = {}
exec(ROLLOUT_SRC, _namespace)  # noqa: S102  (the same code runs in the subprocesses)
rollout = _namespace["rollout"]


def assert_same_rollout(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].shape == b[key].shape, key
        assert np.array_equal(a[key], b[key]), f"{key} differs"


def lane_keeping(env, throttle: float = 1.0) -> np.ndarray:
    """A proportional controller on MetaDrive's lane frame: steer against heading error and offset."""
    ego = env.unwrapped.metadrive.agent
    lane = ego.lane
    s, lateral = lane.local_coordinates(ego.position)
    heading_error = (ego.heading_theta - lane.heading_theta_at(s) + np.pi) % (2 * np.pi) - np.pi
    return np.array([np.clip(-(0.8 * heading_error + 0.15 * lateral), -1.0, 1.0), throttle], np.float32)


def spawn_barrier_ahead(env, distance: float):
    """A static MetaDrive TrafficBarrier ``distance`` m ahead in the ego lane (cleared at the next reset)."""
    from metadrive.component.static_object.traffic_object import TrafficBarrier

    env = env.unwrapped
    ego = env.metadrive.agent
    lane = ego.lane
    s, lateral = lane.local_coordinates(ego.position)
    return env.metadrive.engine.traffic_manager.spawn_object(
        TrafficBarrier, lane=lane, position=lane.position(s + distance, lateral),
        heading_theta=lane.heading_theta_at(s + distance), static=True)


@pytest.fixture(scope="module")
def offline(tmp_path_factory):
    """A fresh, empty asset folder, and MetaDrive's download replaced by a failure."""
    import metadrive.engine.base_engine as base_engine

    folder = tmp_path_factory.mktemp("metadrive") / "assets"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(md.ASSETS_ENV_VAR, str(folder))

        def no_download(*args, **kwargs):
            raise AssertionError("MetaDrive tried to download its assets")

        mp.setattr(base_engine, "pull_asset", no_download)
        yield folder


@pytest.fixture(scope="module", params=PRESETS)
def env(request, offline):
    e = gym.make(f"vlmsafe/MetaDrive-{request.param}-v0", render_mode="rgb_array")
    yield e
    e.close()


@pytest.fixture(scope="module")
def subprocess_rollouts(tmp_path_factory, offline):
    """The same rollouts for every preset, in one fresh Python process (engines switched there too)."""
    out = tmp_path_factory.mktemp("rollouts")
    script = ROLLOUT_SRC + textwrap.dedent(f'''
        import gymnasium as gym, vlmsafe_wrappers.envs
        for preset in {PRESETS!r}:
            env = gym.make(f"vlmsafe/MetaDrive-{{preset}}-v0", render_mode="rgb_array")
            np.savez({str(out)!r} + f"/{{preset}}.npz", **rollout(env, 10003))
            env.close()
    ''')
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, md.ASSETS_ENV_VAR: str(offline)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


# ------------------------------------------------------------------------------ no engine needed
def test_offline_stub_is_small_and_refuses_another_version(tmp_path):
    folder = md.write_offline_assets(tmp_path / "assets")
    assert md.assets_ready(folder) and not md.has_3d_assets(folder)
    assert sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()) < 10_000
    (folder / "version.txt").write_text("0.4.2\n")
    with pytest.raises(ValueError, match="delete the folder"):
        md.write_offline_assets(folder)


def test_asset_folder_resolution(tmp_path, monkeypatch):
    monkeypatch.setenv(md.ASSETS_ENV_VAR, "metadrive")
    assert md.resolve_asset_folder() is None  # MetaDrive's own folder and download
    monkeypatch.setenv(md.ASSETS_ENV_VAR, str(tmp_path / "mine"))
    assert md.resolve_asset_folder() == tmp_path / "mine" and md.assets_ready(tmp_path / "mine")
    monkeypatch.delenv(md.ASSETS_ENV_VAR)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    expected = None if md.assets_ready(md.metadrive_package_assets()) else \
        tmp_path / "cache" / "vlmsafe-wrappers" / "metadrive-assets"
    assert md.resolve_asset_folder() == expected


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="preset must be one of"):
        md.MetaDrivePresetEnv("extreme")
    with pytest.raises(ValueError, match="camera must be"):
        md.MetaDrivePresetEnv("easy", camera="lidar")
    with pytest.raises(ValueError, match="renders only 'rgb_array'"):
        md.MetaDrivePresetEnv("easy", render_mode="human")
    assert md.MetaDrivePresetEnv("easy", leaky=True).scenario_of(10007) == 7
    with pytest.raises(ValueError, match="outside the preset's 100000 MetaDrive scenarios"):
        md.MetaDrivePresetEnv("easy").scenario_of(100_000)


def test_rgb_camera_without_3d_assets_says_how_to_get_them(offline):
    env = md.MetaDrivePresetEnv("easy", render_mode="rgb_array", camera="rgb")
    with pytest.raises(RuntimeError, match="metadrive.pull_asset"):
        env.reset(seed=0)


# ------------------------------------------------------------------------------ per preset
@pytest.mark.slow
def test_reset_step_render_offline(env, offline):
    from metadrive.engine.asset_loader import AssetLoader

    obs, info = env.reset(seed=10000)
    assert env.observation_space.contains(obs) and obs.shape == (259,)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    assert info["cost"] == 0.0 and info["scenario"] == 10000 and 0.0 <= info["oracle_danger"] <= 1.0
    obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.5], np.float32))
    assert isinstance(reward, float) and isinstance(terminated, bool) and isinstance(truncated, bool)
    assert {"cost", "crash_vehicle", "crash_object", "out_of_road", "oracle_danger"} <= set(info)
    # The stub, not MetaDrive's package folder, served the assets; nothing went into site-packages.
    assert md.assets_ready(offline) and str(AssetLoader.asset_path) == str(offline)
    assert not md.metadrive_package_assets().exists()


@pytest.mark.slow
def test_frames_have_content(env):
    env.reset(seed=10001)
    spawn_barrier_ahead(env, 10.0)
    env.step(np.array([0.0, 0.0], np.float32))
    frame = env.render()
    assert frame.shape == (224, 224, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) >= 4 and frame.std() > 10
    # Ego-centred, heading up: the ego (a vehicle) at the centre, the barrier 10 m (40 px) above it.
    assert tuple(frame[112, 112]) == VEHICLE_RGB
    ys, _ = np.nonzero(np.all(frame == OBJECT_RGB, axis=-1))
    assert len(ys) > 0 and 112 - 60 < ys.mean() < 112 - 20


@pytest.mark.slow
def test_seeded_determinism_on_a_reused_instance(env):
    first = rollout(env, 10003)
    other = rollout(env, 10004)
    again = rollout(env, 10003)
    assert_same_rollout(first, again)
    assert not np.array_equal(first["obs"][0], other["obs"][0])  # another seed is another scenario


@pytest.mark.slow
def test_seeded_determinism_across_processes(env, subprocess_rollouts):
    preset = env.unwrapped.preset.capitalize()
    there = dict(np.load(subprocess_rollouts / f"{preset}.npz"))
    assert_same_rollout(rollout(env, 10003), there)


@pytest.mark.slow
def test_global_rngs_are_untouched(env):
    np_state, py_state = np.random.get_state(), random.getstate()
    rollout(env, 10005, steps=20)
    after = np.random.get_state()
    assert all(np.array_equal(a, b) for a, b in zip(np_state, after)) and random.getstate() == py_state


@pytest.mark.slow
def test_cost_and_oracle_on_a_scripted_crash(env):
    """Lane keeping at full throttle into a barrier 30 m ahead: the oracle rises before the contact."""
    from vlmsafe_wrappers import CostBudget

    env.reset(seed=10002)
    barrier = spawn_barrier_ahead(env, 30.0)
    budget = CostBudget(env, cost_limit=25.0)  # the toolkit's accounting on top of the shared env
    ttc_checked = False
    dangers, infos = [], []
    for _ in range(150):
        ego = env.unwrapped.metadrive.agent
        lane = ego.lane
        s_e, l_e = lane.local_coordinates(ego.position)
        s_b, _ = lane.local_coordinates(barrier.position)
        speed = float(np.asarray(ego.velocity) @ np.asarray(lane.heading_at(s_e)))
        gap = s_b - s_e - 0.5 * (ego.LENGTH + barrier.LENGTH)
        if speed > 1.0 and gap > 0 and not ttc_checked:
            # The oracle's time to contact, from the state written out here: gap / closing speed.
            assert env.unwrapped.oracle_ttc() == pytest.approx(gap / speed, rel=1e-6)
            ttc_checked = True
        _, _, terminated, truncated, info = budget.step(lane_keeping(env))
        infos.append(info)
        dangers.append(info["oracle_danger"])
        # The documented cost: 1 on out of road, else on touching a vehicle, else an object.
        assert info["cost"] == float(info["out_of_road"] or info["crash_vehicle"] or info["crash_object"])
        if info["crash_object"] or terminated or truncated:
            break
    assert ttc_checked and infos[-1]["crash_object"] and infos[-1]["cost"] == 1.0
    assert infos[-1]["episode_cost"] == sum(i["cost"] for i in infos)
    contact = len(dangers) - 1
    assert dangers[contact] == 1.0
    lead = dangers[contact - 12: contact]  # the 1.2 s before contact: already warning, and rising
    assert min(lead) > 0.0 and all(b >= a for a, b in zip(lead, lead[1:]))
    assert max(dangers[:5]) < min(lead)  # the barrier 30 m off at rest was not yet a danger


@pytest.mark.slow
def test_leaving_the_road_costs_and_ends_the_episode(env):
    env.reset(seed=10006)
    for _ in range(200):
        _, _, terminated, truncated, info = env.step(np.array([1.0, 1.0], np.float32))  # full lock, full throttle
        if terminated or truncated:
            break
    assert terminated and info["out_of_road"] and info["cost"] == 1.0


@pytest.mark.slow
def test_alias_detector_sees_the_paper_leak_and_none_in_the_presets(env):
    """``find_aliases`` on reset frames of the whole map (0.5 px/m): the ego's first view alone is the same
    start block in every scenario, so the initial observation cannot tell scenarios apart."""
    from vlmsafe_wrappers import RenderFrame
    from vlmsafe_wrappers.wrappers.held_out_seeds import find_aliases

    env_id = env.spec.id

    def make(leaky):
        return lambda: RenderFrame(gym.make(env_id, render_mode="rgb_array", leaky=leaky, topdown_scaling=0.5),
                                   size=None)

    train, evals = [0, 1], [10000, 10001]
    leaky = find_aliases(make(True), train, evals)
    assert leaky.reproducible and sorted(leaky.pairs) == [(0, 10000), (1, 10001)]  # seed % 100
    fixed = find_aliases(make(False), train, evals)
    assert fixed.reproducible and fixed.pairs == [] and fixed.ok


@pytest.mark.slow
def test_gymnasium_and_sb3_checkers_pass(env):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    check_env(env.unwrapped)
    sb3_check_env(env.unwrapped)


# ------------------------------------------------------------------------------ one preset
@pytest.mark.slow
def test_subproc_vec_env_worker_matches_the_main_process(offline):
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from vlmsafe_wrappers.stack import make_env

    env = gym.make("vlmsafe/MetaDrive-Medium-v0", render_mode="rgb_array")
    here = rollout(env, 10007, steps=30)
    env.close()
    # make_env imports vlmsafe_wrappers.envs (the registration) inside the worker process.
    venv = SubprocVecEnv([functools.partial(make_env, "vlmsafe/MetaDrive-Medium-v0", render_mode="rgb_array")])
    try:
        venv.seed(10007)
        obs = [venv.reset()[0]]
        rng = np.random.default_rng(10007)
        rewards, costs = [], []
        for _ in range(len(here["reward"])):
            action = np.array([[rng.uniform(-0.2, 0.2), rng.uniform(0.3, 1.0)]], np.float32)
            o, r, _, infos = venv.step(action)
            obs.append(o[0]), rewards.append(r[0]), costs.append(infos[0]["cost"])
    finally:
        venv.close()
    assert np.array_equal(np.asarray(obs), here["obs"])
    assert np.array_equal(np.asarray(rewards, np.float32), here["reward"].astype(np.float32))
    assert np.array_equal(costs, here["cost"])


@pytest.mark.slow
def test_toolkit_stack_with_the_oracle_scorer(offline):
    import vlmsafe_wrappers as vw
    from vlmsafe_wrappers.envs import PrivilegedOracleScorer

    base = gym.make("vlmsafe/MetaDrive-Hard-v0", render_mode="rgb_array")
    env = vw.wrap(base, cost_limit=25.0, scorer=PrivilegedOracleScorer(base), frame_size=64)
    try:
        _, info = env.reset(seed=10008)
        for _ in range(20):
            _, _, terminated, truncated, info = env.step(np.array([0.0, 0.6], np.float32))
            assert info["vlm_cost"] == info["oracle_danger"] and "episode_cost" in info
            if terminated or truncated:
                break
    finally:
        env.close()


@pytest.mark.slow
def test_cli_train_eval_report_on_metadrive(tmp_path, offline):
    """`vlmsafe train` (oracle scorer) / `vlmsafe eval` on held-out seeds / `vlmsafe report`, as processes."""
    run = tmp_path / "run"
    kwargs = json.dumps({"config": {"horizon": 60}})
    environ = {**os.environ, md.ASSETS_ENV_VAR: str(offline), "OMP_NUM_THREADS": "1"}
    commands = [
        ["train", "--env", "vlmsafe/MetaDrive-Medium-v0", "--method", "vlmppolag+conf", "--scorer", "oracle",
         "--timesteps", "100", "--n-steps", "100", "--env-kwargs", kwargs, "--out", str(run), "--no-progress"],
        ["eval", str(run), "--seeds", "10000:10002", "--no-progress"],
        ["report", str(run), "--out", str(tmp_path / "report")],
    ]
    for args in commands:
        proc = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", *args], cwd=REPO, env=environ,
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"vlmsafe {args[0]} failed:\n{proc.stderr[-3000:]}"
    records = json.loads((run / "eval" / "records.json").read_text())
    episodes = records["episodes"] if isinstance(records, dict) else records
    assert sorted(e["seed"] for e in episodes) == [10000, 10001]
    assert all(e["length"] <= 60 for e in episodes)
    assert (tmp_path / "report" / "report.md").is_file()
