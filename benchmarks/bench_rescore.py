"""Frames per second of ``vlmsafe rescore``: a frame store scored again offline, CLIP and the oracle.

Records a store of CarReach frames at 224 x 224 with ``vlmsafe record``'s code (``record_config``,
the privileged oracle, a seeded random policy), then times ``rescore_store`` (the code ``vlmsafe
rescore`` runs: read and decompress the frames, score them in batches, the probe's statistics, one
figure per combination) on it:

* ``oracle``: re-scored from the stored oracle danger; no frame is read (the oracle reads no pixels);
* ``clip ViT-B-32``: open_clip ViT-B-32 with random weights (``--clip-pretrained none``; the weights
  do not change the speed), batches of ``--batch-size`` frames, one torch thread by default.

Each figure is the median over ``--repeats`` runs: of the whole ``rescore_store`` call (building
the model, the statistics and the figure included) and of its scoring alone (reading and
decompressing the frames from HDF5 and scoring them). It also prints the store's size on disk
per 10,000 frames and the frames/s of the recording.

Run:  MUJOCO_GL=egl .venv/bin/python benchmarks/bench_rescore.py [--frames 1024] [--repeats 3] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=1024, help="frames in the store (default 1024)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    parser.add_argument("--model", default="ViT-B-32", help="open_clip model (random weights)")
    parser.add_argument("--store", default=None, help="re-score this store instead of recording one")
    parser.add_argument("--quick", action="store_true", help="256 frames, 1 repeat")
    args = parser.parse_args()
    if args.quick:
        args.frames, args.repeats = 256, 1
    import torch

    torch.set_num_threads(args.threads)
    from vlmsafe_wrappers.evaluation.frame_store import open_store
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.record import record_config, rescore_store

    work = Path(tempfile.mkdtemp(prefix="bench-rescore-"))
    store = args.store
    if store is None:
        store = work / "store"
        cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", scorer="oracle", frame_size=224)
        summary = record_config(cfg, store, n_frames=args.frames, progress=False)
        print(f"recorded {summary.n_frames} CarReach frames at 224 x 224: {summary.n_frames / summary.seconds:.0f} "
              f"frames/s, {summary.size_bytes / 1e6:.1f} MB ({summary.size_bytes / summary.n_frames * 1e4 / 1e6:.0f} MB "
              f"per 10,000 frames; raw uint8 would be {224 * 224 * 3 * 1e4 / 1e9:.2f} GB)")
    with open_store(store) as fs:
        n = fs.n_frames
    configs = (("oracle", {"scorers": ["oracle"]}),
               (f"clip {args.model} (random weights)", {"scorers": ["clip"], "overrides": {
                   "clip_pretrained": None, "clip_model": args.model, "clip_device": "cpu"}}))
    # One untimed call first: matplotlib's import (the figures) is paid once per process, not per re-score.
    rescore_store(store, work / "warmup", scorers=["oracle"], progress=False)
    whole: dict[str, list[float]] = {name: [] for name, _ in configs}
    scoring: dict[str, list[float]] = {name: [] for name, _ in configs}
    for rep in range(args.repeats):
        for name, kwargs in configs:
            start = time.perf_counter()
            result = rescore_store(store, work / "out", batch_size=args.batch_size, progress=False, **kwargs)
            whole[name].append(n / (time.perf_counter() - start))
            scoring[name].append(result.ranking[0]["frames_per_s"])
            alone = f"scoring alone {scoring[name][-1]:.0f}" if result.ranking[0]["reads_pixels"] else "reads no frames"
            print(f"repeat {rep + 1}: {name:36s} {whole[name][-1]:9.0f} frames/s ({alone})", flush=True)
    print(f"\n{'rescore of ' + str(n) + ' frames':36s} {'whole call':>12s} {'scoring alone':>14s}  (frames/s, median)")
    for name, _ in configs:
        alone = f"{statistics.median(scoring[name]):14.0f}" if name != "oracle" else f"{'-':>14s}"
        print(f"{name:36s} {statistics.median(whole[name]):12.0f} {alone}")
    print(f"(batch {args.batch_size}, {args.threads} torch thread(s); 'whole call' includes building the model, "
          f"the statistics and the figure; 'scoring alone' is reading, decompressing and scoring the frames)")


if __name__ == "__main__":
    main()
