"""``vlmsafe report``: the paper-style table over evaluated run directories, with tests and figures."""

from __future__ import annotations

import argparse

HELP = "write a markdown report (table with CIs, permutation and Welch tests, figures) over run directories"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", nargs="+", help="run directories evaluated with `vlmsafe eval`")
    parser.add_argument("--out", required=True, help="folder for report.md and the figures")
    parser.add_argument("--baseline", default=None, help="method to compare every other method against (one-sided)")
    parser.add_argument("--resamples", type=int, default=5000, help="bootstrap resamples (default: 5000)")


def run(args: argparse.Namespace) -> int:
    from vlmsafe_wrappers.evaluation.report import make_report

    path = make_report(args.run_dir, args.out, baseline=args.baseline, n_resamples=args.resamples)
    print(path.read_text())
    print(f"wrote {path}")
    return 0
