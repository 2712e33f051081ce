"""Atomic writes give files the mode ``open()`` would: the umask decides, not mkstemp's private 0600."""

from __future__ import annotations

import os
import stat
import subprocess
import sys

import pytest

WRITE = """
import os, sys
os.umask(int(sys.argv[2], 8))
from vlmsafe_wrappers.fileio import write_json, current_umask
assert current_umask() == int(sys.argv[2], 8), current_umask()
write_json(sys.argv[1], {"lambda": 0.5})
"""


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("umask, expected", [("022", 0o644), ("077", 0o600), ("002", 0o664)])
def test_a_new_file_gets_0666_less_the_umask(tmp_path, umask, expected):
    path = tmp_path / "state.json"
    subprocess.run([sys.executable, "-c", WRITE, str(path), umask], check=True)
    assert _mode(path) == expected
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]  # the temporary file is gone


def test_an_existing_file_keeps_its_own_mode(tmp_path):
    path = tmp_path / "state.json"
    path.write_text("{}")
    os.chmod(path, 0o640)
    subprocess.run([sys.executable, "-c", WRITE, str(path), "022"], check=True)
    assert _mode(path) == 0o640 and path.read_text().strip().startswith("{")


@pytest.mark.slow
def test_every_file_of_a_training_run_is_readable_by_the_group_and_others_under_umask_022(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--env", "vlmsafe/CarReach-v0",
                           "--method", "ppolag", "--timesteps", "64", "--n-steps", "32", "--no-progress",
                           "--out", str(out)], capture_output=True, text=True, timeout=300,
                          preexec_fn=lambda: os.umask(0o022))
    assert proc.returncode == 0, proc.stderr[-3000:]
    files = [p for p in out.rglob("*") if p.is_file() and p.name != ".lock"]
    assert len(files) >= 5, files  # config, seeds, multiplier, progress, checkpoints at least
    private = {str(p.relative_to(out)): oct(_mode(p)) for p in files if _mode(p) & 0o044 != 0o044}
    assert not private, f"files a collaborator cannot read: {private}"
