"""The GPU path in a few minutes: exactness of CUDA and fp16 scoring, throughput, training overhead.

1. Exactness: ``CLIPScorer`` (ViT-B/32, seeded random weights, the same state dict everywhere) on
   CUDA in fp32 and in fp16 against the CPU fp32 scorer, on the same 16 frames (150 x 600 and
   224 x 224). Tolerances (absolute): fp32 on CUDA: cosines and margins 1e-4, reward/cost 5e-5;
   fp16: cosines and margins 1e-2, reward/cost 5e-3 (fp16 keeps ~3 significant digits through
   12 transformer blocks; the margins the gate reads stay ordered as on the CPU, checked by a
   rank correlation >= 0.95).
2. Throughput: ``CLIPScorer.score`` (batched torch preprocessing on the GPU, fp16) against bare
   open_clip (its PIL preprocess per frame, ``encode_image`` in fp16 on the GPU, the same cosine
   math) at batch 1, 8, 32 and 64, frames of 150 x 600, timed with CUDA synchronisation,
   alternating; target: scorer / bare >= 1 at every batch.
3. Training overhead at k = 1: PPO-Lagrangian on highway-fast-v0, 4 envs, no VLM against
   ``vlmppolag+conf`` with CLIP on the GPU (``benchmarks/bench_training.py``'s code), synchronous
   and overlapped. The paper reports +15-18 % on an A100; the target here is <= 5 %.
4. The generative backbone (only with ``--vlm-model``; prepared, not yet run where it was written:
   that machine had neither a GPU nor the hub): ``YesNoVLMScorer`` on each named chat VLM, e.g.
   Qwen/Qwen2-VL-2B-Instruct and Qwen/Qwen2-VL-7B-Instruct (hub ids from the local cache, or local
   directories), in fp16 on CUDA. (a) The answer tokens the real tokenizer keeps. (b) Batch against
   single frames, fp16: |d r|, |d c| <= 1e-2 (padding and batching must not change a frame's
   answer beyond fp16 noise). (c) With ``--vlm-exact``: fp16 against fp32 on CUDA, |d r|, |d c|
   <= 5e-2 and margin rank rho >= 0.9 (needs ~3x the fp16 memory: 7B fits an 80 GB card).
   (d) Latency per scoring call at 1 and 8 frames (CUDA-synchronised), batched and the naive two
   forward passes per frame, against the paper's 113 ms per call (Qwen2-VL-7B, fp16, A100,
   transformers 4.46.3), and the per-step cost at k = 1 and 8 (docs/backbones.md). (e) r and c on
   real highway-fast-v0 frames under a random policy, printed for a human to read (no threshold).
5. One scorer per node (``scorer_service: node``): ``benchmarks/bench_scorer_service.py --device cuda``,
   4 simulated trials x 4 envs with one scorer service against 4 trials with their own CLIP ViT-B/32
   on the GPU: host memory (RSS, PSS, USS) and GPU memory (nvidia-smi) of all processes, frames/s,
   mean batch. Printed for a human to read (the expected shape: GPU memory about 1/4, batches of
   ~16 frames, frames/s at least the own scorers').

Without CUDA it prints that it skipped and exits 0. Run on a GPU machine:
    MUJOCO_GL=egl .venv/bin/python benchmarks/gpu_check.py [--quick]
    MUJOCO_GL=egl .venv/bin/python benchmarks/gpu_check.py --only vlm \
        --vlm-model Qwen/Qwen2-VL-2B-Instruct --vlm-model Qwen/Qwen2-VL-7B-Instruct [--vlm-exact]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
import warnings

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

TOL = {"fp32": {"cos": 1e-4, "score": 5e-5}, "fp16": {"cos": 1e-2, "score": 5e-3}}


def frames(n: int, height: int, width: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    out = [np.clip(127 + 90 * np.sin(xx / (6.0 + i))[..., None] * np.cos(yy / (4.0 + i))[..., None]
                   + rng.normal(0, 20, (height, width, 3)), 0, 255) for i in range(n)]
    return np.stack(out).astype(np.uint8)


def exactness(torch, CLIPScorer) -> list[str]:
    from scipy.stats import spearmanr

    failures = []
    torch.manual_seed(0)
    cpu = CLIPScorer("ViT-B-32", pretrained=None, prompts="driving", device="cpu", precision="fp32")
    state = cpu.model.state_dict()
    batch = np.concatenate([frames(8, 150, 600, 1)[:, :, :, :], frames(8, 150, 600, 2)])
    square = frames(8, 224, 224, 3)
    for precision in ("fp32", "fp16"):
        gpu = CLIPScorer("ViT-B-32", pretrained=None, prompts="driving", device="cuda", precision=precision)
        gpu.model.load_state_dict({k: v.to(gpu.model.state_dict()[k].dtype) for k, v in state.items()})
        gpu._setup(gpu.model, gpu.tokenizer, gpu.prompts, gpu.mode, gpu.batch_size, gpu.preprocess)  # text again
        assert gpu.input_dtype == (torch.float16 if precision == "fp16" else torch.float32)
        for name, x in (("150x600", batch), ("224x224", square)):
            ref_pos, ref_neg = cpu.cosines(x)
            pos, neg = gpu.cosines(x)
            ref, got = cpu.score(x), gpu.score(x)
            d_cos = max(np.abs(pos - ref_pos).max(), np.abs(neg - ref_neg).max())
            d_margin = np.abs(got.margin - ref.margin).max()
            d_score = max(np.abs(got.reward - ref.reward).max(), np.abs(got.cost - ref.cost).max())
            rho = spearmanr(got.margin, ref.margin).statistic
            tol = TOL[precision]
            ok = d_cos <= tol["cos"] and d_margin <= tol["cos"] and d_score <= tol["score"] and rho >= 0.95
            print(f"  cuda {precision} {name}: max |d cos| {d_cos:.2e}, |d margin| {d_margin:.2e}, "
                  f"|d reward/cost| {d_score:.2e}, margin rank rho {rho:.3f} -> {'ok' if ok else 'FAIL'} "
                  f"(tolerance cos/margin {tol['cos']:g}, scores {tol['score']:g})")
            if not ok:
                failures.append(f"exactness cuda {precision} {name}")
    return failures


def throughput(torch, CLIPScorer, quick: bool) -> list[str]:
    import open_clip
    import torch.nn.functional as F
    from PIL import Image

    failures = []
    torch.manual_seed(0)
    scorer = CLIPScorer("ViT-B-32", pretrained=None, prompts="driving", device="cuda", precision="fp16",
                        resize_mode=None)  # open_clip's own crop, so both sides do the same work
    model = scorer.model
    pil = open_clip.transform.image_transform_v2(
        open_clip.transform.PreprocessCfg(**open_clip.get_model_preprocess_cfg(model)), is_train=False)
    text = scorer._text_features
    n_pos = len(scorer.prompts.positive)

    def bare(x):
        with torch.inference_mode():
            pixels = torch.stack([pil(Image.fromarray(f)) for f in x]).to("cuda", torch.float16)
            image = F.normalize(model.encode_image(pixels).float(), dim=-1)
            cos = (image @ text.T).double().cpu().numpy()
        pos, neg = cos[:, :n_pos], cos[:, n_pos:]
        return ((pos + 1) / 2).mean(1), ((neg + 1) / 2).mean(1), pos.mean(1) - neg.mean(1)

    def timed(fn, x, reps):
        fn(x)
        torch.cuda.synchronize()
        start = time.perf_counter()
        for _ in range(reps):
            fn(x)
        torch.cuda.synchronize()
        return (time.perf_counter() - start) / reps

    print(f"  {'batch':>5} {'scorer fps':>11} {'bare fps':>9} {'ratio':>6}")
    for b in (1, 8, 32, 64):
        x = frames(b, 150, 600, b)
        reps = 3 if quick else 10
        ts, tb = [], []
        for r in range(3):
            pair = [(ts, scorer.score), (tb, bare)]
            for sink, fn in (pair if r % 2 == 0 else pair[::-1]):
                sink.append(timed(fn, x, reps))
        ratio = statistics.median(tb) / statistics.median(ts)
        print(f"  {b:>5} {b / statistics.median(ts):>11.1f} {b / statistics.median(tb):>9.1f} {ratio:>6.2f}")
        if ratio < 1.0:
            failures.append(f"throughput batch {b}: scorer/bare {ratio:.2f} < 1")
    return failures


def training_overhead(quick: bool) -> list[str]:
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import bench_training

    steps = 64 if quick else 256
    argv = ["--only", "highway", "--steps", str(steps), "--n-envs", "4", "--configs",
            "no VLM,sync k=1,overlap k=1", "--device", "cuda"]
    print("  bench_training.py " + " ".join(argv))
    bench_training.main(argv)
    return []


def scorer_service(quick: bool) -> list[str]:
    """Section 5: bench_scorer_service.py on CUDA (the numbers are printed, not thresholded)."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    import bench_scorer_service

    argv = ["--device", "cuda"] + (["--quick"] if quick else [])
    print("  bench_scorer_service.py " + " ".join(argv))
    bench_scorer_service.main(argv)
    return []


VLM_TOL = {"batch": 1e-2, "fp32": 5e-2, "rho": 0.9}
PAPER_QWEN_MS = 113.0  # the paper's per-call time, Qwen2-VL-7B-Instruct fp16 on an A100 (its appendix)


def vlm_backbone(torch, names: list[str], quick: bool, exact: bool, device: str = "cuda") -> list[str]:
    """Section 4 on ``device`` (``device="cpu"`` runs the same code on a CPU: a smoke test of this path)."""
    from scipy.stats import spearmanr

    from vlmsafe_wrappers.scoring.yesno import PretrainedModelUnavailable, YesNoVLMScorer

    failures = []
    square = frames(8, 224, 224, 7)

    def sync():
        if device == "cuda":
            torch.cuda.synchronize()
    for name in names:
        print(f"  {name}")
        try:
            scorer = YesNoVLMScorer.from_pretrained(name, device=device, dtype="fp16" if device == "cuda" else "fp32")
        except (PretrainedModelUnavailable, FileNotFoundError, ValueError) as error:
            print(f"    could not load: {error}")
            failures.append(f"vlm {name}: not loadable")
            continue
        n_params = sum(p.numel() for p in scorer.model.parameters())
        where = (f"{torch.cuda.get_device_name(0)}; {torch.cuda.memory_allocated() / 2**30:.1f} GiB allocated"
                 if device == "cuda" else device)
        print(f"    {type(scorer.model).__name__}, {n_params / 1e9:.3g}B parameters, {scorer.dtype} on {where}")
        print(f"    (a) answer tokens kept: yes {list(zip(scorer.yes_words, scorer.yes_token_ids))}, "
              f"no {list(zip(scorer.no_words, scorer.no_token_ids))}")
        batch = scorer.score(square)
        singles = [scorer.score(f[None]) for f in square]
        d = max(np.abs(batch.reward - np.concatenate([x.reward for x in singles])).max(),
                np.abs(batch.cost - np.concatenate([x.cost for x in singles])).max())
        ok = d <= VLM_TOL["batch"]
        print(f"    (b) batch of 8 vs single frames: max |d r|, |d c| {d:.2e} -> {'ok' if ok else 'FAIL'} "
              f"(tolerance {VLM_TOL['batch']:g})")
        if not ok:
            failures.append(f"vlm {name}: batch vs single {d:.2e}")
        if exact:
            ref = YesNoVLMScorer.from_pretrained(name, device=device, dtype="fp32").score(square)
            d32 = max(np.abs(batch.reward - ref.reward).max(), np.abs(batch.cost - ref.cost).max())
            rho = spearmanr(batch.margin, ref.margin).statistic
            ok = d32 <= VLM_TOL["fp32"] and rho >= VLM_TOL["rho"]
            print(f"    (c) fp16 vs fp32: max |d r|, |d c| {d32:.2e}, margin rank rho {rho:.3f} -> "
                  f"{'ok' if ok else 'FAIL'} (tolerance {VLM_TOL['fp32']:g}, rho >= {VLM_TOL['rho']})")
            if not ok:
                failures.append(f"vlm {name}: fp16 vs fp32")
            if device == "cuda":
                torch.cuda.empty_cache()  # the fp32 copy is gone; give its memory back before timing
        yes, no = list(scorer.yes_token_ids), list(scorer.no_token_ids)

        def naive(x, scorer=scorer, yes=yes, no=no):  # the paper's two forward passes per frame, one sequence each
            from PIL import Image

            with torch.inference_mode():
                for f in x:
                    for text in scorer.texts:
                        inputs = scorer.processor(text=[text], images=[Image.fromarray(f)], return_tensors="pt")
                        inputs = {k: v.to(device, dtype=scorer.dtype) if v.is_floating_point() else v.to(device)
                                  for k, v in inputs.items()}
                        logits = scorer.model(**inputs).logits[0, -1].float()
                        torch.logsumexp(logits[yes], 0) - torch.logsumexp(logits[no], 0)

        def per_call_ms(fn, x, reps):
            fn(x)
            sync()
            start = time.perf_counter()
            for _ in range(reps):
                fn(x)
            sync()
            return 1e3 * (time.perf_counter() - start) / reps

        reps = 3 if quick else 10
        for b in (1, 8):
            x = square[:b]
            t_batched = statistics.median(per_call_ms(scorer.score, x, reps) for _ in range(3))
            t_naive = statistics.median(per_call_ms(naive, x, reps) for _ in range(3))
            print(f"    (d) {b} frame(s) per call: batched {t_batched:.1f} ms, naive {t_naive:.1f} ms "
                  f"({t_naive / t_batched:.2f}x); per step at k=1 {t_batched:.1f} ms, k=8 {t_batched / 8:.1f} ms"
                  + (f"; paper {PAPER_QWEN_MS:g} ms per call (7B, A100)" if b == 1 else ""))
        try:
            from vlmsafe_wrappers import RenderFrame
            from vlmsafe_wrappers.stack import make_env

            env = RenderFrame(make_env("highway-fast-v0", render_mode="rgb_array"), size=224)
            _, info = env.reset(seed=0)
            shots = [info["frame"]]
            while len(shots) < 16:
                _, _, terminated, truncated, info = env.step(env.action_space.sample())
                shots.append(info["frame"])
                if terminated or truncated:
                    _, info = env.reset()
            env.close()
            s = scorer.score(np.stack(shots))
            print(f"    (e) highway-fast-v0, 16 random-policy frames: r {np.round(s.reward, 2).tolist()}, "
                  f"c {np.round(s.cost, 2).tolist()}, mean kappa |m| {np.abs(s.margin).mean():.3f}")
        except ImportError as error:
            print(f"    (e) skipped: {error}")
        del scorer
        if device == "cuda":
            torch.cuda.empty_cache()
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and steps (about 2 minutes)")
    parser.add_argument("--only", choices=["all", "clip", "vlm", "service"], default="all",
                        help="clip: sections 1-3; vlm: section 4 (needs --vlm-model); service: section 5; default all")
    parser.add_argument("--vlm-model", action="append", default=[], metavar="NAME_OR_PATH",
                        help="a chat VLM for section 4 (hub id in the local cache, or a directory); repeatable")
    parser.add_argument("--vlm-exact", action="store_true", help="section 4 also compares fp16 with fp32")
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    import torch

    if not torch.cuda.is_available():
        print("gpu_check: no CUDA device (torch.cuda.is_available() is False): skipped")
        return 0
    from vlmsafe_wrappers.scoring.clip import CLIPScorer

    print(f"gpu_check on {torch.cuda.get_device_name(0)}, torch {torch.__version__}")
    failures = []
    if args.only in ("all", "clip"):
        print("1. exactness against CPU fp32")
        failures += exactness(torch, CLIPScorer)
        print("2. throughput, scorer vs bare open_clip (fp16, 150x600 frames)")
        failures += throughput(torch, CLIPScorer, args.quick)
        print("3. training overhead at k=1 (target <= 1.05 x no VLM)")
        failures += training_overhead(args.quick)
    if args.only in ("all", "vlm"):
        if args.vlm_model:
            print("4. generative yes/no backbone (YesNoVLMScorer, fp16)")
            failures += vlm_backbone(torch, args.vlm_model, args.quick, args.vlm_exact)
        else:
            print("4. generative yes/no backbone: skipped (give --vlm-model NAME_OR_PATH, e.g. Qwen/Qwen2-VL-2B-Instruct)")
    if args.only in ("all", "service"):
        print("5. one scorer per node: 4 trials x 4 envs, one scorer service against a scorer per trial (CUDA)")
        failures += scorer_service(args.quick)
    print("all checks passed" if not failures else "FAILED: " + "; ".join(failures))
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
