"""No order of MuJoCo/EGL rendering, calibration, ``import open_clip`` or building an SB3 model crashes.

Mesa's software EGL (MuJoCo's headless renderer here) maps libLLVM; triton (imported lazily by
torch when an optimizer is built, and by open_clip) segfaulted when it loaded after it. Every
path runs in its own subprocess, because the failure is the process dying (rc 139); a regression
fails one test instead of killing the suite.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from vlmsafe_wrappers.scoring.gate import ConfidenceGate

pytestmark = pytest.mark.slow

TIMEOUT_S = 300


def _env() -> dict[str, str]:
    env = dict(os.environ, MUJOCO_GL="egl")
    env.pop("PYTHONFAULTHANDLER", None)
    return env


def run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=TIMEOUT_S, env=_env())


def run_cli(*args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", *args], capture_output=True,
                          text=True, timeout=TIMEOUT_S, env=_env())
    assert proc.returncode == 0, f"vlmsafe {' '.join(args)} exited {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    return proc


RENDER_RACETRACK = """
    import gymnasium as gym, vlmsafe_wrappers.envs
    from vlmsafe_wrappers._llvm_guard import mesa_llvm_is_loaded
    env = gym.make("vlmsafe/RaceTrack-L2-v0", render_mode="rgb_array", width=32, height=32)
    env.reset(seed=0)
    assert env.render().shape == (32, 32, 3)
    print("MESA", mesa_llvm_is_loaded())
"""

# MuJoCo rendered by plain mujoco before vlmsafe_wrappers is even imported.
RENDER_PLAIN_MUJOCO = """
    import os, mujoco
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom type='box' size='1 1 1'/></worldbody></mujoco>")
    r = mujoco.Renderer(m, 32, 32); r.update_scene(mujoco.MjData(m)); r.render(); r.close()
    import vlmsafe_wrappers
    from vlmsafe_wrappers._llvm_guard import mesa_llvm_is_loaded
    print("MESA", mesa_llvm_is_loaded())
"""

IMPORT_OPEN_CLIP = """
    import sys, open_clip
    print("OPEN_CLIP", open_clip.__name__, "triton" in sys.modules)
"""

BUILD_PPO = """
    import sys
    from stable_baselines3 import PPO
    model = PPO("MlpPolicy", "CartPole-v1", n_steps=32, batch_size=32, seed=0, device="cpu")
    model.learn(32)
    print("PPO", model.num_timesteps, "triton" in sys.modules)
"""

def _skip_unless_mesa(proc: subprocess.CompletedProcess) -> None:
    if "MESA True" not in proc.stdout and proc.returncode == 0:
        pytest.skip("MuJoCo's EGL here is not Mesa's llvmpipe (no libLLVM mapped): the clash cannot happen")


@pytest.mark.parametrize("steps", [
    pytest.param([RENDER_RACETRACK, IMPORT_OPEN_CLIP], id="render-then-open_clip"),
    pytest.param([RENDER_PLAIN_MUJOCO, IMPORT_OPEN_CLIP], id="plain-mujoco-render-then-open_clip"),
    pytest.param([RENDER_RACETRACK, BUILD_PPO], id="render-then-PPO"),
    pytest.param(["import vlmsafe_wrappers.sb3\n", RENDER_RACETRACK, IMPORT_OPEN_CLIP, BUILD_PPO],
                 id="sb3-then-render-then-open_clip-and-PPO"),
])
def test_import_orders_do_not_crash(steps):
    code = "import vlmsafe_wrappers\n" if steps[0] is not RENDER_PLAIN_MUJOCO else ""
    proc = run_python(code + "".join(textwrap.dedent(s) for s in steps))
    _skip_unless_mesa(proc)
    assert proc.returncode == 0, f"rc {proc.returncode}\n{proc.stdout}\n{proc.stderr[-3000:]}"
    if IMPORT_OPEN_CLIP in steps:
        assert "OPEN_CLIP open_clip" in proc.stdout
    if BUILD_PPO in steps:
        assert "PPO 32" in proc.stdout


def test_import_triton_after_render_is_a_clean_error_that_says_why():
    proc = run_python("import vlmsafe_wrappers\n" + textwrap.dedent(RENDER_RACETRACK) + textwrap.dedent("""
        try:
            import triton
        except ModuleNotFoundError as error:
            print("REFUSED", error)
    """))
    _skip_unless_mesa(proc)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "REFUSED" in proc.stdout and "Mesa" in proc.stdout and "libLLVM" in proc.stdout


def test_triton_before_render_is_left_alone():
    # The safe order (triton first) keeps triton: the guard only blocks the order that crashes.
    proc = run_python("import vlmsafe_wrappers, triton\n" + textwrap.dedent(RENDER_RACETRACK)
                      + "import triton.language\nprint('TRITON', triton.__name__)\n")
    _skip_unless_mesa(proc)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "TRITON triton" in proc.stdout


TINY_RACETRACK = ["--env-kwargs", json.dumps({"width": 48, "height": 48, "max_episode_steps": 40}),
                  "--frame-size", "48", "--timesteps", "32", "--steps-per-epoch", "32", "--no-progress"]


@pytest.mark.parametrize("level", [0, 1, 2])
def test_train_racetrack_calibrate_oracle(tmp_path, level):
    # The command of the issue (it segfaulted on L2), on every level.
    run_dir = tmp_path / f"l{level}"
    run_cli("train", "--env", f"vlmsafe/RaceTrack-L{level}-v0", "--method", "vlmppolag+conf", "--scorer", "oracle",
            "--calibrate", "--calibration-frames", "20", "--out", str(run_dir), *TINY_RACETRACK)
    assert (run_dir / "model.zip").is_file()
    if level == 2:
        # The trained run evaluated with diagnostics renders again after the policy (torch) is loaded.
        run_cli("eval", str(run_dir), "--seeds", "10000:10001", "--diagnostics", "--no-progress")


def test_train_racetrack_calibrate_clip_subprocess_workers(tmp_path):
    # CLIP (open_clip) built before the calibration renders, workers rendering in subprocesses.
    run_dir = tmp_path / "clip"
    run_cli("train", "--env", "vlmsafe/RaceTrack-L2-v0", "--method", "vlmppolag+conf", "--scorer", "clip",
            "--clip-pretrained", "none", "--calibrate", "--calibration-frames", "20", "--n-envs", "2", "--subproc",
            "--out", str(run_dir), *TINY_RACETRACK)
    assert (run_dir / "model.zip").is_file()


def test_calibrate_command_on_racetrack(tmp_path):
    # (`vlmsafe calibrate --scorer clip` imports open_clip before rendering, the order that was
    # always safe; test_cli covers it on CartPole.)
    run_cli("calibrate", "--env", "vlmsafe/RaceTrack-L2-v0", "--scorer", "oracle", "--frames", "20", "--frame-size",
            "48", "--out", str(tmp_path / "gate.json"), "--plot", str(tmp_path / "gate.png"))
    assert (tmp_path / "gate.json").is_file() and (tmp_path / "gate.png").is_file()
    assert ConfidenceGate.load(tmp_path / "gate.json").c == 0.0  # the oracle's neutral margin (docs/gate.md)
