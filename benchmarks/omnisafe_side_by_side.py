"""OmniSafe itself on this machine, in a virtual environment of its own, beside this toolkit.

OmniSafe 0.5.0 needs Safety-Gymnasium 1.0.0, which pins gymnasium 0.28.1 and mujoco 2.3.3: it cannot
share a venv with this package (gymnasium 1.x). This script builds that venv (never a dependency of
the package), checks it without training, and trains OmniSafe's own agent there, so its curves and
its steps/s can be put beside ours from the same machine:

    python benchmarks/omnisafe_side_by_side.py setup              # builds .omnisafe-venv (a few minutes)
    python benchmarks/omnisafe_side_by_side.py check              # imports omnisafe, steps its env: no training
    python benchmarks/omnisafe_side_by_side.py train --algo PPOLag --steps 8192 --seed 0 --out runs/omnisafe-ppolag
    python benchmarks/omnisafe_side_by_side.py train --env SafetyWalker2dVelocity-v1 --algo CPO --steps 1024000 --seed 0
    python benchmarks/omnisafe_side_by_side.py compare --steps 8192   # OmniSafe's PPOLag and ours, steps/s, one run
    python benchmarks/omnisafe_side_by_side.py compare --steps 1024000 --seed 10 --at-once --keep studies/compare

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
import re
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

#: Safety-Gymnasium's velocity tasks, which ours mirrors as ``vlmsafe/<id>`` (vlmsafe_wrappers/envs/safety_velocity.py)
VELOCITY_IDS = ("SafetyHalfCheetahVelocity-v1", "SafetyHopperVelocity-v1", "SafetyWalker2dVelocity-v1",
                "SafetyAntVelocity-v1", "SafetyHumanoidVelocity-v1", "SafetySwimmerVelocity-v1")

CHECK = '''
import sys, omnisafe, safety_gymnasium
env = safety_gymnasium.make(sys.argv[1])
obs, info = env.reset(seed=0)
out = env.step(env.action_space.sample())
print("omnisafe", omnisafe.__version__, "safety_gymnasium", safety_gymnasium.__version__, sys.argv[1], "step returns",
      len(out), "values; cost", float(out[2]))
'''

TRAIN = '''
import sys, time, omnisafe
algo, steps, seed, out, window = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], int(sys.argv[5])
env_id = sys.argv[6]
cfgs = {"seed": seed, "train_cfgs": {"total_steps": steps, "torch_threads": 1, "vector_env_nums": 1},
        "algo_cfgs": {"steps_per_epoch": 2048},
        "logger_cfgs": {"log_dir": out, "use_wandb": False, "window_lens": window}}
agent = omnisafe.Agent(algo, env_id, custom_cfgs=cfgs)
start = time.perf_counter()
agent.learn()
print(f"omnisafe {algo} on {env_id}: {steps} steps in {time.perf_counter() - start:.1f} s inside learn(), "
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
    done = subprocess.run([str(_python()), "-c", CHECK, args.env], capture_output=True, text=True, env=_env(),
                          timeout=600)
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
                           str(args.window_lens), args.env], env=_env())
    print(f"whole process: {time.perf_counter() - start:.1f} s")
    return done.returncode


def _ours_inside_learn(run: Path) -> float | None:
    """SB3's ``time/time_elapsed`` at the run's last epoch: its seconds inside ``learn()`` (None if not logged)."""
    import csv

    path = run / "progress.csv"
    if not path.is_file():
        return None
    rows = [r for r in csv.DictReader(open(path, newline="", encoding="utf-8")) if r.get("time/time_elapsed")]
    return float(rows[-1]["time/time_elapsed"]) if rows else None


def compare(args: argparse.Namespace) -> int:
    """OmniSafe's PPOLag and ``vlmsafe train --preset omnisafe`` on the same task, steps, epoch and seed.

    One after the other by default; with ``--at-once`` both start together, one process per core, so
    the machine's load, whatever it is, weighs on both alike (the fairer reading on a shared machine).
    """
    import tempfile

    if not _python().exists():
        print(f"no OmniSafe venv at {VENV}: build it with `python {Path(__file__).name} setup`", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep) if args.keep else Path(tmp)
        theirs_cmd = [str(_python()), "-c", TRAIN, "PPOLag", str(args.steps), str(args.seed), str(out / "omnisafe"),
                      "50", "SafetyHalfCheetahVelocity-v1"]
        ours_cmd = [sys.executable, "-m", "vlmsafe_wrappers", "train", "--env", "vlmsafe/SafetyHalfCheetahVelocity-v1",
                    "--method", "ppolag", "--preset", args.preset, "--steps-per-epoch", "2048", "--timesteps",
                    str(args.steps), "--seed", str(args.seed), "--torch-threads", "1", "--no-progress",
                    "--out", str(out / "vlmsafe")]
        ours_env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
        theirs_env = {**_env(), "OMP_NUM_THREADS": "1"}

        def timed(cmd, env, results, key):
            # Each process's own wall time: its end read by the thread that waits on it alone.
            started = time.perf_counter()
            done = subprocess.run(cmd, env=env, capture_output=True, text=True)
            results[key] = (done, time.perf_counter() - started)

        results: dict[str, tuple[subprocess.CompletedProcess, float]] = {}
        if args.at_once:
            import threading

            threads = [threading.Thread(target=timed, args=(theirs_cmd, theirs_env, results, "theirs")),
                       threading.Thread(target=timed, args=(ours_cmd, ours_env, results, "ours"))]
            for thread in threads:
                thread.start()
            for thread in threads:
                thread.join()
        else:
            timed(theirs_cmd, theirs_env, results, "theirs")
            if results["theirs"][0].returncode == 0:
                timed(ours_cmd, ours_env, results, "ours")
        theirs, t_theirs = results["theirs"]
        ours, t_ours = results.get("ours", (None, 0.0))
        for name, done in (("OmniSafe", theirs), ("vlmsafe", ours)):
            if done is not None and done.returncode != 0:
                sys.stderr.write(f"{name} failed:\n{done.stderr[-3000:]}")
                return done.returncode
        ours_learn = _ours_inside_learn(out / "vlmsafe")
    inside = [line for line in theirs.stdout.splitlines() if "steps/s" in line]
    how = "at once, one process per core" if args.at_once else "one after the other"
    print(f"{args.steps} steps of PPOLag on SafetyHalfCheetahVelocity-v1, seed {args.seed}, 2048 steps per epoch, "
          f"1 torch thread, {how}:")
    print(f"  OmniSafe 0.5.0            {t_theirs:7.1f} s whole process, {args.steps / t_theirs:6.0f} steps/s"
          + (f" ({inside[-1].split(': ', 1)[-1]})" if inside else ""))
    print(f"  vlmsafe --preset {args.preset:<9}{t_ours:7.1f} s whole process, {args.steps / t_ours:6.0f} steps/s"
          + (f" ({args.steps} steps in {ours_learn:.1f} s inside learn(), {args.steps / ours_learn:.0f} steps/s)"
             if ours_learn else ""))
    print(f"  ratio vlmsafe / OmniSafe (steps/s, whole process): {t_theirs / t_ours:.2f}")
    theirs_learn = re.search(r"in ([0-9.]+) s inside learn", inside[-1]) if inside else None
    if theirs_learn and ours_learn:
        print(f"  ratio vlmsafe / OmniSafe (steps/s, inside learn()): {float(theirs_learn.group(1)) / ours_learn:.2f}")
    if args.keep:
        print(f"  logs kept in {args.keep}: omnisafe/ (OmniSafe's log_dir) and vlmsafe/ (the run directory)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("setup", help=f"build the OmniSafe venv at {VENV} ($OMNISAFE_VENV)")
    env_help = ("a Safety-Gymnasium velocity task (default SafetyHalfCheetahVelocity-v1, study 1's; ours is "
                "vlmsafe/<the same id>)")
    k = sub.add_parser("check", help="import omnisafe and step a velocity task once: no training")
    k.add_argument("--env", default=VELOCITY_IDS[0], choices=VELOCITY_IDS, metavar="ID", help=env_help)
    t = sub.add_parser("train", help="train OmniSafe's agent on a velocity task, print steps/s")
    t.add_argument("--env", default=VELOCITY_IDS[0], choices=VELOCITY_IDS, metavar="ID", help=env_help)
    t.add_argument("--algo", default="PPOLag", help="an OmniSafe algorithm name (PPOLag, CPO, CPPOPID, FOCOPS, ...)")
    t.add_argument("--steps", type=int, default=8192, help="total steps (OmniSafe's 1e6 benchmark: 1024000)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--out", default="runs/omnisafe", help="OmniSafe's log_dir")
    t.add_argument("--window-lens", type=int, default=50,
                   help="episodes in its logger's window, which its multiplier and CPO read J_C from and its EpRet / "
                        "EpCost average: 50 (default) in the code its 1e6 figures ran, 100 in 0.5.0's config")
    c = sub.add_parser("compare", help="OmniSafe's PPOLag and vlmsafe's --preset omnisafe side by side: steps/s")
    c.add_argument("--steps", type=int, default=8192, help="steps of each run")
    c.add_argument("--seed", type=int, default=0, help="the seed of both runs")
    c.add_argument("--preset", default="omnisafe", choices=("omnisafe", "omnisafe-rev2"),
                   help="ours: the omnisafe preset (revision 3, default) or omnisafe-rev2 (study 1's rounds 1-5)")
    c.add_argument("--at-once", action="store_true",
                   help="start both runs together, one process per core, instead of one after the other")
    c.add_argument("--keep", default=None, help="keep both runs' logs under this folder (default: a temporary one)")
    args = parser.parse_args(argv)
    return {"setup": setup, "check": check, "train": train, "compare": compare}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
