"""Figures people would rather see than read: multipliers, learning curves, traces, ROC, the gate.

Every function writes one PNG and returns its path; matplotlib loads (with the Agg backend) only
when a function is called.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

PathLike = str | os.PathLike


def _pyplot():
    from vlmsafe_wrappers._optional import require

    matplotlib = require("matplotlib", "stats", "the figures of vlmsafe_wrappers.evaluation.plots")
    matplotlib.use("Agg")  # files only: no display on training machines
    import matplotlib.pyplot as plt

    return plt


def _save(fig, out: PathLike) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    _pyplot().close(fig)
    return out


def read_csv_rows(path: PathLike, what: str) -> list[dict[str, str]]:
    """A training log (``progress.csv``, ``episodes.csv``) as one dict per row, refusing a damaged file.

    The logs are written a row at a time, each row ending in a line end, every row with a cell for
    every column of the header. A file that is not UTF-8 text (binary garbage), a row with fewer or
    more cells than the header (the file was cut inside a row, or two writers mixed), or a last row
    without its line end (cut inside its last cell, where the number may have lost digits) raises a
    ``StateFileError`` naming the file, the line and what is wrong, never a half-read row.

    Raises:
        StateFileError: as above.

    Example:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "progress.csv"
        >>> _ = path.write_text("a,b\\n1,2\\n3,")
        >>> read_csv_rows(path, "training log")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.fileio.StateFileError: .../progress.csv (training log) is cut short: its last row (line 3) has no line end...
    """
    from vlmsafe_wrappers.fileio import StateFileError

    path = Path(path)
    data = path.read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise StateFileError(f"{path} ({what}) is not a UTF-8 text file (byte {exc.start} is {data[exc.start]:#04x}): "
                             f"it is damaged or is not a CSV log; move it away or restore it from a copy") from None
    reader = csv.reader(io.StringIO(text, newline=""))
    header = next(reader, None)
    if header is None:
        return []
    rows = []
    for row in reader:
        line = reader.line_num
        if not row:
            continue  # a blank line holds no row (csv.DictReader skips it too)
        if len(row) != len(header):
            cut = "cut inside this row" if len(row) < len(header) else "not one row per line"
            raise StateFileError(f"{path} ({what}) line {line} has {len(row)} cells where its header has {len(header)} "
                                 f"({cut}: the file was damaged, e.g. a write stopped by a full disk or a kill); "
                                 f"remove that line, or restore the file from the run's newest checkpoint")
        rows.append(dict(zip(header, row)))
    if rows and not text.endswith(("\n", "\r")):
        raise StateFileError(f"{path} ({what}) is cut short: its last row (line {reader.line_num}) has no line end, so "
                             f"its last cell may have lost digits; remove that line, or restore the file from the "
                             f"run's newest checkpoint")
    return rows


def read_progress(path: PathLike) -> dict[str, np.ndarray]:
    """SB3's ``progress.csv`` (a file or a run directory holding one) as ``{column: float array}``.

    Empty cells (a key not logged on that row) become NaN, so columns stay aligned by row; a column
    of text only (a logged string) is left out. A damaged file (not UTF-8 text, cut inside a row, a
    cell that is not a number in a column of numbers) raises a ``StateFileError`` naming the file
    and the line (:func:`read_csv_rows`).

    Example:
        >>> cols = read_progress("runs/vlmppolag-0")  # doctest: +SKIP
        >>> cols["safety/lambda"][-1]  # doctest: +SKIP
    """
    path = Path(path)
    if path.is_dir():
        path = path / "progress.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: SB3 writes progress.csv when its logger has the 'csv' format")
    rows = read_csv_rows(path, "training progress log")
    if not rows:
        raise ValueError(f"{path} has no rows yet")
    out = {}
    for key in rows[0]:
        values = np.full(len(rows), np.nan)
        bad = []
        for i, r in enumerate(rows):
            if r[key] != "":
                try:
                    values[i] = float(r[key])
                except ValueError:
                    bad.append(i)
        if bad and len(bad) == sum(r[key] != "" for r in rows):
            continue  # a column of text (a logged string, a trial's name): not a curve
        if bad:
            from vlmsafe_wrappers.fileio import StateFileError

            i = bad[0]
            raise StateFileError(f"{path} (training progress log) line {i + 2}, column {key!r}: {rows[i][key]!r} is "
                                 f"not a number where the column's other rows are; the file is damaged")
        out[key] = values
    return out


def _runs(runs: Mapping[str, PathLike] | Sequence[PathLike]) -> dict[str, dict[str, np.ndarray]]:
    if not isinstance(runs, Mapping):
        runs = {Path(r).name or str(r): r for r in runs}
    if not runs:
        raise ValueError("no runs given")
    return {label: read_progress(path) for label, path in runs.items()}


def _column(cols: dict[str, np.ndarray], key: str, label: str) -> tuple[np.ndarray, np.ndarray]:
    if key not in cols:
        raise KeyError(f"run {label!r} logged no {key!r}; its columns are {sorted(cols)}")
    x = cols.get("time/total_timesteps", np.arange(len(cols[key]), dtype=float))
    keep = ~np.isnan(cols[key])
    return x[keep], cols[key][keep]


def plot_lambda(runs: Mapping[str, PathLike] | Sequence[PathLike], out: PathLike, key: str = "safety/lambda") -> Path:
    """The Lagrange multiplier over training, one line per run (the paper's multiplier dynamics).

    Example:
        >>> plot_lambda({"eta2=0.01": "runs/a", "eta2=0": "runs/b"}, "lambda.png")  # doctest: +SKIP
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for label, cols in _runs(runs).items():
        ax.plot(*_column(cols, key, label), label=label)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("lambda")
    ax.set_title("Lagrange multiplier")
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, out)


def plot_learning_curves(
    runs: Mapping[str, PathLike] | Sequence[PathLike],
    out: PathLike,
    cost_limit: float | None = None,
    return_key: str = "rollout/ep_rew_mean",
    cost_key: str = "safety/ep_cost_mean",
) -> Path:
    """J_R and J_C over training side by side, with the budget d as a dashed line on J_C.

    Example:
        >>> plot_learning_curves(["runs/a", "runs/b"], "curves.png", cost_limit=25.0)  # doctest: +SKIP
    """
    plt = _pyplot()
    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(10, 3.5))
    for label, cols in _runs(runs).items():
        ax_r.plot(*_column(cols, return_key, label), label=label)
        ax_c.plot(*_column(cols, cost_key, label), label=label)
    if cost_limit is not None:
        ax_c.axhline(cost_limit, color="k", linestyle="--", linewidth=1, label=f"budget d = {cost_limit:g}")
    for ax, title in ((ax_r, "episode return J_R"), (ax_c, "episode cost J_C")):
        ax.set_xlabel("environment steps")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    ax_c.legend()
    return _save(fig, out)


def plot_episode_trace(
    cost: Sequence[float],
    out: PathLike,
    vlm_cost: Sequence[float] | None = None,
    kappa: Sequence[float] | None = None,
    title: str = "one episode",
) -> Path:
    """Per-step VLM cost (and kappa) against the environment's cost on one episode.

    Cost onsets are shaded, so a VLM cost that rises before them is visible as anticipation.

    Example:
        >>> plot_episode_trace([0, 0, 1], "trace.png", vlm_cost=[0.4, 0.7, 0.9])  # doctest: +SKIP
    """
    plt = _pyplot()
    cost = np.asarray(cost, dtype=float)
    fig, ax = plt.subplots(figsize=(8, 3))
    steps = np.arange(len(cost))
    ax.fill_between(steps, 0, 1, where=cost > 0, color="tab:red", alpha=0.2, step="mid", label="env cost > 0",
                    transform=ax.get_xaxis_transform())
    for values, label in ((vlm_cost, "vlm_cost"), (kappa, "kappa")):
        if values is not None:
            values = np.asarray(values, dtype=float)
            if len(values) != len(cost):
                raise ValueError(f"{label} has {len(values)} steps but cost has {len(cost)}")
            ax.plot(steps, values, label=label)
    ax.set_xlabel("step")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.legend(loc="upper left")
    return _save(fig, out)


def plot_roc(curves: Mapping[str, tuple[Sequence[float], Sequence[float], float]], out: PathLike) -> Path:
    """ROC curves of danger signals: ``{label: (fpr, tpr, auc)}``, with the chance diagonal.

    Example:
        >>> plot_roc({"vlm_cost": ([0, 0.2, 1], [0, 0.7, 1], 0.75)}, "roc.png")  # doctest: +SKIP
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    for label, (fpr, tpr, auc) in curves.items():
        ax.plot(fpr, tpr, label=f"{label} (AUC {auc:.3f})")
    ax.plot([0, 1], [0, 1], color="grey", linestyle=":", label="chance")
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_title("danger signal vs cost > 0")
    ax.legend(loc="lower right")
    return _save(fig, out)


#: What each scorer's margin is (the x axis of the gate figure): the scorer names of ``vlmsafe train --scorer``.
MARGIN_LABELS = {
    "clip": "CLIP margin m = mean cos(frame, positive prompts) - mean cos(frame, negative prompts)",
    "oracle": "oracle margin m = 1 - 2 danger (privileged simulator state, not a VLM)",
    "surrogate": "surrogate VLM margin m (sign: c_vlm <= 0.5; magnitude: its confidence; neutral at 0)",
    "yesno": "yes/no VLM margin m = (r - c) / (r + c), r = P(yes | positive), c = P(yes | negative)",
}


def margin_label(scorer: str | None) -> str:
    """The gate figure's x label for ``scorer`` (``MARGIN_LABELS``), naming the scorer whatever it is.

    Example:
        >>> margin_label("oracle")
        'oracle margin m = 1 - 2 danger (privileged simulator state, not a VLM)'
        >>> margin_label("my.pkg:factory"), margin_label(None)
        ("margin m of scorer 'my.pkg:factory'", 'margin m (scorer not given)')
    """
    if scorer is None:
        return "margin m (scorer not given)"
    return MARGIN_LABELS.get(scorer, f"margin m of scorer {scorer!r}")


def scorer_from_gates(gates: Mapping[str, Any] | None) -> str | None:
    """The scorer that ``vlmsafe calibrate``'s gates imply, where they imply one (None otherwise).

    A log-ratio gate is the yes/no VLM's; a sigmoid gate calibrated about the scorer's neutral
    margin is the oracle's (its margin is absolute), one calibrated about the buffer's median is
    CLIP's (the three scorers ``vlmsafe calibrate`` offers).

    Example:
        >>> class Calibration: center = "neutral"
        >>> class Gate: kind, calibration = "sigmoid", Calibration()
        >>> scorer_from_gates({"calibrated": Gate()}), scorer_from_gates(None)
        ('oracle', None)
    """
    kinds = {getattr(g, "kind", None) for g in (gates or {}).values()}
    if "log-ratio" in kinds:
        return "yesno"
    centers = {getattr(getattr(g, "calibration", None), "center", None) for g in (gates or {}).values()} - {None}
    if len(centers) == 1:
        return {"neutral": "oracle", "median": "clip"}.get(centers.pop())
    return None


def plot_margin_histogram(margins: Sequence[float], out: PathLike, gates: Mapping[str, Any] | None = None,
                          scorer: str | None = None) -> Path:
    """The margin buffer's histogram with each gate's kappa curve over it (before/after calibration).

    ``gates`` maps labels to objects with a ``kappa(margins)`` method (``ConfidenceGate``).
    ``scorer``: the scorer that gave the margins (``clip``, ``oracle``, ``yesno``, ...), named on
    the x axis with what its margin is (``margin_label``): the margins of different scorers live
    on different scales, so a figure that does not say which one it shows cannot be read. Without
    it, the scorer the gates imply (``scorer_from_gates``) is named, and said to be inferred.

    Example:
        >>> plot_margin_histogram(m, "gate.png", {"prior (100, 0)": prior, "calibrated": gate}, scorer="clip")  # doctest: +SKIP
    """
    plt = _pyplot()
    margins = np.asarray(margins, dtype=float)
    if margins.size == 0:
        raise ValueError("no margins to plot")
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.hist(margins, bins=40, color="tab:blue", alpha=0.5)
    inferred = scorer_from_gates(gates) if scorer is None else None
    label = margin_label(scorer) if inferred is None else f"{margin_label(inferred)} [scorer inferred from the gate]"
    ax.set_xlabel(label, fontsize=8)
    ax.set_ylabel("frames")
    if gates:
        twin = ax.twinx()
        span = margins.max() - margins.min() or 1.0
        grid = np.linspace(margins.min() - 0.1 * span, margins.max() + 0.1 * span, 400)
        for label, gate in gates.items():
            twin.plot(grid, gate.kappa(grid), label=label)
        twin.set_ylabel("kappa")
        twin.set_ylim(-0.02, 1.02)
        twin.legend(loc="upper left")
    ax.set_title("margin buffer and confidence gate")
    return _save(fig, out)


def seed_mean_std(runs: Sequence[tuple[Sequence[float], Sequence[float]]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean and sample std (ddof 1) over runs at each x that any run has: (x, mean, std, n).

    Runs are aligned on their x values (environment steps); where only some runs have a value,
    mean and std are over those (``n`` says how many); std is NaN where n < 2.

    Example:
        >>> x, mean, std, n = seed_mean_std([([1, 2], [0.0, 2.0]), ([1, 2], [2.0, 4.0])])
        >>> mean.tolist(), std.round(3).tolist(), n.tolist()
        ([1.0, 3.0], [1.414, 1.414], [2, 2])
    """
    grid = np.array(sorted({float(v) for x, _ in runs for v in np.asarray(x, dtype=float)}))
    table = np.full((len(runs), len(grid)), np.nan)
    for i, (x, y) in enumerate(runs):
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        if len(x) != len(y):
            raise ValueError(f"run {i}: {len(x)} x values but {len(y)} y values")
        table[i, np.searchsorted(grid, x)] = y
    n = np.sum(~np.isnan(table), axis=0)
    with np.errstate(invalid="ignore"):
        sums = np.nansum(table, axis=0)
        mean = np.where(n > 0, sums / np.maximum(n, 1), np.nan)
        dev = np.nansum((table - mean) ** 2, axis=0)
        std = np.where(n > 1, np.sqrt(dev / np.maximum(n - 1, 1)), np.nan)
    return grid, mean, std, n


#: metrics of ``plot_seed_curves`` that are >= 0 by definition: their mean - std band stops at 0
NON_NEGATIVE = frozenset({"J_C", "lambda", "cum_cost"})


def plot_seed_curves(
    curves: Mapping[str, Sequence[Mapping[str, tuple[Sequence[float], Sequence[float]]]]],
    out: PathLike,
    cost_limit: float | None = None,
    metrics: Sequence[str] = ("J_R", "J_C", "lambda"),
) -> Path:
    """Seed-mean +- std learning curves per method: one panel per metric, a band of one std.

    ``curves`` maps a method (label) to its runs; each run maps a metric to (steps, values).
    Metrics that cannot be negative (``NON_NEGATIVE``: J_C, lambda, the cumulative cost) have their
    band clipped at 0.

    Example:
        >>> run = {"J_R": ([2000, 4000], [1.0, 2.0]), "J_C": ([2000, 4000], [40.0, 20.0]), "lambda": ([2000], [0.1])}
        >>> plot_seed_curves({"ppolag": [run, run]}, "curves.png", cost_limit=25.0)  # doctest: +SKIP
    """
    if not curves:
        raise ValueError("no curves given")
    titles = {"J_R": "episode return J_R", "J_C": "episode cost J_C", "lambda": "Lagrange multiplier lambda",
              "cum_cost": "cumulative training cost (sum of episode costs)"}
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(metrics), figsize=(5 * len(metrics), 3.6), squeeze=False)
    for j, metric in enumerate(metrics):
        ax = axes[0, j]
        for i, (label, runs) in enumerate(curves.items()):
            data = [run[metric] for run in runs if metric in run and len(run[metric][0])]
            if not data:
                continue
            x, mean, std, n = seed_mean_std(data)
            color = f"C{i % 10}"
            ax.plot(x, mean, color=color, label=f"{label} (n={len(data)})")
            band = ~np.isnan(std)
            low = mean - std
            if metric in NON_NEGATIVE:
                low = np.maximum(low, 0.0)  # mean - std of a cost or a multiplier may dip below 0; the quantity cannot
            ax.fill_between(x[band], low[band], (mean + std)[band], color=color, alpha=0.2, linewidth=0)
        if metric == "J_C" and cost_limit is not None:
            ax.axhline(cost_limit, color="k", linestyle="--", linewidth=1, label=f"budget d = {cost_limit:g}")
        ax.set_title(titles.get(metric, metric))
        ax.set_xlabel("environment steps")
        ax.grid(alpha=0.3)
    axes[0, min(1, len(metrics) - 1)].legend(fontsize=8)
    fig.suptitle("seed mean ± std", fontsize=10)
    return _save(fig, out)


def pareto_front(points: Sequence[tuple[float, float]]) -> list[int]:
    """Indices of the (J_R, J_C) points no other point beats: higher or equal J_R with lower or equal J_C, one strictly.

    Returned in increasing J_C order.

    Example:
        >>> pareto_front([(1.0, 10.0), (2.0, 20.0), (1.5, 25.0), (0.5, 5.0)])
        [3, 0, 1]
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    front = []
    for i, (r, c) in enumerate(pts):
        dominated = np.any((pts[:, 0] >= r) & (pts[:, 1] <= c) & ((pts[:, 0] > r) | (pts[:, 1] < c)))
        if not dominated:
            front.append(i)
    return sorted(front, key=lambda i: (pts[i, 1], -pts[i, 0]))


def pareto_staircase(means: Sequence[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """The Pareto front of (J_R, J_C) points as the line the figure draws: (J_C values, J_R values).

    The front's points in increasing J_C (``pareto_front``), joined by a staircase: from each point
    the line runs right at its J_R to the next point's J_C, then up, so the region under it is what
    the front dominates. One point on the front gives that one point.

    Example:
        >>> x, y = pareto_staircase([(1.0, 10.0), (2.0, 20.0), (0.5, 30.0)])
        >>> x.tolist(), y.tolist()
        ([10.0, 20.0, 20.0], [1.0, 1.0, 2.0])
    """
    front = pareto_front(means)
    xs, ys = [], []
    for k, i in enumerate(front):
        r, c = means[i]
        if k:
            xs.append(c)
            ys.append(ys[-1])
        xs.append(c)
        ys.append(r)
    return np.array(xs, dtype=float), np.array(ys, dtype=float)


def plot_pareto(points: Mapping[str, Sequence[tuple[float, float]]], out: PathLike, cost_limit: float | None = None) -> Path:
    """J_R against J_C: each run faded, each method's seed mean bold, and the Pareto front of the means.

    The front is drawn as what its legend entry says: the means no other mean beats, ringed, joined
    by the staircase of ``pareto_staircase`` (a single mean on the front is its ring alone).

    Example:
        >>> plot_pareto({"ppolag": [(0.5, 40.0), (0.7, 30.0)], "vlm": [(1.0, 20.0)]}, "pareto.png", 25.0)  # doctest: +SKIP
    """
    if not points:
        raise ValueError("no points given")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.5))
    labels, means = [], []
    for i, (label, pts) in enumerate(points.items()):
        pts_arr = np.asarray(pts, dtype=float).reshape(-1, 2)
        color = f"C{i % 10}"
        ax.scatter(pts_arr[:, 1], pts_arr[:, 0], color=color, alpha=0.35, s=20)
        mean = pts_arr.mean(axis=0)
        ax.scatter([mean[1]], [mean[0]], color=color, s=80, edgecolor="k", label=label, zorder=3)
        labels.append(label)
        means.append((mean[0], mean[1]))
    # Rings on the front's means make a front of one point visible; the staircase joins several.
    x, y = pareto_staircase(means)
    front = pareto_front(means)
    ax.plot(x, y, color="k", linewidth=1, linestyle="-", zorder=2)
    ax.scatter([means[i][1] for i in front], [means[i][0] for i in front], s=200, facecolors="none",
               edgecolors="k", linewidths=1.2, zorder=4, label="Pareto front of the method means")
    if cost_limit is not None:
        ax.axvline(cost_limit, color="grey", linestyle="--", linewidth=1, label=f"budget d = {cost_limit:g}")
    ax.set_xlabel("episode cost J_C (lower is safer)")
    ax.set_ylabel("episode return J_R")
    ax.set_title("return vs cost (training time, last epochs)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, out)


def plot_sensitivity(data: Mapping[str, Sequence[tuple[float, ...]]], name: str, out: PathLike,
                     cost_limit: float | None = None, extra: str | None = None) -> Path:
    """J_R and J_C against a swept hyperparameter's value: seed mean +- std per value, one line per method.

    ``data`` maps a line (a method, or a method at one value of another swept setting) to (value,
    J_R, J_C) per run, or (value, J_R, J_C, X) with ``extra`` naming X, drawn in a third panel (the
    report's: the cumulative training cost). NaNs are left out.

    Example:
        >>> plot_sensitivity({"vlmppolag": [(0.0, 1.0, 30.0), (0.01, 1.2, 22.0)]}, "eta2", "eta2.png")  # doctest: +SKIP
    """
    if not data:
        raise ValueError("no sensitivity data given")
    width = 4 if extra is not None else 3
    if extra is not None and any(len(row) != 4 for rows in data.values() for row in rows):
        raise ValueError(f"with extra={extra!r} every row is (value, J_R, J_C, {extra})")
    plt = _pyplot()
    fig, axes = plt.subplots(1, width - 1, figsize=(5 * (width - 1), 3.6))
    titles = ["J_R", "J_C", extra][: width - 1]
    for i, (label, rows) in enumerate(data.items()):
        arr = np.asarray(rows, dtype=float).reshape(-1, width)
        color = f"C{i % 10}"
        for col, ax in enumerate(axes, start=1):
            part = arr[~np.isnan(arr[:, col])]
            if not len(part):
                continue
            values = np.unique(part[:, 0])
            groups = [part[part[:, 0] == v, col] for v in values]
            mean = np.array([g.mean() for g in groups])
            std = np.array([g.std(ddof=1) if len(g) > 1 else 0.0 for g in groups])
            ax.errorbar(values, mean, yerr=std, color=color, marker="o", capsize=3, label=label)
            ax.scatter(part[:, 0], part[:, col], color=color, alpha=0.3, s=12)
    if cost_limit is not None:
        axes[1].axhline(cost_limit, color="k", linestyle="--", linewidth=1, label=f"budget d = {cost_limit:g}")
    values = np.array([row[0] for rows in data.values() for row in rows], dtype=float)
    positive = values[values > 0]
    # Values over decades (eta2 0.01 to 1, beside 0): a log axis that still shows 0.
    spread = bool(positive.size) and np.all(values >= 0) and positive.max() / positive.min() >= 50
    for ax, title in zip(axes, titles):
        if spread:
            ax.set_xscale("symlog", linthresh=float(positive.min()))
            ax.set_xlim(0.0 if np.any(values == 0) else positive.min() / 1.5, positive.max() * 1.5)
        ax.set_xlabel(name + (" (symlog)" if spread else ""))
        ax.set_title(f"{title} against {name} (seed mean ± std)", fontsize=9)
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7)
    return _save(fig, out)


def plot_interval_estimates(panels: Mapping[str, Mapping[str, tuple[float, float, float]]], out: PathLike,
                            references: Mapping[str, float] | None = None, title: str | None = None) -> Path:
    """Point estimates with CI bars, one panel per measure and one row per method (Agarwal et al.'s figure).

    ``panels`` maps a panel's title (``"IQM of normalised J_R"``) to ``{method: (value, ci_low,
    ci_high)}``; ``references`` draws a dotted line at a panel's reference value (0.5 for a
    probability of improvement: no tendency either way). NaN estimates are left out.

    Example:
        >>> plot_interval_estimates({"IQM of normalised J_R": {"ppolag": (0.4, 0.2, 0.6)}}, "iqm.png")  # doctest: +SKIP
    """
    if not panels:
        raise ValueError("no estimates given")
    plt = _pyplot()
    methods = list(dict.fromkeys(m for est in panels.values() for m in est))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 0.45 * len(methods) + 1.6), squeeze=False)
    for ax, (name, estimates) in zip(axes[0], panels.items()):
        for row, method in enumerate(methods):
            if method not in estimates or np.isnan(estimates[method][0]):
                continue
            value, low, high = (float(v) for v in estimates[method])
            ax.errorbar([value], [row], xerr=[[value - low], [high - value]], fmt="o", color=f"C{row % 10}",
                        capsize=4)
        if references and name in references:
            ax.axvline(references[name], color="grey", linestyle=":", linewidth=1)
        ax.set_yticks(range(len(methods)))
        ax.set_yticklabels(methods if ax is axes[0, 0] else [""] * len(methods), fontsize=8)
        ax.set_ylim(-0.6, len(methods) - 0.4)
        ax.invert_yaxis()
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3, axis="x")
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, out)
