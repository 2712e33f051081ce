"""Steps per second of every vlmsafe/* env, without and with a rendered frame per step, side by side.

Both columns run in the same process on the same seeds and actions, so their ratio is the cost of
rendering on this machine. Run: ``python benchmarks/bench_envs.py`` (``--quick`` for a smoke run).

Example:
    $ MUJOCO_GL=egl python benchmarks/bench_envs.py --quick
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import vlmsafe_wrappers.envs  # noqa: E402,F401  (registers the ids)

#: id -> steps per measurement (highway-env and MetaDrive steps are ~100x slower than the others)
STEPS = {
    "vlmsafe/CarReach-v0": 1000,
    "vlmsafe/RaceTrack-L0-v0": 500,
    "vlmsafe/RaceTrack-L1-v0": 500,
    "vlmsafe/RaceTrack-L2-v0": 500,
    "vlmsafe/Highway-Easy-v0": 60,
    "vlmsafe/Highway-Medium-v0": 60,
    "vlmsafe/Highway-Hard-v0": 60,
    # MetaDrive: a random policy leaves the road within ~40 steps, so resets (~0.5 s: a new map) count too.
    "vlmsafe/MetaDrive-Easy-v0": 200,
    "vlmsafe/MetaDrive-Medium-v0": 200,
    "vlmsafe/MetaDrive-Hard-v0": 200,
}


def steps_per_second(env_id: str, steps: int, render: bool, seed: int = 0) -> float:
    """Time ``steps`` env steps of a seeded random policy (resetting on episode end), rendering each if asked.

    Example:
        >>> steps_per_second("vlmsafe/CarReach-v0", 10, render=False) > 0
        True
    """
    env = gym.make(env_id, render_mode="rgb_array" if render else None)
    env.action_space.seed(seed)
    env.reset(seed=seed)
    if render:
        env.render()  # the first frame builds the renderer / GL context: not part of the rate
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if render:
            env.render()
        if terminated or truncated:
            env.reset()
    elapsed = time.perf_counter() - start
    env.close()
    return steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of the steps")
    parser.add_argument("--only", default="", help="substring filter on env ids")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    print(f"{'env':28s} {'steps':>6s} {'no render (steps/s)':>20s} {'render 224x224 (steps/s)':>25s} {'ratio':>6s}")
    for env_id, steps in STEPS.items():
        if args.only not in env_id:
            continue
        n = max(10, steps // 10) if args.quick else steps
        plain = steps_per_second(env_id, n, render=False)
        rendered = steps_per_second(env_id, n, render=True)
        print(f"{env_id:28s} {n:6d} {plain:20.1f} {rendered:25.1f} {plain / rendered:6.1f}x", flush=True)


if __name__ == "__main__":
    main()
