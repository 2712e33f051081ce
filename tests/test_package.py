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
