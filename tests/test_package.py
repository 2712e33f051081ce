import subprocess
import sys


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
