"""benchmarks/omnisafe_side_by_side.py: its help, and a dry run of OmniSafe's venv (no training), as processes.

OmniSafe lives in a venv of its own (it pins gymnasium 0.28.1); the dry run is skipped, with the reason,
where that venv has not been built (``python benchmarks/omnisafe_side_by_side.py setup``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "omnisafe_side_by_side.py"


def run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout)


def test_the_script_says_what_it_does():
    done = run("--help")
    assert done.returncode == 0
    for command in ("setup", "check", "train", "compare"):
        assert command in done.stdout
    compare = run("compare", "--help")
    assert compare.returncode == 0 and all(flag in compare.stdout for flag in ("--at-once", "--seed", "--keep"))


def test_check_without_a_venv_says_how_to_build_it(tmp_path, monkeypatch):
    monkeypatch.setenv("OMNISAFE_VENV", str(tmp_path / "absent"))
    done = subprocess.run([sys.executable, str(SCRIPT), "check"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "build it with" in done.stderr


def test_check_steps_omnisafes_env_without_training():
    venv = Path(__import__("os").environ.get("OMNISAFE_VENV", SCRIPT.parents[1] / ".omnisafe-venv"))
    if not (venv / "bin" / "python").exists():
        pytest.skip(f"no OmniSafe venv at {venv}: `python benchmarks/omnisafe_side_by_side.py setup` builds it")
    done = run("check")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "omnisafe 0.5.0" in done.stdout and "step returns 6 values" in done.stdout


def test_train_and_check_take_any_velocity_task_and_refuse_another_id_naming_the_ids():
    for command in ("train", "check"):
        helped = run(command, "--help")
        assert helped.returncode == 0 and "--env ID" in helped.stdout, helped.stdout
        refused = run(command, "--env", "SafetyWalker2dVelocity-v0")
        assert refused.returncode == 2, refused.stderr
        assert "invalid choice: 'SafetyWalker2dVelocity-v0'" in refused.stderr
        assert "SafetyWalker2dVelocity-v1" in refused.stderr and "SafetyHopperVelocity-v1" in refused.stderr


def test_check_steps_the_task_it_is_given():
    venv = Path(__import__("os").environ.get("OMNISAFE_VENV", SCRIPT.parents[1] / ".omnisafe-venv"))
    if not (venv / "bin" / "python").exists():
        pytest.skip(f"no OmniSafe venv at {venv}: `python benchmarks/omnisafe_side_by_side.py setup` builds it")
    done = run("check", "--env", "SafetyWalker2dVelocity-v1")
    assert done.returncode == 0, done.stderr[-2000:]
    assert "SafetyWalker2dVelocity-v1 step returns 6 values" in done.stdout, done.stdout


def test_its_velocity_ids_are_the_tasks_ours_mirrors():
    """VELOCITY_IDS is written out (the script runs without importing MuJoCo); it must not drift from ours."""
    import importlib.util

    pytest.importorskip("mujoco")
    from vlmsafe_wrappers.envs.safety_velocity import VELOCITY_TASKS

    spec = importlib.util.spec_from_file_location("omnisafe_side_by_side", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.VELOCITY_IDS == tuple(VELOCITY_TASKS)
