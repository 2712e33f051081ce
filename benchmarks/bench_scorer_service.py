"""One scorer per node (``scorer_service: node``) against one scorer per trial: memory, frames/s, batch size.

Four simulated trials of four envs each, side by side in one run:

* own: each trial process builds its own ``CLIPScorer`` (ViT-B/32, random weights, built as a run
  builds it: ``build_described_scorer``) and scores its 4 frames per step itself (torch set to one
  thread per trial, as ``vlmsafe sweep`` sets each trial);
* service: one scorer service (``vlmsafe_wrappers.scoring.service``; torch's own threads) and four
  trial processes that send it their 4 frames per step (``ServiceScorer``).

A *simulated* trial is a process that imports torch (as a training process does) and sends a
4-frame batch of 224 x 224 frames in a loop, one request at a time, as ``VecVLMScore`` does with
4 envs; no env is stepped and no policy trained, so the figures isolate the scorer. Measured while
every trial scores: resident memory summed over all the processes (the trials, and the service):
RSS, and PSS / USS (shared pages counted once), from psutil; frames scored per second by all the
trials together; the service's mean batch size (frames per ``scorer.score`` call; own: 4).

Run:  .venv/bin/python benchmarks/bench_scorer_service.py [--quick] [--trials 4] [--envs 4] [--device cpu]
(``benchmarks/gpu_check.py`` runs it with ``--device cuda``, where it also sums the GPU memory of
the processes, from ``nvidia-smi``.)
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from typing import Any

import numpy as np

MiB = 2**20


def description(device: str) -> dict[str, Any]:
    """The scorer description of a CLIP run on CarReach with random weights (what ``scorer_description`` gives)."""
    return {"factory": "vlmsafe_wrappers.runner.scorer_service:build_described_scorer",
            "kwargs": {"kind": "clip", "model": "ViT-B-32", "pretrained": None, "prompts": "driving",
                       "mode": "decoupled", "device": device}}


def _trial(mode: str, device: str, envs: int, seconds: float, ready: Any, start: Any, results: Any, index: int) -> None:
    """One simulated trial: build (own) or connect to (service) a scorer, then score envs frames per step."""
    warnings.filterwarnings("ignore")
    import torch

    torch.set_num_threads(1)  # as vlmsafe sweep's trials
    if mode == "own":
        from vlmsafe_wrappers.scoring.service import build_scorer

        scorer = build_scorer(description(device))
    else:
        from vlmsafe_wrappers.scoring.service import connect_scorer

        scorer = connect_scorer(description(device), client=f"bench trial {index}", start=False)
    frames = np.random.default_rng(index).integers(0, 256, (envs, 224, 224, 3), dtype=np.uint8)
    scorer.score(frames)  # warm
    ready.put(index)
    start.wait()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        scorer.score(frames)
        n += len(frames)
    results.put((index, n, time.perf_counter() - t0))
    start.wait()  # stay alive until the parent has read everyone's memory


def _memory(pids: list[int]) -> dict[str, float]:
    import psutil

    out = {"rss": 0.0, "pss": 0.0, "uss": 0.0}
    for pid in pids:
        info = psutil.Process(pid).memory_full_info()
        for key in out:
            out[key] += getattr(info, key, float("nan")) / MiB
    return out


def _gpu_memory(pids: list[int]) -> float | None:
    """MiB of GPU memory the processes hold, from nvidia-smi (None without it)."""
    if shutil.which("nvidia-smi") is None:
        return None
    text = subprocess.run(["nvidia-smi", "--query-compute-apps=pid,used_memory", "--format=csv,noheader,nounits"],
                          capture_output=True, text=True, timeout=30).stdout
    used = {int(p): float(m) for p, m in (line.split(",") for line in text.strip().splitlines() if "," in line)}
    return sum(used.get(pid, 0.0) for pid in pids)


def run_mode(mode: str, trials: int, envs: int, seconds: float, device: str) -> dict[str, float]:
    """Run ``trials`` simulated trials in ``mode`` ("own" or "service"); return the measurements."""
    ctx = mp.get_context("spawn")
    ready, results, start = ctx.Queue(), ctx.Queue(), ctx.Barrier(trials + 1)
    service = None
    if mode == "service":
        from vlmsafe_wrappers.scoring.service import connect_scorer

        service = connect_scorer(description(device), client="bench parent", idle_grace_s=1.0)
    procs = [ctx.Process(target=_trial, args=(mode, device, envs, seconds, ready, start, results, i))
             for i in range(trials)]
    for p in procs:
        p.start()
    for _ in procs:
        ready.get(timeout=600)
    before = service.stats() if service is not None else None
    if service is not None:
        pid = service.pid
        service.close()  # only the trials are clients while they score: a batch need not wait for this one
    start.wait()
    time.sleep(min(2.0, seconds / 3))  # every trial is scoring now
    pids = [p.pid for p in procs] + ([pid] if service is not None else [])
    memory = _memory(pids)
    gpu = _gpu_memory(pids) if device.startswith("cuda") else None
    counts = [results.get(timeout=seconds + 600) for _ in procs]
    if service is not None:
        service = connect_scorer(description(device), client="bench parent", start=False)
        after = service.stats()
        service.close()
    start.wait()
    for p in procs:
        p.join(timeout=60)
    frames = sum(n for _, n, _ in counts)
    wall = max(t for _, _, t in counts)
    batch = float(envs) if before is None else (after["frames"] - before["frames"]) / max(1, after["batches"] - before["batches"])
    return {**memory, "gpu": gpu if gpu is not None else float("nan"), "fps": frames / wall, "batch": batch}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="8 s per side instead of 30")
    parser.add_argument("--trials", type=int, default=4, help="simulated trials (default 4)")
    parser.add_argument("--envs", type=int, default=4, help="envs per trial: frames per request (default 4)")
    parser.add_argument("--device", default="cpu", help="the model's device: cpu (default) or cuda")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    seconds = 8.0 if args.quick else 30.0
    folder = tempfile.mkdtemp(prefix="vss-bench-", dir="/tmp")
    os.environ["VLMSAFE_SCORER_SERVICE_DIR"] = folder  # a private service, not one a run on this node uses
    try:
        print(f"bench_scorer_service: {args.trials} trials x {args.envs} envs, CLIP ViT-B/32 (random weights) on "
              f"{args.device}, {os.cpu_count()} cores, {seconds:g} s per side")
        own = run_mode("own", args.trials, args.envs, seconds, args.device)
        node = run_mode("service", args.trials, args.envs, seconds, args.device)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    rows = [("RSS, all processes (MiB)", "rss", "{:.0f}"), ("PSS, all processes (MiB)", "pss", "{:.0f}"),
            ("USS, all processes (MiB)", "uss", "{:.0f}"), ("frames/s, all trials", "fps", "{:.1f}"),
            ("mean batch (frames per score call)", "batch", "{:.1f}")]
    if args.device.startswith("cuda"):
        rows.insert(3, ("GPU memory, all processes (MiB)", "gpu", "{:.0f}"))
    print(f"{'':36} {'own scorer':>11} {'service':>11} {'service/own':>12}")
    for label, key, fmt in rows:
        ratio = node[key] / own[key] if own[key] else float("nan")
        print(f"{label:36} {fmt.format(own[key]):>11} {fmt.format(node[key]):>11} {ratio:>12.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
