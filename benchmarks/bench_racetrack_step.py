"""RaceTrack's step against an earlier version of it: steps/s side by side, and the same trajectories.

The version at ``--before`` (a git revision) is loaded from git into its own module; both step
the same levels from the same seeds with the same actions, one after the other, in this process.
Every observation, reward, flag and info must agree (the speedup may not change the env), and the
steps per second of both are printed with their ratio:

    MUJOCO_GL=egl python benchmarks/bench_racetrack_step.py --before 76f25db
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from vlmsafe_wrappers.envs import racetrack as current  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def load_version(rev: str):
    source = subprocess.run(["git", "show", f"{rev}:vlmsafe_wrappers/envs/racetrack.py"], cwd=ROOT, check=True,
                            capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / f"racetrack_{rev}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(f"racetrack_{rev}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def episode(module, level: int, seed: int, steps: int) -> tuple[list, float]:
    """One seeded episode of random [steer, throttle >= 0] actions: its transitions and steps/s."""
    env = module.RaceTrackEnv(level=level, width=32, height=32)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, 2))
    actions[:, 1] = np.abs(actions[:, 1])
    out = [env.reset(seed=seed)]
    start = time.perf_counter()
    for action in actions:
        out.append(env.step(action))
        if out[-1][2] or out[-1][3]:
            break
    rate = (len(out) - 1) / (time.perf_counter() - start)
    env.close()
    return out, rate


def same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--before", required=True, help="git revision of the version to compare with")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    before = load_version(args.before)
    print(f"{'level':>5} {'seed':>4} {'steps':>5} {args.before + ' (steps/s)':>22} {'now (steps/s)':>14} {'ratio':>6}")
    for level in (0, 1, 2):
        for seed in range(args.seeds):
            old, old_rate = episode(before, level, seed, args.steps)
            new, new_rate = episode(current, level, seed, args.steps)
            if not same(old, new):
                sys.exit(f"level {level} seed {seed}: the trajectories differ: the change altered the env")
            print(f"{level:>5} {seed:>4} {len(new) - 1:>5} {old_rate:>22.0f} {new_rate:>14.0f} {new_rate / old_rate:>5.1f}x")


if __name__ == "__main__":
    main()
