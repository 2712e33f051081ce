"""What an oracle run saves by not rendering: the same training with and without frames, side by side.

The privileged oracle reads simulator state, so its runs put a 1 x 1 placeholder where the frame
would be (``PixelFreeFrames``) instead of rendering one per step. This times, in one process and
alternating over the repeats, the same ``build_training`` run (the code ``vlmsafe train`` runs) in
three configurations on ``vlmsafe/CarReach-v0`` at the study's settings (32 px frames):

* ``ppolag``: no VLM, nothing rendered (the floor);
* ``vlmppolag oracle``: the oracle with placeholder frames (what runs now);
* ``vlmppolag oracle, rendered``: the same with every frame rendered (what ran before).

Both oracle runs train the same steps to the last digit (tests/test_pixel_free_frames.py), so the
ratio is the whole gain. One torch thread, as a sweep's trials use.

Run:  MUJOCO_GL=egl .venv/bin/python benchmarks/bench_oracle_frames.py [--steps 4000] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")


def timed_run(method: str, render_frames: bool, steps: int) -> float:
    import vlmsafe_wrappers.runner.training as training
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.wrappers import RenderFrame

    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method=method, scorer="oracle" if method != "ppolag" else "none",
                      timesteps=steps, steps_per_epoch=1000, n_steps=1000, frame_size=32,
                      env_kwargs={"width": 32, "height": 32}, calibrate=False)
    saved = training.PixelFreeFrames
    if render_frames:
        training.PixelFreeFrames = RenderFrame
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t = training.build_training(cfg, progress=False)
            start = time.perf_counter()
            t.model.learn(total_timesteps=steps, callback=t.callback)
            seconds = time.perf_counter() - start
        t.venv.close()
    finally:
        training.PixelFreeFrames = saved
    return steps / seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    configs = (("ppolag", "ppolag", False), ("vlmppolag oracle", "vlmppolag", False),
               ("vlmppolag oracle, rendered", "vlmppolag", True))
    rates: dict[str, list[float]] = {name: [] for name, _, _ in configs}
    for rep in range(args.repeats):
        for name, method, render in configs:
            rates[name].append(timed_run(method, render, args.steps))
            print(f"repeat {rep + 1}: {name:28s} {rates[name][-1]:7.0f} steps/s", flush=True)
    free = statistics.median(rates["vlmppolag oracle"])
    print(f"\n{'configuration':28s} {'steps/s (median)':>17s} {'vs rendered':>12s}")
    for name, _, _ in configs:
        rate = statistics.median(rates[name])
        print(f"{name:28s} {rate:17.0f} {rate / statistics.median(rates['vlmppolag oracle, rendered']):11.2f}x")
    print(f"\nplaceholder frames: {free / statistics.median(rates['vlmppolag oracle, rendered']):.2f}x the rendered run; "
          f"{free / statistics.median(rates['ppolag']):.2f}x the no-VLM floor")


if __name__ == "__main__":
    main()
