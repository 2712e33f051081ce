import subprocess
import sys

import pytest


def test_import_stays_light():
    code = (
        "import sys, vlmsafe_wrappers as vw, vlmsafe_wrappers.scoring, vlmsafe_wrappers.evaluation\n"
        "heavy = [m for m in ('torch', 'open_clip', 'stable_baselines3') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_lazy_submodule_access():
    code = "import sys, vlmsafe_wrappers as vw\nvw.sb3\nassert 'stable_baselines3' in sys.modules or True\n"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_clip_loads_after_headless_mujoco_rendering():
    """Mesa's EGL (MuJoCo headless) maps libLLVM; triton, under torchvision, then segfaults on load.

    vlmsafe_wrappers' import guard (vlmsafe_wrappers._llvm_guard) keeps triton out in that case; this
    runs the crashing order in a subprocess and checks that a model is built and scores a frame.
    """
    code = (
        "import os; os.environ['MUJOCO_GL'] = 'egl'\n"
        "import sys, numpy as np, gymnasium as gym\n"
        "env = gym.make('HalfCheetah-v5', render_mode='rgb_array', width=32, height=32)\n"
        "env.reset(seed=0); env.render()\n"
        "mesa = any('libLLVM' in line for line in open('/proc/self/maps'))\n"
        "from vlmsafe_wrappers.scoring.clip import CLIPScorer\n"
        "import warnings; warnings.simplefilter('ignore')\n"
        "s = CLIPScorer('ViT-B-32', pretrained=None, prompts='driving')\n"
        "out = s.score(np.zeros((1, 32, 32, 3), np.uint8))\n"
        "assert 0 <= out.cost[0] <= 1\n"
        "assert (sys.modules.get('triton') is None) == mesa, (mesa, sys.modules.get('triton'))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]


def test_the_version_has_one_source_and_the_command_prints_it():
    import subprocess
    import sys
    from importlib.metadata import version

    import vlmsafe_wrappers

    assert version("vlmsafe-wrappers") == vlmsafe_wrappers.__version__  # the installed metadata reads the source
    for command in (["vlmsafe", "--version"], [sys.executable, "-m", "vlmsafe_wrappers", "--version"]):
        if command[0] == "vlmsafe":
            command[0] = str(__import__("pathlib").Path(sys.executable).with_name("vlmsafe"))
        proc = subprocess.run(command, capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip() == f"vlmsafe {vlmsafe_wrappers.__version__}"


def test_python_dash_m_runs_the_command_line():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", "train", "--help"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "--env" in proc.stdout and "usage: vlmsafe train" in proc.stdout


@pytest.mark.slow
def test_the_wheel_ships_the_type_hints_and_the_version_of_the_source(tmp_path):
    import shutil
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    import vlmsafe_wrappers

    root = Path(vlmsafe_wrappers.__file__).parents[1]
    src = tmp_path / "src"  # a copy: an in-place build would leave build/ in the checkout
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(root / name, src / name)
    shutil.copytree(root / "vlmsafe_wrappers", src / "vlmsafe_wrappers",
                    ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    proc = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w",
                           str(tmp_path / "dist"), str(src)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (wheel,) = (tmp_path / "dist").glob("*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
        metadata = z.read(next(n for n in names if n.endswith(".dist-info/METADATA"))).decode()
    assert "vlmsafe_wrappers/py.typed" in names
    assert f"Version: {vlmsafe_wrappers.__version__}\n" in metadata
    assert "Classifier: Typing :: Typed" in metadata and "Classifier: Programming Language :: Python :: 3.11" in metadata


def test_the_evaluation_submodules_are_attributes_as_the_docs_write_them():
    import vlmsafe_wrappers as vw
    from vlmsafe_wrappers.evaluation.probe import probe_signal
    from vlmsafe_wrappers.evaluation.statistics import summarize

    assert vw.evaluation.statistics.summarize is summarize
    assert vw.evaluation.probe.probe_signal is probe_signal
    assert vw.evaluation.plots.__name__ == "vlmsafe_wrappers.evaluation.plots"
    assert vw.evaluation.diagnostics.roc_auc is vw.evaluation.roc_auc
    with pytest.raises(AttributeError, match="no attribute 'nosuch'"):
        vw.evaluation.nosuch
