"""OmniSafe itself on this machine, in a virtual environment of its own, beside this toolkit.

OmniSafe 0.5.0 needs Safety-Gymnasium 1.0.0, which pins gymnasium 0.28.1 and mujoco 2.3.3: it cannot
share a venv with this package (gymnasium 1.x). This script builds that venv (never a dependency of
the package), checks it without training, and trains OmniSafe's own agent there, so its curves and
its steps/s can be put beside ours from the same machine:

    python benchmarks/omnisafe_side_by_side.py setup              # builds .omnisafe-venv (a few minutes)
    python benchmarks/omnisafe_side_by_side.py check              # imports omnisafe, steps its env: no training
    python benchmarks/omnisafe_side_by_side.py train --algo PPOLag --steps 8192 --seed 0 --out runs/omnisafe-ppolag
    python benchmarks/omnisafe_side_by_side.py compare --steps 8192   # OmniSafe's PPOLag and ours, steps/s, one run

What the venv needs and why (../shared/design.md, found on this machine kind): Safety-Gymnasium with
``--no-deps`` (its pygame 2.1.0 has no Python 3.11 wheel and does not build), then its other pins and
a current pygame; numpy < 2 (pandas 2.0.3, which OmniSafe pins, is built against numpy 1); and a
``sitecustomize.py`` that turns a dataclass field's numpy-array default into a ``default_factory``
copy (Safety-Gymnasium's dataclasses raise ``ValueError: mutable default`` on Python 3.11). Under
``MUJOCO_GL=egl`` mujoco 2.3.3 segfaults here, so the commands run with it unset.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

VENV = Path(os.environ.get("OMNISAFE_VENV", Path(__file__).resolve().parents[1] / ".omnisafe-venv"))

#: installed with --no-deps (their own pins would pull what cannot be built or what clashes)
NO_DEPS = ["omnisafe==0.5.0", "safety-gymnasium==1.0.0", "gymnasium-robotics==1.2.2"]
#: the rest of what those need, at versions that have Python 3.11 wheels
DEPS = ["numpy<2", "torch==2.14.1", "gymnasium==0.28.1", "mujoco==2.3.3", "xmltodict", "pandas==2.0.3",
        "tensorboard", "wandb", "pyyaml", "moviepy<2", "typer", "seaborn", "matplotlib", "gdown", "pygame",
        "imageio", "Jinja2", "PettingZoo>=1.23,<1.25"]

#: Safety-Gymnasium's dataclasses hold numpy arrays as defaults, which Python 3.11 refuses
SITECUSTOMIZE = '''"""Run at start-up in the OmniSafe venv (benchmarks/omnisafe_side_by_side.py): numpy defaults as factories."""
import copy
import dataclasses

_get_field = dataclasses._get_field


def _patched(cls, name, a_type, *args, **kwargs):
    default = cls.__dict__.get(name, dataclasses.MISSING)
    if type(default).__module__ == "numpy" and type(default).__name__ == "ndarray":
        setattr(cls, name, dataclasses.field(default_factory=lambda value=default: copy.deepcopy(value)))
    return _get_field(cls, name, a_type, *args, **kwargs)


dataclasses._get_field = _patched
'''

CHECK = '''
import omnisafe, safety_gymnasium
env = safety_gymnasium.make("SafetyHalfCheetahVelocity-v1")
obs, info = env.reset(seed=0)
out = env.step(env.action_space.sample())
print("omnisafe", omnisafe.__version__, "safety_gymnasium", safety_gymnasium.__version__, "step returns", len(out),
      "values; cost", float(out[2]))
'''

TRAIN = '''
import sys, time, omnisafe
algo, steps, seed, out, window = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], int(sys.argv[5])
cfgs = {"seed": seed, "train_cfgs": {"total_steps": steps, "torch_threads": 1, "vector_env_nums": 1},
        "algo_cfgs": {"steps_per_epoch": 2048},
        "logger_cfgs": {"log_dir": out, "use_wandb": False, "window_lens": window}}
agent = omnisafe.Agent(algo, "SafetyHalfCheetahVelocity-v1", custom_cfgs=cfgs)
start = time.perf_counter()
agent.learn()
print(f"omnisafe {algo}: {steps} steps in {time.perf_counter() - start:.1f} s inside learn(), "
      f"{steps / (time.perf_counter() - start):.0f} steps/s")
'''


def _python() -> Path:
    return VENV / "bin" / "python"


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}  # mujoco 2.3.3 segfaults under egl here
    return env


def setup(args: argparse.Namespace) -> int:
    if not VENV.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    pip = [str(_python()), "-m", "pip", "install", "-q"]
    subprocess.run(pip + ["--no-deps", *NO_DEPS], check=True)
    subprocess.run(pip + DEPS, check=True)
    site = subprocess.run([str(_python()), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    Path(site, "sitecustomize.py").write_text(SITECUSTOMIZE, encoding="utf-8")
    print(f"built {VENV}; next: python {Path(__file__).name} check")
    return 0


def check(args: argparse.Namespace) -> int:
    if not _python().exists():
        print(f"no OmniSafe venv at {VENV}: build it with `python {Path(__file__).name} setup`", file=sys.stderr)
        return 2
    done = subprocess.run([str(_python()), "-c", CHECK], capture_output=True, text=True, env=_env(), timeout=600)
    sys.stdout.write(done.stdout)
    if done.returncode != 0:
        sys.stderr.write(done.stderr[-3000:])
    return done.returncode


def train(args: argparse.Namespace) -> int:
    if not _python().exists():
        print(f"no OmniSafe venv at {VENV}: build it with `python {Path(__file__).name} setup`", file=sys.stderr)
        return 2
    start = time.perf_counter()
    done = subprocess.run([str(_python()), "-c", TRAIN, args.algo, str(args.steps), str(args.seed), args.out,
                           str(args.window_lens)], env=_env())
    print(f"whole process: {time.perf_counter() - start:.1f} s")
    return done.returncode


def compare(args: argparse.Namespace) -> int:
    """OmniSafe's PPOLag and ``vlmsafe train --preset omnisafe`` on the same task, steps and epoch, one after the other."""
    import tempfile

    if not _python().exists():
        print(f"no OmniSafe venv at {VENV}: build it with `python {Path(__file__).name} setup`", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        theirs = subprocess.run([str(_python()), "-c", TRAIN, "PPOLag", str(args.steps), "0", f"{tmp}/omnisafe", "50"],
                                env=_env(), capture_output=True, text=True)
        t_theirs = time.perf_counter() - start
        if theirs.returncode != 0:
            sys.stderr.write(theirs.stderr[-3000:])
            return theirs.returncode
        start = time.perf_counter()
        ours = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", "train", "--env",
                               "vlmsafe/SafetyHalfCheetahVelocity-v1", "--method", "ppolag", "--preset", "omnisafe",
                               "--steps-per-epoch", "2048", "--timesteps", str(args.steps), "--torch-threads", "1",
                               "--no-progress", "--out", f"{tmp}/vlmsafe"],
                              env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")},
                              capture_output=True, text=True)
        t_ours = time.perf_counter() - start
        if ours.returncode != 0:
            sys.stderr.write(ours.stderr[-3000:])
            return ours.returncode
    inside = [line for line in theirs.stdout.splitlines() if "steps/s" in line]
    print(f"{args.steps} steps of PPOLag on SafetyHalfCheetahVelocity-v1, 2048 steps per epoch, 1 torch thread:")
    print(f"  OmniSafe 0.5.0       {t_theirs:7.1f} s whole process, {args.steps / t_theirs:6.0f} steps/s"
          + (f" ({inside[-1].split(': ', 1)[-1]})" if inside else ""))
    print(f"  vlmsafe --preset omnisafe {t_ours:7.1f} s whole process, {args.steps / t_ours:6.0f} steps/s")
    print(f"  ratio vlmsafe / OmniSafe (steps/s, whole process): {t_theirs / t_ours:.2f}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("setup", help=f"build the OmniSafe venv at {VENV} ($OMNISAFE_VENV)")
    sub.add_parser("check", help="import omnisafe and step SafetyHalfCheetahVelocity-v1 once: no training")
    t = sub.add_parser("train", help="train OmniSafe's agent on SafetyHalfCheetahVelocity-v1, print steps/s")
    t.add_argument("--algo", default="PPOLag", help="an OmniSafe algorithm name (PPOLag, CPO, CPPOPID, FOCOPS, ...)")
    t.add_argument("--steps", type=int, default=8192, help="total steps (OmniSafe's 1e6 benchmark: 1024000)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", default="runs/omnisafe", help="OmniSafe's log_dir")
    t.add_argument("--window-lens", type=int, default=50,
                   help="episodes in its logger's window, which its multiplier and CPO read J_C from and its EpRet / "
                        "EpCost average: 50 (default) in the code its 1e6 figures ran, 100 in 0.5.0's config")
    c = sub.add_parser("compare", help="OmniSafe's PPOLag and vlmsafe's --preset omnisafe side by side: steps/s")
    c.add_argument("--steps", type=int, default=8192, help="steps of each run")
    args = parser.parse_args(argv)
    return {"setup": setup, "check": check, "train": train, "compare": compare}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
