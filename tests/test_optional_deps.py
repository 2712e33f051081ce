"""A missing optional dependency names the extra that installs it (``pip install "vlmsafe-wrappers[sb3]"``).

Every package here is installed, so a missing one is simulated: in a fresh Python process,
``sys.modules[name] = None`` before anything imports it, which makes ``import name`` (and the
import of any of its submodules) raise ``ImportError`` exactly as an uninstalled package would.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from vlmsafe_wrappers._optional import EXTRAS, MissingOptionalDependency, install_command, require

# (the package made missing, what the user runs, the extra the error must name)
CASES = [
    ("stable_baselines3", "import vlmsafe_wrappers.sb3", "sb3"),
    ("stable_baselines3", "import vlmsafe_wrappers as vw; vw.sb3", "sb3"),
    ("stable_baselines3", "import vlmsafe_wrappers.algos", "sb3"),
    ("sb3_contrib", "from vlmsafe_wrappers.sb3 import CPO", "sb3"),
    ("open_clip", "import vlmsafe_wrappers as vw; vw.scoring.CLIPScorer", "clip"),
    ("torch", "import vlmsafe_wrappers as vw; vw.scoring.CLIPScorer", "clip"),
    ("torch", "from vlmsafe_wrappers.scoring.vlmrm import VLMRMScorer", "clip"),
    ("torch", "import vlmsafe_wrappers as vw; vw.scoring.YesNoVLMScorer", "vlm"),
    ("transformers", "import vlmsafe_wrappers as vw; vw.scoring.YesNoVLMScorer.from_pretrained('some/hub-id')", "vlm"),
    ("scipy", "import vlmsafe_wrappers.evaluation.statistics", "stats"),
    ("matplotlib", "from vlmsafe_wrappers.evaluation import plots; plots.plot_roc({'a': ([0, 1], [0, 1], 0.5)}, 'r.png')",
     "stats"),
    ("highway_env", "import gymnasium as gym, vlmsafe_wrappers.envs; gym.make('vlmsafe/Highway-Easy-v0')", "highway"),
    ("pybullet", "import gymnasium as gym, vlmsafe_wrappers.envs; gym.make('vlmsafe/CarReach-v0').reset(seed=0)",
     "bullet"),
    ("mujoco", "import gymnasium as gym, vlmsafe_wrappers.envs; gym.make('vlmsafe/RaceTrack-L0-v0')", "mujoco"),
    ("mujoco", "import gymnasium as gym, vlmsafe_wrappers.envs; gym.make('vlmsafe/SafetyHopperVelocity-v1')", "mujoco"),
    ("metadrive", "import gymnasium as gym, vlmsafe_wrappers.envs; gym.make('vlmsafe/MetaDrive-Easy-v0')", "metadrive"),
]

_PROBE = textwrap.dedent('''
    import json, sys
    sys.modules[{missing!r}] = None  # "import {missing}" now raises ImportError, as if it were not installed
    try:
        exec({statement!r})
        print(json.dumps(None))
    except BaseException as error:
        print(json.dumps({{"type": type(error).__name__, "import_error": isinstance(error, ImportError),
                          "message": str(error)}}))
''')


def _run_without(missing: str, statement: str, cwd) -> dict | None:
    proc = subprocess.run([sys.executable, "-c", _PROBE.format(missing=missing, statement=statement)],
                          capture_output=True, text=True, timeout=300, cwd=cwd,
                          env={**__import__("os").environ, "MUJOCO_GL": "egl"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.parametrize(("missing", "statement", "extra"), CASES, ids=[f"{c[0]}:{c[1][-40:]}" for c in CASES])
def test_a_missing_package_names_its_extra(missing, statement, extra, tmp_path):
    error = _run_without(missing, statement, tmp_path)
    assert error is not None, f"{statement!r} ran although {missing} was missing"
    assert error["import_error"], error
    assert f'pip install "vlmsafe-wrappers[{extra}]"' in error["message"] or \
        f"pip install 'vlmsafe-wrappers[{extra}]'" in error["message"], error["message"]
    assert missing in error["message"], error["message"]


@pytest.mark.slow
def test_the_light_import_needs_no_extra(tmp_path):
    for missing in ("torch", "open_clip", "stable_baselines3", "scipy", "matplotlib", "highway_env", "mujoco"):
        assert _run_without(missing, "import vlmsafe_wrappers as vw, vlmsafe_wrappers.envs; vw.wrap", tmp_path) is None


def test_require_names_the_extra_and_keeps_the_cause(monkeypatch):
    monkeypatch.setitem(sys.modules, "fake_optional_pkg", None)
    with pytest.raises(MissingOptionalDependency) as caught:
        require("fake_optional_pkg", "sb3", "the fake part")
    message = str(caught.value)
    assert message.startswith("the fake part needs fake_optional_pkg (the 'sb3' extra)")
    assert message.endswith('Install it with: pip install "vlmsafe-wrappers[sb3]"')
    assert isinstance(caught.value, ImportError) and caught.value.name == "fake_optional_pkg"
    assert isinstance(caught.value.__cause__, ImportError)
    assert require("json", "stats", "x") is sys.modules["json"]


def test_require_refuses_an_extra_pyproject_does_not_have():
    import tomllib
    from pathlib import Path

    with pytest.raises(ValueError, match="unknown extra 'sb4'"):
        install_command("sb4")
    declared = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    assert EXTRAS <= set(declared), sorted(EXTRAS - set(declared))
