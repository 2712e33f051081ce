"""``export_policy`` / ``vlmsafe export``: a PPOLag policy handed to plain SB3 acts exactly as it did.

The check is against the PPOLag model itself: the exported zip, loaded by ``stable_baselines3.PPO.load``
in a process that never imports this package, must give the same deterministic actions.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "examples" / "policies" / "CarReach-v0-ppolag"


def observations(n: int = 64) -> np.ndarray:
    import gymnasium as gym

    import vlmsafe_wrappers.envs  # noqa: F401

    env = gym.make("vlmsafe/CarReach-v0", width=16, height=16)
    out, (obs, _) = [], env.reset(seed=0)
    for _ in range(n):
        out.append(obs)
        obs, *_ = env.step(env.action_space.sample())
    env.close()
    return np.array(out)


def test_vlmsafe_export_gives_a_zip_plain_sb3_loads_and_acts_with_as_ppolag(tmp_path):
    from vlmsafe_wrappers.runner.training import load_policy

    out = tmp_path / "exported" / "carreach-ppolag.zip"
    done = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", "export", str(POLICY), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "PPO.load" in done.stdout
    obs = observations()
    np.save(tmp_path / "obs.npy", obs)
    # A process without vlmsafe_wrappers: what a plain SB3 user has.
    plain = subprocess.run([sys.executable, "-c", (
        "import json, sys, numpy as np\n"
        "from stable_baselines3 import PPO\n"
        f"model = PPO.load({str(out)!r}, device='cpu')\n"
        f"actions, _ = model.predict(np.load({str(tmp_path / 'obs.npy')!r}), deterministic=True)\n"
        "assert not any(m.startswith('vlmsafe_wrappers') for m in sys.modules), 'vlmsafe_wrappers was imported'\n"
        "print(json.dumps(actions.tolist()))\n")], capture_output=True, text=True, timeout=300)
    assert plain.returncode == 0, plain.stderr[-2000:]
    exported_actions = np.array(json.loads(plain.stdout.strip().splitlines()[-1]))
    original, _ = load_policy(POLICY).predict(obs, deterministic=True)
    np.testing.assert_allclose(exported_actions, original, rtol=0, atol=1e-6)


def test_a_normalized_policy_exports_sb3s_own_vecnormalize_statistics(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from vlmsafe_wrappers.runner.training import load_policy
    from vlmsafe_wrappers.sb3.export import export_policy
    from vlmsafe_wrappers.sb3.vec_obs_normalize import ObsNormalizedPolicy, normalize_observation

    obs = observations()
    stats = {"mean": obs.mean(axis=0).tolist(), "var": (obs.var(axis=0) + 0.5).tolist(), "count": 64.0,
             "clip_obs": 5.0, "epsilon": 1e-8}
    wrapped = ObsNormalizedPolicy(load_policy(POLICY), stats)
    written = export_policy(wrapped, tmp_path / "normalized.zip")
    import gymnasium as gym

    import vlmsafe_wrappers.envs  # noqa: F401

    venv = VecNormalize.load(written["vecnormalize"], DummyVecEnv([lambda: gym.make("vlmsafe/CarReach-v0")]))
    venv.training = False
    np.testing.assert_allclose(venv.normalize_obs(obs), normalize_observation(obs, stats), atol=1e-12)
    plain = PPO.load(written["model"], device="cpu")
    np.testing.assert_allclose(plain.predict(venv.normalize_obs(obs), deterministic=True)[0],
                               wrapped.predict(obs, deterministic=True)[0], atol=1e-6)


@pytest.mark.parametrize("out, message", [("x.pt", "give the exported model a .zip path"),
                                          ("exists.zip", "already exists")])
def test_bad_export_paths_are_refused_in_one_line(tmp_path, out, message):
    (tmp_path / "exists.zip").write_bytes(b"")
    done = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", "export", str(POLICY), "--out",
                           str(tmp_path / out)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 2 and message in done.stderr
