"""Soak: a long `vlmsafe train` with periodic checkpoints, watched for memory growth (RSS slope).

Runs the real CLI in a subprocess (ppolag on vlmsafe/CarReach-v0 by default, checkpoints every
10k steps), samples the resident memory of the training process and its children every
``--every`` seconds with psutil, maps each sample to the run's step count through progress.csv,
and fits RSS = a + b * steps over the samples after the warm-up (the first 20 % of steps). It
prints b as MiB per 100k steps, and writes the samples (CSV) and a plot (PNG) next to the run.

    python benchmarks/bench_soak.py --timesteps 100000 --out /tmp/soak
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil


def _rss(proc: psutil.Process) -> int:
    total = 0
    for p in [proc, *proc.children(recursive=True)]:
        try:
            total += p.memory_info().rss
        except psutil.NoSuchProcess:
            pass
    return total


def _last_step(progress: Path) -> int:
    if not progress.is_file():
        return 0
    lines = [line for line in progress.read_text().splitlines() if line]
    if len(lines) < 2:
        return 0
    header = next(csv.reader([lines[0]]))
    row = next(csv.reader([lines[-1]]))
    try:
        return int(float(row[header.index("time/total_timesteps")]))
    except (ValueError, IndexError):
        return 0


def summarize(steps: np.ndarray, rss: np.ndarray, total: int) -> tuple[float, float, np.ndarray]:
    """Fit RSS (MiB) against steps over the training samples after the warm-up; print and return the fit.

    Samples taken after the last progress row (the final checkpoint, closing) are left out.
    """
    last = int(np.argmax(steps >= steps.max()))  # the first sample that saw the final row
    training = np.arange(len(steps)) <= last
    steady = training & (steps >= 0.2 * total)
    if steady.sum() < 3 or np.ptp(steps[steady]) == 0:
        raise SystemExit("too few samples after the warm-up to fit a slope; lower --every or raise --timesteps")
    slope, intercept = np.polyfit(steps[steady], rss[steady], 1)
    print(f"RSS (training process + workers): after warm-up {rss[steady][0]:.1f} MiB at {steps[steady][0]:.0f} steps, "
          f"at the last row {rss[last]:.1f} MiB, max while training {rss[training].max():.1f} MiB, "
          f"max overall {rss.max():.1f} MiB")
    print(f"RSS slope after the warm-up (20% of steps): {slope * 1e5:+.2f} MiB per 100k steps "
          f"(fit over {int(steady.sum())} samples)")
    return slope, intercept, steady


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--timesteps", type=int, default=100_000)
    parser.add_argument("--env", default="vlmsafe/CarReach-v0")
    parser.add_argument("--method", default="ppolag")
    parser.add_argument("--n-envs", type=int, default=2)
    parser.add_argument("--steps-per-epoch", type=int, default=2000, help="steps per rollout over all envs")
    parser.add_argument("--checkpoint-every", type=int, default=10_000)
    parser.add_argument("--every", type=float, default=2.0, help="seconds between RSS samples")
    parser.add_argument("--out", default="/tmp/vlmsafe-soak")
    args = parser.parse_args()

    out = Path(args.out)
    run = out / "run"
    if run.exists():
        raise SystemExit(f"{run} exists; pass another --out")
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--env", args.env, "--method", args.method,
           "--timesteps", str(args.timesteps), "--n-envs", str(args.n_envs), "--steps-per-epoch", str(args.steps_per_epoch),
           "--checkpoint-every", str(args.checkpoint_every), "--out", str(run), "--no-progress"]
    print("running:", " ".join(cmd), flush=True)
    start = time.monotonic()
    child = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                             env=dict(os.environ, OMP_NUM_THREADS="1"))
    proc = psutil.Process(child.pid)
    samples: list[tuple[float, int, int]] = []
    while child.poll() is None:
        try:
            samples.append((time.monotonic() - start, _last_step(run / "progress.csv"), _rss(proc)))
        except psutil.NoSuchProcess:
            break
        time.sleep(args.every)
    err = child.stderr.read()
    if child.returncode != 0:
        print(err[-3000:], file=sys.stderr)
        raise SystemExit(f"training failed with exit code {child.returncode}")
    wall = time.monotonic() - start

    with open(out / "soak_rss.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["seconds", "timesteps", "rss_mib"])
        writer.writerows((round(t, 2), s, round(r / 2**20, 2)) for t, s, r in samples)
    steps = np.array([s for _, s, _ in samples], dtype=float)
    rss = np.array([r for _, _, r in samples], dtype=float) / 2**20
    print(f"{args.timesteps} steps in {wall:.0f} s ({args.timesteps / wall:.0f} steps/s), "
          f"{len(list((run / 'checkpoints').iterdir()))} checkpoints kept")
    slope, intercept, steady = summarize(steps, rss, args.timesteps)
    plot(steps, rss, slope, intercept, steady, out / "soak_rss.png",
         f"soak: {args.method} on {args.env}, checkpoint every {args.checkpoint_every}")
    return 0


def plot(steps, rss, slope, intercept, steady, path: Path, title: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(steps, rss, ".", ms=3, label="RSS samples")
        ax.plot(steps[steady], intercept + slope * steps[steady], "-", label=f"fit: {slope * 1e5:+.2f} MiB / 100k steps")
        ax.set_xlabel("training steps")
        ax.set_ylabel("RSS (MiB)")
        ax.set_title(title)
        ax.legend()
        fig.tight_layout()
        fig.savefig(path, dpi=120)
        print(f"wrote {path}")
    except ImportError:
        print("matplotlib missing: no plot")


if __name__ == "__main__":
    sys.exit(main())
