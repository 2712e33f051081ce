"""``vlmsafe report``: the paper-style table over evaluated run directories, with tests and figures."""

from __future__ import annotations

import argparse

HELP = ("write the paper's tables over run directories, one section per (env, cost limit, training configuration): "
        "training-time mean +- std, held-out CIs, rate differences in pp, tests, figures")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", nargs="+", help="run directories evaluated with `vlmsafe eval`")
    parser.add_argument("--out", required=True, help="folder for report.md and the figures")
    parser.add_argument("--baseline", default=None,
                        help="method (or variant label) to compare every other one against: one-sided tests and "
                             "catastrophe/violation-rate differences in percentage points")
    parser.add_argument("--resamples", type=int, default=2000,
                        help="bootstrap resamples of every CI (default: 2000, as the paper's tables; its text says 5000)")
    parser.add_argument("--last-epochs", type=int, default=10,
                        help="epochs at the end of training that the training-time table averages (default: 10)")
    parser.add_argument("--split-by", action="append", default=[], metavar="scorer_kwargs.NAME",
                        help="also group the runs by this scorer setting (repeatable): runs on signals of different "
                             "quality are never compared, and --baseline is chosen in each group (the gate study: "
                             "--baseline vlmppolag --split-by scorer_kwargs.auc)")


def run(args: argparse.Namespace) -> int:
    from vlmsafe_wrappers.runner.inputs import check_output_dir, check_run_dirs
    from vlmsafe_wrappers.validation import check_positive_int

    check_positive_int(args.resamples, "resamples (--resamples)")
    check_positive_int(args.last_epochs, "last_epochs (--last-epochs)")
    check_output_dir(args.out, "--out")
    check_run_dirs(args.run_dir, require_train_config=False)  # the report reads what a config holds
    from vlmsafe_wrappers.runner.report import check_split_by, make_report

    try:
        split_by = check_split_by(args.split_by)
    except ValueError as err:
        raise ValueError(f"--split-by: {err}") from None
    path = make_report(args.run_dir, args.out, baseline=args.baseline, n_resamples=args.resamples,
                       last_epochs=args.last_epochs, split_by=split_by)
    print(path.read_text())
    print(f"wrote {path}")
    return 0
