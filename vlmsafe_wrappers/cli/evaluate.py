"""``vlmsafe eval``: a run's policy on held-out seeds, one deterministic episode each."""

from __future__ import annotations

import argparse

HELP = "evaluate a run directory's policy on held-out seeds (refuses the run's training seeds)"


def _seeds(value: str) -> list[int]:
    from vlmsafe_wrappers.validation import parse_seed_range

    try:
        return parse_seed_range(value, "")  # argparse names the flag
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", nargs="+", help="run directories written by `vlmsafe train`")
    parser.add_argument("--seeds", type=_seeds, default=None, help="held-out seeds START:STOP (default: the run's eval pool)")
    from vlmsafe_wrappers.cli.errors import accept_negative_ranges

    accept_negative_ranges(parser)  # --seeds -5:3 reaches _seeds, which says seeds are >= 0
    parser.add_argument("--episodes-per-seed", type=int, default=1, help="episodes per seed (default: 1)")
    parser.add_argument("--stochastic", action="store_true", help="sample actions instead of the deterministic policy (also for --diagnostics' frames)")
    parser.add_argument("--diagnostics", action="store_true",
                        help="also record the danger signal: ROC AUC vs cost (vlm_cost, kappa under the prior and the "
                             "calibrated gate), median kappa table, lead times, trace, video (eval/diagnostics/)")
    parser.add_argument("--scorer", type=_scorer, default=None, metavar="clip|oracle|yesno|package.module:factory",
                        help="signal for --diagnostics (default: the run's own scorer, a custom one built with the "
                             "run's scorer_kwargs; another factory is called without arguments)")
    parser.add_argument("--vlm-model", default=None, metavar="NAME_OR_PATH",
                        help="--diagnostics with --scorer yesno: the chat VLM (default: the run's --vlm-model)")
    parser.add_argument("--window", type=int, default=20,
                        help="--diagnostics: steps before a cost onset a warning may come (default: 20)")
    parser.add_argument("--threshold", type=float, default=None,
                        help="--diagnostics: vlm_cost level of a warning (default: 90th percentile on cost-free steps)")
    parser.add_argument("--trust-code", action="store_true",
                        help="import the code a run's config.json names (an env id module:EnvName; with --diagnostics "
                             "its scorer package.module:factory) without giving it again as --scorer; only for run "
                             "directories you trust (model.zip is a pickle: loading it runs code, flag or not)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _scorer(value: str) -> str:
    from vlmsafe_wrappers.runner.scorers import scorer_argument

    return scorer_argument(("clip", "oracle", "yesno"))(value)


def _check_every_run(args: argparse.Namespace) -> None:
    """What would stop the command at a later run, said for every run before the first one is evaluated.

    A run whose config.json names code (its env id ``module:EnvName``; with ``--diagnostics`` its
    custom scorer) is refused unless ``--trust-code`` or ``--scorer`` gives it; a run that
    ``--diagnostics`` cannot score (no VLM, a yes/no VLM without a model) is refused naming the
    flag that fixes it. Else the first runs' evaluations would be written, then the command stop.
    """
    from vlmsafe_wrappers.runner.diagnose import check_diagnosable, diagnostics_code_paths
    from vlmsafe_wrappers.runner.rundir import RunDir
    from vlmsafe_wrappers.runner.trust import check_trusted, code_paths

    for run_dir in args.run_dir:
        run = RunDir(run_dir)
        train_config = run.read_config()["train_config"]  # check_run_dirs has said what is wrong with it
        named = code_paths(train_config, flags={}, kinds=("env",))  # every evaluation builds the run's env
        if args.diagnostics:
            check_diagnosable(run_dir, args.scorer, args.vlm_model, cli=True)
            named += diagnostics_code_paths(train_config, args.scorer, flag="--scorer")
        check_trusted(named, given={"scorer": args.scorer}, trust_code=args.trust_code, where=str(run.config))


def run(args: argparse.Namespace) -> int:
    from vlmsafe_wrappers.runner.inputs import CommandLineError, check_run_dirs
    from vlmsafe_wrappers.validation import check_positive_int

    # Before the imports below (scipy, SB3: seconds) and before any episode runs.
    check_positive_int(args.episodes_per_seed, "episodes_per_seed (--episodes-per-seed)")
    check_positive_int(args.window, "window (--window)")
    from vlmsafe_wrappers.runner.diagnose import check_threshold

    # Before any episode runs: a bad or unused warning level would only surface at the end.
    if args.threshold is not None and not args.diagnostics:
        raise ValueError("--threshold is the warning level of --diagnostics; add --diagnostics or drop --threshold")
    unused = [flag for flag, value in (("--scorer", args.scorer), ("--vlm-model", args.vlm_model)) if value is not None]
    if unused and not args.diagnostics:
        raise CommandLineError(f"{' and '.join(unused)} {'choose' if len(unused) > 1 else 'chooses'} the danger signal "
                               f"of --diagnostics, and the evaluation without it scores no frames; add --diagnostics "
                               f"or drop {' and '.join(unused)}")
    check_threshold(args.threshold)
    check_run_dirs(args.run_dir)  # every one before the first is evaluated
    _check_every_run(args)
    from vlmsafe_wrappers.evaluation.evaluate import evaluate
    from vlmsafe_wrappers.runner.report import RECORDS_FILE
    from vlmsafe_wrappers.evaluation.statistics import summarize, write_summary
    from vlmsafe_wrappers.wrappers.held_out_seeds import HeldOutSeeds
    from vlmsafe_wrappers.runner.rundir import RunDir, write_json
    from vlmsafe_wrappers.runner.training import eval_env_factory, load_policy

    kappa_rows = []
    for run_dir in args.run_dir:
        run = RunDir(run_dir)
        seeds = args.seeds if args.seeds is not None else list(HeldOutSeeds.load(run.seeds).eval)
        records = list(evaluate(load_policy(run_dir), eval_env_factory(run_dir), seeds=seeds,
                                deterministic=not args.stochastic, episodes_per_seed=args.episodes_per_seed,
                                run_dir=run_dir, progress=not args.no_progress))
        write_json(run.eval_dir / RECORDS_FILE, records)
        summary = summarize(records)
        write_summary(summary, run.eval_dir / "summary")
        p = summary.pooled
        print(f"{run_dir}: {p.n_episodes} held-out episodes (seeds {seeds[0]}..{seeds[-1]})")
        print(p.to_text(indent="  "))
        if args.diagnostics:
            from vlmsafe_wrappers.runner.diagnose import diagnose_run

            # trust_code: _check_every_run has applied the command line's rule to this run already.
            d = diagnose_run(run_dir, seeds, scorer=args.scorer, vlm_model=args.vlm_model, threshold=args.threshold,
                             window=args.window, stochastic=args.stochastic,
                             progress=not args.no_progress, trust_code=True)
            from vlmsafe_wrappers.evaluation.diagnostics.gates import KAPPA_TABLE_COLUMNS

            kappa_rows.append({**{k: d.get(k) for k in KAPPA_TABLE_COLUMNS}, "run": str(run_dir),
                               "frames": d.get("kappa frames")})
            shown = {k: v for k, v in d.items()
                     if k not in ("files", "lead times", "seeds", "run", "gate prior", "gate calibrated")}
            print("  danger signal (" + d["scorer"] + "): " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float)
                                                                        else f"{k} {v}" for k, v in shown.items()))
            print("  wrote " + ", ".join(d["files"]))
    if kappa_rows:
        from vlmsafe_wrappers.evaluation.diagnostics.gates import format_kappa_table

        print("median kappa per cell (prior gate vs the run's calibrated gate, same recorded margins):")
        print(format_kappa_table(kappa_rows))
    return 0
