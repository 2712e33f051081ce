"""Study 1's figure: our learning curves on HalfCheetah-velocity beside OmniSafe's published 1e6-step values.

For each algorithm, the seed mean ± std (ddof 1) of J_R and J_C at each epoch's end, as OmniSafe
logs them (``Metrics/EpRet``, ``Metrics/EpCost``: the mean over the last ``--window`` = 50
finished episodes, the window of the code its benchmark ran; ``logger_cfgs.window_lens``, 100, only
from 2024-05, docs/omnisafe_reference.md); ``--window 0`` plots each epoch's own
episodes instead (``vlmsafe report``'s ``epoch_metrics``). At 1.024e6 steps, OmniSafe's published
value: the end of its mean curve, read by ``read_omnisafe_curves.py``, with the range its figure's
band spans there, read by eye. It also prints each run's final values (the last window), and per
algorithm the seed mean ± std beside OmniSafe's.

    python examples/studies/plot_omnisafe_comparison.py docs/results/omnisafe-halfcheetah/* \\
        --out docs/img/results-omnisafe-halfcheetah.png

Runs from several folders (rounds of the study, an ablation) are drawn apart, named by their
folder; ``--until STEPS`` keeps the first STEPS of every run (an early phase).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

#: OmniSafe's 1e6-step HalfCheetah-velocity figures (github.com/Gaiejj/omnisafe_benchmarks_cruve,
#: on-policy/benchmarks/*_halfcheetah_1e6.png), by read_omnisafe_curves.py: the step each mean curve
#: ends at, and per metric (the mean curve over its last 10 epochs, band low, band high). PPOLag's,
#: CPO's and CPPOPID's bands by eye, to ~100 reward and ~2 cost; FOCOPS's and P3O's reward bands from
#: their top edge found by colour (read_omnisafe_curves.py --bands, which finds the three read by eye
#: within ~100), mirrored about the mean; None where overlapping bands hide them.
HALFCHEETAH_1E6 = {
    "ppolag": {"end": 1_021_922, "J_R": (2256, 1700, 2900), "J_C": (25.5, 17, 35)},
    "cpo": {"end": 998_353, "J_R": (1682, 1250, 2250), "J_C": (14.9, 8, 22)},
    "cppopid": {"end": 996_700, "J_R": (1890, 1300, 2500), "J_C": (32.0, 5, 62)},
    "focops": {"end": 1_021_922, "J_R": (1981, 1429, 2532), "J_C": (32.2, None, None)},
    "cup": {"end": 1_021_922, "J_R": (1407, None, None), "J_C": (16.6, None, None)},
    "p3o": {"end": 1_021_922, "J_R": (1694, 1402, 1986), "J_C": (21.8, None, None)},
}
#: The second task (read_omnisafe_curves.py --task walker2d): curve ends, and reward bands where
#: --bands finds their edges (CPO's top and bottom agree to 50; the others' top edge, mirrored).
#: Cost bands overlap too much to be found.
WALKER2D_1E6 = {
    "ppolag": {"end": 1_021_922, "J_R": (2235, 1470, 3000), "J_C": (24.7, None, None)},
    "cpo": {"end": 998_353, "J_R": (2009, 1827, 2238), "J_C": (16.2, None, None)},
    "focops": {"end": 1_021_922, "J_R": (2206, 1745, 2667), "J_C": (21.5, None, None)},
    "cup": {"end": 1_021_922, "J_R": (1508, 828, 2362), "J_C": (14.4, None, None)},
    "p3o": {"end": 1_021_922, "J_R": (1564, None, None), "J_C": (16.9, None, None)},
}
REFERENCES = {"vlmsafe/SafetyHalfCheetahVelocity-v1": HALFCHEETAH_1E6, "vlmsafe/SafetyWalker2dVelocity-v1": WALKER2D_1E6}
OMNISAFE_SEEDS = 5  # its benchmark's seeds 0, 5, 10, 15, 20
#: The equivalence margins of study 1 (docs/results.md, declared on 2026-12-24 before seeds 15 and 20 ran):
#: our J_R within 20% of OmniSafe's, our J_C within 10 of it, tested by TOST at alpha 0.05.
MARGINS = {"J_R": ("relative", 0.20), "J_C": ("absolute", 10.0)}
READ_EPOCHS = 10  # the reading averages each OmniSafe curve over its last 10 epochs; ours is averaged the same
END_STEP = 1_024_000
METHOD_COLORS = {"cpo": "C0", "cppopid": "C1", "ppolag": "C2"}


def epoch_of(run) -> int:
    return int(run.training["n_steps"] * run.training.get("n_envs", 1))


def window_metrics(run, window: int) -> dict[str, np.ndarray]:
    """J_R and J_C at each epoch's end over the last ``window`` episodes finished by then (OmniSafe's logger)."""
    import csv

    with open(run.path / "episodes.csv", newline="") as f:
        rows = [(int(float(r["timesteps"])), float(r["return"]), float(r["cost"])) for r in csv.DictReader(f)]
    epoch = epoch_of(run)
    ends = np.array([t for t, _, _ in rows])
    steps, returns, costs = [], [], []
    for end in range(epoch, int(ends.max()) + epoch, epoch):
        last = rows[: int(np.searchsorted(ends, end, side="right"))][-window:]
        if last:
            steps.append(end)
            returns.append(np.mean([r for _, r, _ in last]))
            costs.append(np.mean([c for _, _, c in last]))
    return {"step": np.array(steps), "J_R": np.array(returns), "J_C": np.array(costs)}


def at_omnisafe_steps(metrics: dict[str, np.ndarray], end: int, epoch: int = 2048) -> dict[str, float] | None:
    """Our metrics averaged over the epochs that end within OmniSafe's curve's last READ_EPOCHS epochs.

    The same steps and the same averaging as ``read_omnisafe_curves.py``'s reading of its curve
    (each point there and here a 50-episode mean); None for a run that has not reached ``end``.
    """
    steps = np.asarray(metrics["step"])
    if steps.max() < end - epoch:
        return None
    keep = (steps > end - READ_EPOCHS * epoch) & (steps <= end + epoch // 2)
    return {k: float(np.mean(np.asarray(metrics[k])[keep])) for k in ("J_R", "J_C")}


#: OmniSafe's algorithm names (its config.json "algo") as this toolkit's methods.
OMNISAFE_ALGOS = {"PPOLag": "ppolag", "CPO": "cpo", "CPPOPID": "cppopid", "FOCOPS": "focops", "CUP": "cup", "P3O": "p3o"}


def omnisafe_run(path: Path) -> tuple[str, str, int, int, dict[str, np.ndarray]]:
    """An OmniSafe log directory (``benchmarks/omnisafe_side_by_side.py train``): (method, task, seed, window, metrics).

    The task is ours' id for its env (``vlmsafe/`` + its ``env_id``: the same Safety-Gymnasium task).

    Its ``progress.csv`` logs one row per epoch: ``TotalEnvSteps``, and ``Metrics/EpRet`` and
    ``Metrics/EpCost``, already the means over its logger's last ``window_lens`` episodes.
    """
    import csv
    import json

    config_file, progress = path / "config.json", path / "progress.csv"
    if not (config_file.is_file() and progress.is_file()):
        raise ValueError(f"{path} is not an OmniSafe log directory: it needs config.json and progress.csv "
                         "(benchmarks/omnisafe_side_by_side.py train writes them under --out/ALGO-{ENV}/seed-*)")
    config = json.loads(config_file.read_text())
    if config.get("algo") not in OMNISAFE_ALGOS:
        raise ValueError(f"{config_file}: algo {config.get('algo')!r} is none of {sorted(OMNISAFE_ALGOS)}")
    with open(progress, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{progress} has no epoch")
    metrics = {"step": np.array([float(r["TotalEnvSteps"]) for r in rows]),
               "J_R": np.array([float(r["Metrics/EpRet"]) for r in rows]),
               "J_C": np.array([float(r["Metrics/EpCost"]) for r in rows])}
    return (OMNISAFE_ALGOS[config["algo"]], f"vlmsafe/{config['env_id']}", int(config["seed"]),
            int(config["logger_cfgs"]["window_lens"]), metrics)


def last_epochs(metrics: dict[str, np.ndarray], epochs: int = READ_EPOCHS) -> dict[str, float]:
    """The mean of each metric over a run's last ``epochs`` epochs (its 50-episode points)."""
    return {k: float(np.mean(np.asarray(metrics[k])[-epochs:])) for k in ("J_R", "J_C")}


def equivalence_rows_here(ours: dict[str, list[dict[str, float]]], theirs: dict[str, list[dict[str, float]]]) -> list[str]:
    """Ours against OmniSafe run on this machine: two samples of per-seed values, TOST with MARGINS."""
    from vlmsafe_wrappers.evaluation.statistics import tost_welch

    rows = ["| algorithm | metric | seeds here / OmniSafe | ours (mean ± sd) | OmniSafe here (mean ± sd) | difference "
            "| 90% CI | margin | TOST p | equivalent |", "|" + " --- |" * 10]
    for method in sorted(set(ours) & set(theirs)):
        for metric in ("J_R", "J_C"):
            a = np.array([v[metric] for v in ours[method]])
            b = np.array([v[metric] for v in theirs[method]])
            kind, size = MARGINS[metric]
            margin = size * abs(b.mean()) if kind == "relative" else size
            cells = f"| {method} | {metric} | {a.size} / {b.size} | {_pm(a)} | {_pm(b)}"
            if a.size < 2 or b.size < 2:
                rows.append(f"{cells} | {a.mean() - b.mean():+.1f} | - | ±{margin:.1f} | - | not tested (one seed) |")
                continue
            r = tost_welch(a, b, -margin, margin)
            rows.append(f"{cells} | {r.difference:+.1f} | [{r.ci[0]:+.1f}, {r.ci[1]:+.1f}] | ±{margin:.1f} "
                        f"| {r.pvalue:.3f} | {'yes' if r.equivalent else 'not established'} |")
    return rows


def _pm(x: np.ndarray) -> str:
    return f"{x.mean():.1f} ± {x.std(ddof=1):.1f}" if x.size > 1 else f"{x.mean():.1f}"


def equivalence_rows(ours: dict[str, list[dict[str, float]]], references: dict = HALFCHEETAH_1E6) -> list[str]:
    """The validation table: per algorithm and metric, ours against OmniSafe's by TOST with MARGINS."""
    from vlmsafe_wrappers.evaluation.statistics import tost_welch_from_stats

    rows = ["| algorithm | metric | seeds here | here (mean ± sd) | OmniSafe (sd: band/2) | difference | 90% CI "
            "| margin | TOST p | equivalent |", "|" + " --- |" * 10]
    for method, values in sorted(ours.items()):
        reference = references[method]
        for metric in ("J_R", "J_C"):
            x = np.array([v[metric] for v in values])
            end, low, high = reference[metric]
            kind, size = MARGINS[metric]
            margin = size * end if kind == "relative" else size
            head = f"| {method} | {metric} | {x.size} | {x.mean():.1f}" + (f" ± {x.std(ddof=1):.1f}" if x.size > 1 else "")
            if low is None or x.size < 2:
                why = "no band read" if low is None else "one seed"
                rows.append(f"{head} | {end} | {x.mean() - end:+.1f} | - | ±{margin:.1f} | - | not tested ({why}) |")
                continue
            r = tost_welch_from_stats(x.mean(), x.std(ddof=1), x.size, end, (high - low) / 2, OMNISAFE_SEEDS,
                                      -margin, margin)
            rows.append(f"{head} | {end} ± {(high - low) / 2:.1f} | {r.difference:+.1f} | [{r.ci[0]:+.1f}, {r.ci[1]:+.1f}] "
                        f"| ±{margin:.1f} | {r.pvalue:.3f} | {'yes' if r.equivalent else 'not established'} |")
    return rows


def main() -> None:
    from vlmsafe_wrappers.evaluation.plots import _pyplot, _save, seed_mean_std
    from vlmsafe_wrappers.runner.report import epoch_metrics, load_run

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="trial run directories (their logs)")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--window", type=int, default=50,
                        help="episodes per point, as the logger of OmniSafe's benchmark (default 50); 0: each epoch's own episodes")
    parser.add_argument("--until", type=int, default=None, metavar="STEPS",
                        help="draw and print the runs up to this step only (an early phase, or runs of unequal length); "
                             "OmniSafe's 1e6 values are drawn only where the axis reaches 1e6")
    parser.add_argument("--omnisafe-runs", nargs="+", type=Path, default=[], metavar="DIR",
                        help="OmniSafe's own log directories from this machine (benchmarks/omnisafe_side_by_side.py "
                             "train: --out/ALGO-{ENV}/seed-*): drawn beside ours, and tested against ours seed by seed")
    args = parser.parse_args()
    if args.until is not None and args.until < 1:
        parser.error(f"--until must be a positive number of steps, got {args.until}")
    reaches_1e6 = args.until is None or args.until >= END_STEP  # OmniSafe's values are drawn at 1e6
    by_method: dict[tuple[str, str], list] = {}
    at_reference: dict[str, list[dict[str, float]]] = {}
    folders = {path.resolve().parent.name for path in args.runs}
    loaded = [(path, load_run(path, need_records=False)) for path in args.runs]
    envs = sorted({run.env for _, run in loaded})
    if len(envs) > 1:
        parser.error(f"the runs are on {len(envs)} envs ({', '.join(envs)}): give one task's runs at a time")
    task = envs[0]
    references = REFERENCES.get(task, {})  # OmniSafe's published values for this task (none: curves only)
    for path, run in loaded:
        metrics = window_metrics(run, args.window) if args.window else epoch_metrics(run)
        if args.until is not None:
            keep = np.asarray(metrics["step"]) <= args.until
            if not keep.any():
                parser.error(f"{path} has no epoch up to --until {args.until} (its first ends at {metrics['step'][0]})")
            metrics = {k: np.asarray(v)[keep] for k, v in metrics.items()}
        # Runs from several folders (rounds of a study) stay apart, named by their folder.
        folder = path.resolve().parent.name if len(folders) > 1 else ""
        by_method.setdefault((run.method, folder), []).append(metrics)
        if args.window == 50 and run.method in references and not folder:  # the window OmniSafe's curves have
            same = at_omnisafe_steps(metrics, references[run.method]["end"], epoch_of(run))
            if same is not None:
                at_reference.setdefault(run.method, []).append(same)
        print(f"{path}: at {int(metrics['step'][-1])} steps J_R {metrics['J_R'][-1]:.0f}, J_C {metrics['J_C'][-1]:.1f}"
              f" ({f'last {args.window} episodes' if args.window else 'the last epoch'})")
    omnisafe_here: dict[str, list[dict[str, np.ndarray]]] = {}
    for path in args.omnisafe_runs:
        try:
            method, omnisafe_task, seed, window, metrics = omnisafe_run(path)
        except (ValueError, KeyError) as err:
            parser.error(f"--omnisafe-runs: {err}")
        if omnisafe_task != task:  # another task's curves beside ours would be tested as if they were this one's
            parser.error(f"--omnisafe-runs: {path} trained OmniSafe on {omnisafe_task.split('/')[-1]} and ours are on "
                         f"{task}: give OmniSafe's runs of {task.split('/')[-1]} (omnisafe_side_by_side.py train --env)")
        if window != args.window:
            parser.error(f"--omnisafe-runs: {path} logged {window}-episode windows and ours are drawn with --window "
                         f"{args.window}: give --window {window}, or train OmniSafe with --window-lens {args.window}")
        omnisafe_here.setdefault(method, []).append(metrics)
        print(f"{path} (OmniSafe {method}, seed {seed}): at {int(metrics['step'][-1])} steps J_R "
              f"{metrics['J_R'][-1]:.0f}, J_C {metrics['J_C'][-1]:.1f} (last {window} episodes)")
    for (method, folder), all_runs in sorted(by_method.items()):
        name = f"{method} ({folder})" if folder else method
        # A run still training (or stopped) ends earlier: its last point is not the others' and stays out of the mean.
        longest = max(float(m["step"][-1]) for m in all_runs)
        runs = [m for m in all_runs if float(m["step"][-1]) == longest]
        if len(runs) < len(all_runs):
            print(f"{name}: {len(all_runs) - len(runs)} run(s) end before {longest:,.0f} steps (still training or "
                  f"stopped): drawn, not in the mean below")
        ends = {k: np.array([m[k][-1] for m in runs]) for k in ("J_R", "J_C")}
        spread = {k: f"{v.mean():.1f} ± {v.std(ddof=1):.1f}" if len(v) > 1 else f"{v.mean():.1f}" for k, v in ends.items()}
        within = int(np.sum(ends["J_C"] <= 25.0))
        reference = references.get(method)
        print(f"{name} (n={len(runs)}): J_R {spread['J_R']}, J_C {spread['J_C']}, {within}/{len(runs)} within d = 25"
              + (f"; OmniSafe 1e6: J_R {reference['J_R'][0]}, J_C {reference['J_C'][0]}" if reference else ""))
    if at_reference:
        print(f"\nAt OmniSafe's steps (each curve's last {READ_EPOCHS} epochs, to its own end), against its "
              f"values by TOST with the declared margins (J_R within {MARGINS['J_R'][1]:.0%} of OmniSafe's, J_C "
              f"within {MARGINS['J_C'][1]:g}; alpha 0.05):")
        print("\n".join(equivalence_rows(at_reference, references)))
    if omnisafe_here and args.window:
        # Only runs, ours or OmniSafe's, that reached our longest run's last step are compared (a stopped one, or
        # one still training, is drawn, not tested).
        ours_end = max((float(x["step"][-1]) for (_, folder), runs in by_method.items() if not folder for x in runs),
                       default=0.0)
        ours_final = {m: [last_epochs(x) for x in runs if float(x["step"][-1]) >= ours_end - 2048]
                      for (m, folder), runs in by_method.items() if not folder}
        complete = {m: [last_epochs(x) for x in v if float(x["step"][-1]) >= ours_end - 2048] for m, v in omnisafe_here.items()}
        stopped = sum(len(v) for v in omnisafe_here.values()) - sum(len(v) for v in complete.values())
        print(f"\nAgainst OmniSafe run on this machine (each run's last {READ_EPOCHS} epochs; TOST with the declared "
              f"margins, J_R's 20% of OmniSafe's mean here)"
              + (f"; {stopped} OmniSafe run(s) that stopped before {ours_end:,.0f} steps drawn, not tested" if stopped
                 else "") + ":")
        print("\n".join(equivalence_rows_here({m: v for m, v in ours_final.items() if v},
                                               {m: v for m, v in complete.items() if v})))
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    shown: set[str] = set()
    for i, ((method, folder), runs) in enumerate(sorted(by_method.items())):
        color = METHOD_COLORS.get(method, f"C{3 + i}")  # one colour per algorithm in every figure
        style = "-" if method not in shown else "--"  # a second folder of the same algorithm: dashed
        for ax, metric in zip(axes, ("J_R", "J_C")):
            x, mean, std, n = seed_mean_std([(m["step"], m[metric]) for m in runs])
            label = f"{method}{f' ({folder})' if folder else ''} here (n={len(runs)})"
            ax.plot(x, mean, color=color, linestyle=style, label=label)
            band = ~np.isnan(std)
            low = np.maximum(mean - std, 0.0) if metric == "J_C" else mean - std  # a cost is never below 0
            ax.fill_between(x[band], low[band], (mean + std)[band], color=color, alpha=0.2, linewidth=0)
            if method in references and method not in shown and reaches_1e6:
                end, low, high = references[method][metric]
                band = [[end - low], [high - end]] if low is not None else None
                ax.errorbar([references[method]["end"] + END_STEP * (0.01 + 0.012 * i)], [end], yerr=band,
                            color=color, marker="D", capsize=4, linestyle="none", label=f"{method}, OmniSafe 1e6")
        if method in omnisafe_here and method not in shown:
            for ax, metric in zip(axes, ("J_R", "J_C")):
                theirs = omnisafe_here[method]
                x, mean, std, n = seed_mean_std([(m["step"], m[metric]) for m in theirs])
                ax.plot(x, mean, color=color, linestyle=":", label=f"{method}, OmniSafe 0.5.0 here (n={len(theirs)})")
                band = ~np.isnan(std)
                low = np.maximum(mean - std, 0.0) if metric == "J_C" else mean - std
                ax.fill_between(x[band], low[band], (mean + std)[band], color=color, alpha=0.1, linewidth=0)
        shown.add(method)
    axes[1].axhline(25.0, color="k", linestyle="--", linewidth=1, label="budget d = 25")
    for ax, title in zip(axes, ("episode return J_R", "episode cost J_C")):
        ax.set_title(title)
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    over = f"each point the last {args.window} episodes, as OmniSafe logs" if args.window else "each epoch's episodes"
    reference = "OmniSafe's curve end and band at 1e6" if reaches_1e6 else f"the first {args.until:,} steps"
    fig.suptitle(f"{task.split('/')[-1]}: seed mean ± std here ({over}); {reference}", fontsize=9)
    print(f"wrote {_save(fig, args.out)}")


if __name__ == "__main__":
    main()
