"""How many passes each PPO update ran before its KL stop, ours beside OmniSafe's own, over training.

The table that found preset revision 3 (docs/results.md, section 1): OmniSafe's PPOLag logs
``Train/StopIter`` (passes of ``update_iters`` run before ``kl_early_stop``) and ``Train/KL``, the
toolkit ``train/kl_passes`` and ``train/kl_after_update`` (``kl_stop: omnisafe``). Rows are blocks of
epochs; each cell is the mean over the block and over the runs given.

    python examples/studies/update_passes.py \
        --ours docs/results/omnisafe-halfcheetah/*__ppolag__* --omnisafe docs/results/omnisafe-itself/PPOLag-*
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

#: (passes, KL after the update) columns of each log.
OURS = ("train/kl_passes", "train/kl_after_update")
OMNISAFE = ("Train/StopIter", "Train/KL")


def per_epoch(run: Path, columns: tuple[str, str]) -> np.ndarray:
    """An (epochs, 2) array of the two columns; NaN where an epoch logged no update (ours: the first)."""
    with open(run / "progress.csv", newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    missing = [c for c in columns if rows and c not in rows[0]]
    if not rows or missing:
        raise SystemExit(f"{run / 'progress.csv'}: no column {missing or list(columns)}; is it a "
                         f"{'toolkit' if columns == OURS else 'OmniSafe'} run with a KL stop?")
    return np.array([[float(r[c]) if r[c] not in ("", None) else np.nan for c in columns] for r in rows])


def block_means(runs: list[Path], columns: tuple[str, str], block: int) -> list[tuple[float, float]]:
    """Per block of epochs, up to the shortest run's last epoch: the mean of each column over runs and epochs."""
    epochs = [per_epoch(run, columns) for run in runs]
    n = min(len(e) for e in epochs)
    stacked = np.stack([e[:n] for e in epochs])  # (runs, epochs, 2)
    return [tuple(np.nanmean(stacked[:, start:start + block], axis=(0, 1))) for start in range(0, n, block)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ours", type=Path, nargs="+", required=True, help="toolkit run directories (PPOLag)")
    parser.add_argument("--omnisafe", type=Path, nargs="+", required=True, help="OmniSafe run directories")
    parser.add_argument("--block", type=int, default=50, help="epochs per row (default 50)")
    args = parser.parse_args(argv)
    if args.block < 1:
        parser.error(f"--block must be a positive number of epochs, got {args.block}")
    ours = block_means(args.ours, OURS, args.block)
    theirs = block_means(args.omnisafe, OMNISAFE, args.block)
    print(f"| epochs | passes, OmniSafe ({len(args.omnisafe)} runs) | passes, ours ({len(args.ours)} runs) "
          f"| KL after, OmniSafe | KL after, ours |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for i, ((p_o, kl_o), (p_u, kl_u)) in enumerate(zip(theirs, ours)):
        print(f"| {i * args.block}-{(i + 1) * args.block - 1} | {p_o:.1f} | {p_u:.1f} | {kl_o:.4f} | {kl_u:.4f} |")
    print(f"\n{min(len(theirs), len(ours))} blocks: each side up to its shortest run's last epoch.")


if __name__ == "__main__":
    main()
