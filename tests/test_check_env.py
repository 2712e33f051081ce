"""Gymnasium's and SB3's env checkers on the whole ``vw.wrap`` stack over real envs.

Gymnasium's ``check_env`` (default arguments) rebuilds the stack from ``env.spec`` in every render
mode the metadata lists; RenderFrame lists only "rgb_array", the one mode the stack works in.
"""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import vlmsafe_wrappers as vw
from helpers_vlm import FrameStatsScorer, cartpole_cost

ENVS = [
    pytest.param("CartPole-v1", {}, id="cartpole"),
    pytest.param("HalfCheetah-v5", {"width": 64, "height": 64}, id="mujoco", marks=pytest.mark.slow),
    pytest.param("highway-fast-v0", {}, id="highway", marks=pytest.mark.slow),
]


def make_stack(env_id, kwargs):
    if env_id.startswith("highway"):
        pytest.importorskip("highway_env")
    if env_id.startswith("HalfCheetah"):
        pytest.importorskip("mujoco")
    env = vw.make_env(env_id, render_mode="rgb_array", **kwargs)
    cost_fn = cartpole_cost if env_id == "CartPole-v1" else None
    if env_id.startswith("HalfCheetah"):
        cost_fn = lambda obs, *_: float(abs(obs[0]) > 0.5)  # noqa: E731  (any cost; the checker reads it)
    return vw.wrap(env, cost_limit=25.0, cost_fn=cost_fn, scorer=FrameStatsScorer(), frame_size=32)


@pytest.mark.parametrize("env_id, kwargs", ENVS)
def test_gymnasium_check_env_with_default_arguments(env_id, kwargs):
    env = make_stack(env_id, kwargs)
    assert "human" in env.unwrapped.metadata["render_modes"]  # the case that used to fail
    assert env.metadata["render_modes"] == ["rgb_array"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the checker's advice on unbounded boxes and wrapped envs
        gym_check_env(env)
    # The stack really scores in the rebuilt mode: the spec makes a working stack.
    rebuilt = env.spec.make(render_mode="rgb_array")
    _, info = rebuilt.reset(seed=0)
    assert info["frame"].dtype == np.uint8 and 0.0 <= info["vlm_reward"] <= 1.0
    rebuilt.close()
    env.close()


@pytest.mark.parametrize("env_id, kwargs", ENVS)
def test_sb3_check_env_keeps_passing(env_id, kwargs):
    env = make_stack(env_id, kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # SB3's checker warns about what it finds wrong
        warnings.filterwarnings("ignore", message=".*(normaliz|symmetric|Box|unbounded|render|unconventional shape).*")
        sb3_check_env(env, warn=True)
    env.close()


def test_render_modes_of_the_env_itself_are_untouched():
    raw = gym.make("CartPole-v1", render_mode="rgb_array")
    env = vw.RenderFrame(raw, size=32)
    assert raw.metadata["render_modes"] == ["human", "rgb_array"]
    assert env.metadata["render_modes"] == ["rgb_array"]
    assert env.metadata["render_fps"] == raw.metadata["render_fps"]


# ----------------------------------------------------------------------------- every registered vlmsafe/* id


def _vlmsafe_ids():
    import vlmsafe_wrappers.envs  # noqa: F401  (registers them)
    from vlmsafe_wrappers.envs import ENV_IDS

    for env_id in ENV_IDS:
        marks = [pytest.mark.slow] if "MetaDrive" in env_id else []  # its engine: seconds, and one per process
        yield pytest.param(env_id, id=env_id.removeprefix("vlmsafe/"), marks=marks)


def _make_or_skip(env_id):
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return gym.make(env_id)
    except (ImportError, gym.error.DependencyNotInstalled) as exc:
        pytest.skip(f"{env_id} cannot be built here: {str(exc)[:120]}")


#: Gymnasium's MuJoCo locomotion envs (the velocity tasks subclass them) list "human" among their render
#: modes, which opens a GLFW window: on a machine without a display GLFW aborts the process. Their
#: rgb_array render is checked by hand below (docs/envs.md says so).
HUMAN_WINDOW = ("Velocity",)


def _gymnasium_checks(env_id):
    env = _make_or_skip(env_id)
    skip_render = any(part in env_id for part in HUMAN_WINDOW)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the checker's notes on unbounded boxes and float precision
            gym_check_env(env.unwrapped, skip_render_check=skip_render)
            gym_check_env(env, skip_render_check=skip_render)  # as gym.make returns it (its spec rebuilds it)
            sb3_check_env(env, warn=True)
    finally:
        env.close()
    if skip_render:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make(env_id, render_mode="rgb_array", width=32, height=32)
        env.reset(seed=0)
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.shape == (32, 32, 3)
        env.close()


@pytest.mark.parametrize("env_id", list(_vlmsafe_ids()))
def test_gymnasium_and_sb3_checkers_pass_on_every_registered_vlmsafe_id(env_id):
    if "MetaDrive" in env_id:
        # MetaDrive runs one engine per process: each id checked in a process of its own.
        import subprocess
        import sys
        from pathlib import Path

        code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import test_check_env as t; "
                f"t._gymnasium_checks({env_id!r})")
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
        if "Skipped" in proc.stderr and proc.returncode != 0:
            pytest.skip(proc.stderr.strip().splitlines()[-1])
        assert proc.returncode == 0, proc.stderr[-3000:]
        return
    _gymnasium_checks(env_id)
