"""rl-baselines3-zoo: `python -m rl_zoo3.train` with the toolkit's env_wrapper and VLMLagrangeCallback (a subprocess)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("rl_zoo3")

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["render_mode:'rgb_array'", "width:32", "height:32", "max_episode_steps:64"]


def zoo_train(tmp_path, eval_env_kwargs):
    cmd = [sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", "vlmsafe/CarReach-v0",
           "--gym-packages", "vlmsafe_wrappers.envs", "-conf", str(ROOT / "examples/zoo/vlmppolag_carreach.yml"),
           "-f", str(tmp_path / "logs"), "-n", "256", "--seed", "0", "--eval-freq", "128", "--eval-episodes", "1",
           "-params", "n_steps:128", "batch_size:64", "n_epochs:2", "policy_kwargs:dict(net_arch=[16])",
           "env_kwargs:dict(render_mode='rgb_array', width=32, height=32, max_episode_steps=64)"]
    if eval_env_kwargs:  # the recipe: the hyperparameters' env_kwargs again, for rl_zoo3's evaluation env
        cmd += ["--eval-env-kwargs", *SMALL]
    env = {**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"}
    return subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_zoo_trains_vlmppolag_from_the_example_hyperparameter_file(tmp_path):
    done = zoo_train(tmp_path, eval_env_kwargs=True)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    out = done.stdout
    # The callback ran its multiplier updates in SB3's logger; the wrapper stack scored frames with the oracle.
    for key in ("safety/", "lambda", "eta2_term", "vlm/", "kappa_mean"):
        assert key in out, key
    assert len(list((tmp_path / "logs" / "ppo").glob("vlmsafe-CarReach-v0_1/vlmsafe-CarReach-v0.zip"))) == 1
    assert "Eval num_timesteps=256" in out


@pytest.mark.slow
def test_zoo_without_eval_env_kwargs_says_which_flag_to_add(tmp_path):
    failed = zoo_train(tmp_path, eval_env_kwargs=False)
    assert failed.returncode != 0
    assert "--eval-env-kwargs render_mode" in failed.stderr and "render_mode=None" in failed.stderr
