"""Throughput of CLIPScorer.score against bare open_clip, measured side by side in one run.

"Bare" is what a user would write without this package: open_clip's own PIL preprocess applied to
each frame, ``encode_image`` on the stacked batch, then the same cosine math (normalize, dot with
the cached text features, the decoupled formulas). Preprocessing alone is timed too: the batched
torch path (BatchPreprocess) against open_clip's PIL transform, frame by frame.

Measurements of the two sides alternate (A B, then B A) within every repeat, so drift and the
noise of other processes land on both; the printed figures are medians over repeats, and each
ratio is the median of the per-repeat ratios.

Targets (2 CPU cores): the scorer keeps >= 0.95 of the bare throughput at every batch size, and
batched preprocessing is >= 3x faster per frame than PIL.

Usage:
    python benchmarks/bench_scoring.py            # ~2 minutes on 2 CPU cores
    python benchmarks/bench_scoring.py --quick    # ~30 s: batches 1 and 8, fewer repeats
    python benchmarks/bench_scoring.py --threads 1
    python benchmarks/bench_scoring.py --model ViT-B-32 --pretrained /path/to/weights.safetensors

Random weights are the default (weights do not change the speed, and none can be downloaded on
an offline machine).
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from typing import Callable

import numpy as np
import open_clip
import torch
import torch.nn.functional as F
from PIL import Image

from vlmsafe_wrappers.scoring import CLIPScorer
from vlmsafe_wrappers.scoring.prompts import get_prompts

FRAME_SIZES = ((224, 224), (150, 600))
PREPROCESS_TARGET = 3.0
THROUGHPUT_TARGET = 0.95


def make_frames(n: int, height: int, width: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, height, width, 3), dtype=np.uint8)


def timed(fn: Callable[[], object], min_seconds: float) -> float:
    """Seconds per call of ``fn``, calling it until ``min_seconds`` have passed (at least once)."""
    calls, start = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return elapsed / calls


def alternate(a: Callable[[], object], b: Callable[[], object], repeats: int, min_seconds: float):
    """Per-repeat seconds per call of a and b, their order swapped every repeat.

    Each measurement is short (about ``min_seconds``), so a and b of one repeat run under nearly
    the same load; on a shared machine the load changes within seconds.
    """
    times_a, times_b = [], []
    for rep in range(repeats):
        if rep % 2 == 0:
            times_a.append(timed(a, min_seconds))
            times_b.append(timed(b, min_seconds))
        else:
            times_b.append(timed(b, min_seconds))
            times_a.append(timed(a, min_seconds))
    return times_a, times_b


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="batches 1 and 8, 5 repeats (~30 s)")
    parser.add_argument("--model", default="ViT-B-32")
    parser.add_argument("--pretrained", default=None, help="tag or checkpoint path; default: random weights")
    parser.add_argument("--repeats", type=int, default=None, help="alternating repeats (default 9, quick 5)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = parser.parse_args()
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    batches = (1, 8) if args.quick else (1, 8, 32)
    repeats = args.repeats or (5 if args.quick else 9)
    min_seconds = 0.05

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the random-weights warning is expected here
        scorer = CLIPScorer(args.model, pretrained=args.pretrained, prompts="driving", device="cpu", batch_size=64)
    model, tokenizer = scorer.model, open_clip.get_tokenizer(args.model)
    pil_preprocess = open_clip.transform.image_transform_v2(
        open_clip.transform.PreprocessCfg(**open_clip.get_model_preprocess_cfg(model)), is_train=False
    )
    prompts = get_prompts("driving")
    with torch.inference_mode():
        text = F.normalize(model.encode_text(tokenizer(list(prompts.prompts))).float(), dim=-1)
    n_pos = len(prompts.positive)

    def bare_score(frames: np.ndarray):
        with torch.inference_mode():
            pixels = torch.stack([pil_preprocess(Image.fromarray(frame)) for frame in frames])
            image = F.normalize(model.encode_image(pixels).float(), dim=-1)
            cos = (image @ text.T).double().numpy()
        pos, neg = cos[:, :n_pos], cos[:, n_pos:]
        return ((pos + 1) / 2).mean(1), ((neg + 1) / 2).mean(1), pos.mean(1) - neg.mean(1)

    print(
        f"model {args.model}, pretrained={args.pretrained!r}, torch {torch.__version__} on "
        f"{torch.get_num_threads()} threads, open_clip {open_clip.__version__}; median of {repeats} "
        "alternating repeats"
    )
    failures = []
    for height, width in FRAME_SIZES:
        print(f"\nframes {height}x{width}")
        print(
            f"{'batch':>5} | {'scorer fps':>10} {'bare fps':>9} {'ratio':>6} | "
            f"{'torch pre ms/fr':>15} {'PIL pre ms/fr':>13} {'speedup':>7}"
        )
        for batch in batches:
            frames = make_frames(batch, height, width, seed=batch)
            scorer.score(frames), bare_score(frames)  # warm-up: allocator, kernels, caches
            t_scorer, t_bare = alternate(lambda: scorer.score(frames), lambda: bare_score(frames), repeats, min_seconds)
            t_torch, t_pil = alternate(
                lambda: scorer.preprocess(frames),
                lambda: torch.stack([pil_preprocess(Image.fromarray(frame)) for frame in frames]),
                repeats,
                min_seconds,
            )
            ratio = statistics.median(b / s for s, b in zip(t_scorer, t_bare))  # scorer fps / bare fps
            speedup = statistics.median(p / t for t, p in zip(t_torch, t_pil))
            fps_scorer = batch / statistics.median(t_scorer)
            fps_bare = batch / statistics.median(t_bare)
            ms_torch = 1e3 * statistics.median(t_torch) / batch
            ms_pil = 1e3 * statistics.median(t_pil) / batch
            print(
                f"{batch:>5} | {fps_scorer:>10.1f} {fps_bare:>9.1f} {ratio:>6.3f} | "
                f"{ms_torch:>15.3f} {ms_pil:>13.3f} {speedup:>6.2f}x"
            )
            if ratio < THROUGHPUT_TARGET:
                failures.append(f"{height}x{width} batch {batch}: throughput ratio {ratio:.3f} < {THROUGHPUT_TARGET}")
            if speedup < PREPROCESS_TARGET:
                failures.append(
                    f"{height}x{width} batch {batch}: preprocessing speedup {speedup:.2f} < {PREPROCESS_TARGET}"
                )
    print(
        f"\ntargets: scorer/bare throughput >= {THROUGHPUT_TARGET} and preprocessing speedup >= "
        f"{PREPROCESS_TARGET}x at every batch size"
    )
    print("all targets met" if not failures else "missed:\n  " + "\n  ".join(failures))


if __name__ == "__main__":
    main()
