"""Frames per second where they are drawn: CarReach's EGL renderer against TinyRenderer, and the
frames of RaceTrack and highway-env through RenderFrame, side by side in one run.

* ``vlmsafe/CarReach-v0`` at 224 x 224: steps/s with no frame, and with a frame every step from
  TinyRenderer (``renderer="tiny"``, what CarReach drew before), the numpy ray caster
  (``renderer="raycast"``, the default without a hardware OpenGL driver) and, where the plugin
  loads, EGL (``renderer="egl"``). Target: >= 150 steps/s with frames.
* RaceTrack-L0, Highway-Easy and Highway-Medium, a frame every step through
  ``RenderFrame(size=224)``: the deferred resize (default) against ``defer_resize=False`` (the
  per-env OpenCV resize of before), so their frames are seen to keep (or gain) speed; for highway,
  also with highway-env drawing each step's intermediate simulation frames as it did before
  ``skip_intermediate_renders`` (4 per step on Easy, 14 on Medium).

Each configuration is timed over the same seeded random actions; the configurations of one env
alternate over ``--repeats`` rounds and the medians are printed, with wall-clock and CPU rates
(CPU: this process's time, which other jobs on a shared machine disturb less; EGL's llvmpipe
threads run in this process, so they are counted).

Run:  MUJOCO_GL=egl .venv/bin/python benchmarks/bench_render.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import vlmsafe_wrappers.envs  # noqa: E402,F401  (registers the ids)
from vlmsafe_wrappers import RenderFrame  # noqa: E402

TARGET = 150.0


def rate(make, steps: int, render: bool, seed: int = 0) -> tuple[float, float]:
    """(wall, CPU) steps per second of ``steps`` seeded random steps, rendering each if asked."""
    env = make()
    env.action_space.seed(seed)
    env.reset(seed=seed)
    frame_wrapper = isinstance(env, RenderFrame)
    if render and not frame_wrapper:
        env.render()  # the first frame builds the renderer / GL context
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if render and not frame_wrapper:
            env.render()
        if terminated or truncated:
            env.reset()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env.close()
    return steps / wall, steps / max(cpu, 1e-9)


def carreach(renderer: str | None):
    def make():
        if renderer is None:
            return gym.make("vlmsafe/CarReach-v0")
        env = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array", renderer=renderer)
        env.reset(seed=0)
        if env.unwrapped.renderer_in_use != renderer:
            raise RuntimeError(f"CarReach could not use renderer {renderer!r}")
        return env
    return make


def framed(env_id: str, defer: bool, draw_intermediate: bool = False):
    """RenderFrame(224) over ``env_id``; ``draw_intermediate`` lets highway-env draw the frames in
    between of each step again (what it did before ``skip_intermediate_renders``)."""
    from vlmsafe_wrappers.wrappers import render_frame

    def make():
        env = RenderFrame(gym.make(env_id, render_mode="rgb_array"), size=224, defer_resize=defer)
        if draw_intermediate:
            skip = render_frame.skip_intermediate_renders
            render_frame.skip_intermediate_renders = lambda env: None
            close = env.close

            def restore():
                render_frame.skip_intermediate_renders = skip
                close()

            env.close = restore
        return env

    return make


def measure(rows, repeats: int, steps: int) -> dict[str, tuple[float, float]]:
    results: dict[str, list[tuple[float, float]]] = {name: [] for name, _, _ in rows}
    for rep in range(repeats):
        ordered = rows if rep % 2 == 0 else rows[::-1]
        for name, make, render in ordered:
            results[name].append(rate(make, steps, render, seed=rep))
    return {name: (statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs))
            for name, runs in results.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--repeats", type=int, default=None)
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    repeats = args.repeats or (1 if args.quick else 3)
    scale = 0.2 if args.quick else 1.0
    print(f"steps per second, median of {repeats} alternating rounds: wall-clock (CPU time of this process)")
    try:
        carreach("egl")().close()
        egl = True
    except RuntimeError:
        egl = False
    rows = [("CarReach no frames", carreach(None), False),
            ("CarReach TinyRenderer 224", carreach("tiny"), True),
            ("CarReach ray caster 224", carreach("raycast"), True)]
    if egl:
        rows.append(("CarReach EGL 224", carreach("egl"), True))
    out = measure(rows, repeats, int(400 * scale))
    for name, (wall, cpu) in out.items():
        print(f"  {name:34s} {wall:9.1f} ({cpu:9.1f})")
    tiny = out["CarReach TinyRenderer 224"]
    for name in ("CarReach ray caster 224",) + (("CarReach EGL 224",) if egl else ()):
        wall, cpu = out[name]
        print(f"  {name[9:-4]} / TinyRenderer: {wall / tiny[0]:.2f}x wall, {cpu / tiny[1]:.2f}x CPU; "
              f"target >= {TARGET:.0f} steps/s with frames: {'met' if wall >= TARGET else 'missed'} (wall)")
    if not egl:
        print("  pybullet's EGL plugin does not load here")
    for env_id, steps in (("vlmsafe/RaceTrack-L0-v0", 200), ("vlmsafe/Highway-Easy-v0", 150),
                          ("vlmsafe/Highway-Medium-v0", 60)):
        rows = [(f"{env_id} RenderFrame deferred", framed(env_id, True), True),
                (f"{env_id} RenderFrame OpenCV", framed(env_id, False), True)]
        if "Highway" in env_id:
            rows.append((f"{env_id} intermediate frames drawn", framed(env_id, True, draw_intermediate=True), True))
        for name, (wall, cpu) in measure(rows, repeats, max(10, int(steps * scale))).items():
            print(f"  {name:50s} {wall:9.1f} ({cpu:9.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
