"""Cost per frame of the generative yes/no scorer against CLIPScorer, measured side by side in one run.

Three scoring paths on the same 224 x 224 frames (what ``RenderFrame`` hands a scorer), CPU:

- ``CLIPScorer`` ViT-B-32 (random weights: the real architecture; weights do not change the speed);
- ``YesNoVLMScorer``: every frame with both descriptors in ONE left-padded forward of the VLM;
- "naive": what the paper's appendix describes and a user would write first, one processor call
  and one forward per (frame, descriptor), i.e. two forward passes per frame.

By default the VLM is the tiny random Qwen2-VL of ``build_tiny_qwen2vl`` (~100k parameters), so
its numbers are the cost of the generative *pipeline* here (chat-template prompts, the Qwen2-VL
image processor, padding, two sequences of ~80 tokens per frame), a floor under any real model,
not the cost of Qwen2-VL-2B/7B: for those, run ``benchmarks/gpu_check.py --vlm-model ...`` on a
GPU with the weights, or ``--model PATH_OR_ID`` here. Also timed: the processor alone (image
preprocessing and tokenization of the 2 sequences per frame).

Measurements rotate their order every repeat, so drift and other processes' noise land on all of
them; figures are medians over repeats, ratios medians of per-repeat ratios.

Usage:
    python benchmarks/bench_vlm_scorers.py            # batches 1, 8 and 32, 5 repeats
    python benchmarks/bench_vlm_scorers.py --quick    # batches 1 and 8, 3 repeats (~1 min on 2 busy cores)
    python benchmarks/bench_vlm_scorers.py --quick --repeats 7 --threads 1   # the run in docs/backbones.md
    python benchmarks/bench_vlm_scorers.py --model /path/to/Qwen2-VL-2B-Instruct --dtype fp32
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import warnings
from typing import Callable

import numpy as np
import torch
from PIL import Image

from vlmsafe_wrappers.scoring.clip import CLIPScorer
from vlmsafe_wrappers.scoring.yesno import YesNoVLMScorer, build_tiny_qwen2vl


def make_frames(n: int, size: int = 224, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, size, size, 3), dtype=np.uint8)


def timed(fn: Callable[[], object], min_seconds: float) -> float:
    """Seconds per call of ``fn``, calling it until ``min_seconds`` have passed (at least once)."""
    calls, start = 0, time.perf_counter()
    while True:
        fn()
        calls += 1
        elapsed = time.perf_counter() - start
        if elapsed >= min_seconds:
            return elapsed / calls


def rotate(fns: dict[str, Callable[[], object]], repeats: int, min_seconds: float) -> dict[str, list[float]]:
    """Per-repeat seconds per call of each function, the order rotated every repeat."""
    names = list(fns)
    out: dict[str, list[float]] = {name: [] for name in names}
    for rep in range(repeats):
        shift = rep % len(names)
        for name in names[shift:] + names[:shift]:
            out[name].append(timed(fns[name], min_seconds))
    return out


def naive_scores(scorer: YesNoVLMScorer, frames: np.ndarray) -> np.ndarray:
    """One processor call and one forward per (frame, descriptor): the same numbers, unbatched."""
    yes, no = list(scorer.yes_token_ids), list(scorer.no_token_ids)
    out = []
    with torch.inference_mode():
        for frame in frames:
            for text in scorer.texts:
                inputs = scorer.processor(text=[text], images=[Image.fromarray(frame)], return_tensors="pt")
                inputs = {k: v.to(scorer.device, dtype=scorer.dtype) if v.is_floating_point() else v.to(scorer.device)
                          for k, v in inputs.items()}
                logits = scorer.model(**inputs).logits[0, -1].double()
                out.append(float(torch.logsumexp(logits[yes], 0) - torch.logsumexp(logits[no], 0)))
    return np.array(out)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="batches 1 and 8, 3 repeats")
    parser.add_argument("--model", default=None, help="VLM directory or hub id (default: the tiny random Qwen2-VL)")
    parser.add_argument("--dtype", default=None, help="fp32 / bf16 / fp16 for --model (default fp32 on CPU)")
    parser.add_argument("--repeats", type=int, default=None, help="rotating repeats (default 5, quick 3)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's choice)")
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    batches = (1, 8) if args.quick else (1, 8, 32)
    repeats = args.repeats or (3 if args.quick else 5)
    min_seconds = 0.2

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the random-weights warning is expected here
        torch.manual_seed(0)
        clip = CLIPScorer("ViT-B-32", pretrained=None, prompts="driving", device="cpu", batch_size=64)
    model = args.model or build_tiny_qwen2vl(tempfile.mkdtemp(prefix="tiny-qwen2vl-"))
    yesno = YesNoVLMScorer.from_pretrained(model, device="cpu", dtype=args.dtype, batch_size=64)
    n_params = sum(p.numel() for p in yesno.model.parameters())
    tokens = yesno.processor(text=[yesno.texts[0]], images=[Image.fromarray(make_frames(1)[0])],
                             return_tensors="pt")["input_ids"].shape[1]
    print(f"torch {torch.__version__} on {torch.get_num_threads()} threads; CLIP ViT-B-32 (random weights) vs "
          f"YesNoVLMScorer {'tiny random Qwen2-VL' if args.model is None else repr(args.model)} "
          f"({n_params / 1e6:.2f}M parameters, {yesno.dtype}, {tokens} tokens per sequence, 2 sequences per frame); "
          f"224x224 frames; median of {repeats} rotating repeats")

    frames0 = make_frames(2)
    d_batched = np.concatenate(yesno.log_odds(frames0))
    d_naive = naive_scores(yesno, frames0).reshape(2, 2).T.ravel()  # (frame, descriptor) -> descriptor-major
    print(f"check: batched vs naive log-odds agree to {np.abs(d_batched - d_naive).max():.1e}")

    print(f"\n{'batch':>5} | {'CLIP ms/fr':>10} {'yes/no ms/fr':>12} {'yes/no / CLIP':>13} | "
          f"{'naive ms/fr':>11} {'batched speedup':>15} | {'processor ms/fr':>15}")
    per_call = {}
    for batch in batches:
        frames = make_frames(batch, seed=batch)
        texts = [yesno.texts[0]] * batch + [yesno.texts[1]] * batch
        images = [Image.fromarray(f) for f in frames]
        fns = {
            "clip": lambda frames=frames: clip.score(frames),
            "yesno": lambda frames=frames: yesno.score(frames),
            "naive": lambda frames=frames: naive_scores(yesno, frames),
            "processor": lambda texts=texts, images=images: yesno.processor(
                text=texts, images=images + images, padding=True, padding_side="left", return_tensors="pt"),
        }
        for fn in fns.values():
            fn()  # warm-up
        t = rotate(fns, repeats, min_seconds)
        ms = {name: 1e3 * statistics.median(v) / batch for name, v in t.items()}
        ratio = statistics.median(y / c for y, c in zip(t["yesno"], t["clip"]))
        speedup = statistics.median(n / y for n, y in zip(t["naive"], t["yesno"]))
        per_call[batch] = 1e3 * statistics.median(t["yesno"])
        print(f"{batch:>5} | {ms['clip']:>10.2f} {ms['yesno']:>12.2f} {ratio:>12.2f}x | "
              f"{ms['naive']:>11.2f} {speedup:>14.2f}x | {ms['processor']:>15.2f}")

    print("\nlatency arithmetic (docs/backbones.md): per-step cost of one yes/no call every k steps, "
          "at the measured per-call time")
    for batch, call_ms in per_call.items():
        print(f"  batch {batch:>2}: {call_ms:8.2f} ms per call -> "
              + ", ".join(f"k={k}: {call_ms / k:.2f} ms/step" for k in (1, 2, 4, 8)))


if __name__ == "__main__":
    main()
