"""Copy the logs of a sweep's finished trials (no models, no checkpoints) to a folder kept in git.

docs/results.md's tables and figures come from `vlmsafe report` over these logs, so anyone can
rebuild them, or compare a later run against them, without the sweep's 1 MB of checkpoints per
trial:

    python examples/studies/copy_logs.py studies/paper-comparison docs/results/paper-comparison
    vlmsafe report docs/results/paper-comparison/* --baseline ppolag --out /tmp/report

A trial counts as finished when its sweep-trial.json exists (written after training and the
held-out evaluation). Files copied: what the report reads (config.json, progress.csv,
episodes.csv, eval/records.json) and what says how the run went (seeds.json, lagrange.json,
gate.json, sweep-trial.json, eval/summary.json).
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

FILES = ("config.json", "progress.csv", "episodes.csv", "seeds.json", "lagrange.json", "gate.json", "sweep-trial.json",
         "eval/records.json", "eval/summary.json")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path, help="the sweep's --out folder")
    parser.add_argument("dest", type=Path, help="where the trials' logs go (one folder per trial)")
    args = parser.parse_args()
    if not (args.sweep / "sweep.json").is_file():
        parser.error(f"{args.sweep} is not a sweep folder (it has no sweep.json)")
    copied = 0
    for trial in sorted(p for p in args.sweep.iterdir() if (p / "sweep-trial.json").is_file()):
        for name in FILES:
            if (trial / name).is_file():
                (args.dest / trial.name / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(trial / name, args.dest / trial.name / name)
        copied += 1
    print(f"copied the logs of {copied} finished trials to {args.dest}")


if __name__ == "__main__":
    main()
