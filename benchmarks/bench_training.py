"""Training overhead of the VLM stack: PPO with no VLM against the full stack, side by side in one run.

For each env (highway-env's ``highway-fast-v0`` and ``vlmsafe/CarReach-v0``) the same PPO-Lagrangian
training (``build_training``, the code ``vlmsafe train`` runs) is timed in five configurations:

* ``no VLM``: method ``ppolag``, no frames, no scorer;
* ``sync k=1`` / ``sync k=4``: method ``vlmppolag+conf`` with a ViT-B/32 CLIP scorer (random
  weights: the speed is the same, and nothing can be downloaded here), a frame every k-th step;
* ``overlap k=1`` / ``overlap k=4``: the same with ``overlap=True`` (the model scores step t while
  the envs compute step t+1).

Measured apart, in the same runs: the model's time (inside ``scorer.score``, preprocessing
included; under overlap it runs in a background thread, so it is reported but not subtracted) and
the renderer's (inside ``env.render()``, called by RenderFrame). For the synchronous runs the
toolkit's own share is what is left: total - no VLM - model - renderer, per env step. Each row is
printed as soon as it is measured; the configurations alternate in order over the repeats.

Run:  MUJOCO_GL=egl .venv/bin/python benchmarks/bench_training.py [--quick] [--n-envs 8] [--only highway]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

ENVS = {"highway": "highway-fast-v0", "carreach": "vlmsafe/CarReach-v0"}
CONFIGS = (("no VLM", None, False), ("sync k=1", 1, False), ("sync k=4", 4, False),
           ("overlap k=1", 1, True), ("overlap k=4", 4, True))


class TimedScorer:
    """Forwards to a scorer and adds up the seconds spent inside its ``score``."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.resizes_frames = getattr(inner, "resizes_frames", False)
        self.seconds = 0.0

    def score(self, frames):
        start = time.perf_counter()
        try:
            return self.inner.score(frames)
        finally:
            self.seconds += time.perf_counter() - start


class RenderTimer:
    """Adds up the seconds spent in ``env.render()`` under every RenderFrame of this process."""

    def __init__(self) -> None:
        from vlmsafe_wrappers.wrappers import render_frame

        self.seconds = 0.0
        original = render_frame.RenderFrame._render
        timer = self

        def timed_render(frame_wrapper):
            env = frame_wrapper.env
            real = env.render

            def render():
                start = time.perf_counter()
                try:
                    return real()
                finally:
                    timer.seconds += time.perf_counter() - start

            env.render = render
            try:
                return original(frame_wrapper)
            finally:
                del env.render

        render_frame.RenderFrame._render = timed_render


def run_config(env_id: str, k: int | None, overlap: bool, steps: int, n_envs: int, clip, render_timer) -> dict:
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import build_training

    method = "ppolag" if k is None else "vlmppolag+conf"
    cfg = TrainConfig(env=env_id, method=method, timesteps=steps, steps_per_epoch=steps, n_envs=n_envs,
                      frame_every=k or 1, overlap=overlap, clip_pretrained=None,
                      train_seeds=list(range(100)), algo_kwargs={"n_epochs": 2, "batch_size": 64})
    scorer = None if k is None else TimedScorer(clip)
    training = build_training(cfg, scorer=scorer, progress=False)
    render_timer.seconds = 0.0
    start = time.perf_counter()
    training.learn(progress_bar=False)
    wall = time.perf_counter() - start
    done = training.model.num_timesteps
    training.venv.close()
    return {"wall": wall / done * 1e3, "model": 0.0 if scorer is None else scorer.seconds / done * 1e3,
            "render": render_timer.seconds / done * 1e3}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="64 env steps per configuration, one repeat")
    parser.add_argument("--steps", type=int, default=None, help="env steps per configuration (default 256)")
    parser.add_argument("--repeats", type=int, default=None, help="rounds over the configurations (default 1)")
    parser.add_argument("--n-envs", type=int, default=4)
    parser.add_argument("--only", choices=sorted(ENVS), default=None)
    parser.add_argument("--configs", default=None, help="comma-separated subset, e.g. 'sync k=1,overlap k=1'")
    parser.add_argument("--device", default="cpu", help="torch device of the CLIP model (default cpu)")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    steps = args.steps or (64 if args.quick else 256)
    steps -= steps % args.n_envs
    repeats = args.repeats or 1
    configs = CONFIGS if args.configs is None else [c for c in CONFIGS if c[0] in args.configs.split(",")]

    import torch

    from vlmsafe_wrappers.scoring.clip import CLIPScorer

    torch.manual_seed(0)
    clip = CLIPScorer("ViT-B-32", pretrained=None, prompts="driving", device=args.device)
    with torch.inference_mode():  # warm-up: the first calls pay for allocation and kernel selection
        for n in (1, args.n_envs, 2 * args.n_envs):
            clip.score(np.zeros((n, 224, 224, 3), np.uint8))
    render_timer = RenderTimer()
    print(f"PPO-Lagrangian, {args.n_envs} envs (DummyVecEnv), {steps} env steps per configuration, ViT-B/32 "
          f"(random weights) on {args.device} ({torch.get_num_threads()} CPU threads); ms per env step, median of "
          f"{repeats}")
    for name in ([args.only] if args.only else list(ENVS)):
        env_id = ENVS[name]
        runs: dict[str, list[dict]] = {c[0]: [] for c in configs}
        for rep in range(repeats):
            ordered = configs if rep % 2 == 0 else configs[::-1]
            for label, k, overlap in ordered:
                runs[label].append(run_config(env_id, k, overlap, steps, args.n_envs, clip, render_timer))
        med = {label: {key: statistics.median(r[key] for r in rs) for key in rs[0]} for label, rs in runs.items()}
        base = med.get("no VLM", {}).get("wall")
        print(f"\n{env_id}")
        print(f"  {'configuration':14s} {'ms/step':>9s} {'x no VLM':>9s} {'model':>8s} {'render':>8s} "
              f"{'toolkit':>8s} {'toolkit share':>14s}")
        for label, _, overlap in configs:
            m = med[label]
            ratio = f"{m['wall'] / base:9.2f}" if base else f"{'':>9s}"
            toolkit = share = ""
            if base and label != "no VLM" and not overlap:
                rest = m["wall"] - base - m["model"] - m["render"]
                toolkit, share = f"{rest:8.2f}", f"{100 * rest / m['wall']:13.1f}%"
            print(f"  {label:14s} {m['wall']:9.2f} {ratio} {m['model']:8.2f} {m['render']:8.2f} {toolkit:>8s} "
                  f"{share:>14s}", flush=True)
        for k in (1, 4):
            s, o = med.get(f"sync k={k}"), med.get(f"overlap k={k}")
            if s and o:
                print(f"  overlap / sync at k={k}: {o['wall'] / s['wall']:.3f} (target <= 0.8 at k=1)")
    print("\ntoolkit = total - no VLM - model - renderer (synchronous rows; under overlap the model runs beside the "
          "envs, so its time is not additive)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
