"""Study 3's tables (docs/results.md, section 3) from a `vlmsafe report` folder: one row per cell, then its tests.

    vlmsafe report docs/results/mechanisms-gate/vlmsafe-* --baseline vlmppolag \
        --split-by scorer_kwargs.auc --out reports/gate
    python examples/studies/mechanism_tables.py reports/gate --drop " (surrogate" --drop ")"

The first table has, per cell (a variant of a group): seeds, the cumulative training cost and the
training episodes over d (mean ± std over seeds), J_R and J_C of the last 10 epochs, the held-out J_R and
J_C with their run-level CIs, the held-out violation and catastrophe rates, the first violation's
step and lambda then, the share of updates in which eta2 raised lambda and its median share of the
step, and for a gated cell (in a study that has one) the training kappa and the share of c_vlm
the gate passed. The second
has each cell's per-run tests against the report's baseline (one-sided, Holm over the report's
family: the column), for the training totals and the held-out means. Everything is read from the
report's CSVs; nothing is recomputed.
"""
from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

TESTS = (("pairwise-training_cost.csv", "cumulative training cost", ",.0f"),
         ("pairwise-training_over_budget.csv", "training episodes over d", ".1f"),
         ("pairwise-J_C.csv", "held-out J_C", ".1f"),
         ("pairwise-J_R.csv", "held-out J_R", ".1f"))


def _rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _by(rows: list[dict[str, str]], *keys: str) -> dict[tuple[str, ...], dict[str, str]]:
    return {tuple(r[k] for k in keys): r for r in rows}


def _f(row: dict[str, str] | None, key: str, spec: str, scale: float = 1.0) -> str:
    if row is None or not row.get(key):
        return "-"
    value = float(row[key])
    return "-" if math.isnan(value) else format(scale * value, spec)


def _pm(row: dict[str, str], key: str, spec: str) -> str:
    mean, std = _f(row, f"{key}_mean", spec), _f(row, f"{key}_std", spec)
    return mean if std == "-" else f"{mean} ± {std}"


def cell_table(report: Path, label) -> list[str]:
    """The cells' table, one row per (group, variant) of training.csv."""
    held = _by(_rows(report / "heldout.csv"), "group", "variant")
    mult = _by(_rows(report / "multiplier.csv"), "group", "variant")
    gate = _by(_rows(report / "gate.csv"), "group", "variant")
    gated = bool(gate)  # a study without a gated cell gets no gate columns
    lines = ["| cell | seeds | cumulative training cost | training episodes over d | J_R, last 10 epochs "
             "| J_C, last 10 epochs "
             "| held-out J_R [95% CI] | held-out J_C [95% CI] | held-out violation rate | held-out catastrophe rate "
             "| first violation (step) | lambda then | eta2 raised lambda (% of updates) "
             "| eta2 share of the step (median %) |" + (" kappa, mean | c_vlm passed by the gate |" if gated else ""),
             "| --- |" + " ---: |" * (15 if gated else 13)]
    for t in _rows(report / "training.csv"):
        key = (t["group"], t["variant"])
        h, m, g = held.get(key), mult.get(key), gate.get(key)
        ci = (lambda name: f"{_f(h, name + '_mean', '.1f')} [{_f(h, name + '_ci_low', '.1f')}, "  # noqa: E731
              f"{_f(h, name + '_ci_high', '.1f')}]")
        lines.append(
            f"| {label(t['variant'])} | {t['n_seeds']} | {_pm(t, 'cum_cost', ',.0f')} | {_pm(t, 'over_budget', '.0f')} "
            f"| {_pm(t, 'J_R', '.1f')} | {_pm(t, 'J_C', '.1f')} | {ci('J_R')} | {ci('J_C')} "
            f"| {_f(h, 'violation_rate_mean', '.0f', 100)}% | {_f(h, 'catastrophe_rate_mean', '.0f', 100)}% "
            f"| {_f(m, 'first_violation_step', ',.0f')} | {_f(m, 'lambda_then', '.3f')} "
            f"| {_f(m, 'eta2_up', '.0f', 100)} | {_f(m, 'eta2_share', '.2f', 100)} |"
            + (f" {_f(g, 'kappa_mean', '.3f')} | {_f(g, 'passed', '.3f')} |" if gated else ""))
    return lines


def test_table(report: Path, label) -> list[str]:
    """Each cell against the baseline: the difference [run-level bootstrap CI], the permutation p and Holm p."""
    folders = sorted(p for p in report.glob("group-*") if p.is_dir()) or [report]
    header = "| cell | against |" + "".join(f" {name}: diff [95% CI] | p | Holm p |" for _, name, _ in TESTS)
    lines = [header, "| --- | --- |" + " ---: | ---: | ---: |" * len(TESTS)]
    for folder in folders:
        tables = [_by(_rows(folder / name), "method_a") for name, _, _ in TESTS]
        for cell in dict.fromkeys(k for table in tables for k in table):
            cells, against = [], "-"
            for table, (_, _, spec) in zip(tables, TESTS):
                r = table.get(cell)
                if r is None:
                    cells.append("- | - | -")
                    continue
                against = label(r["method_b"])
                cells.append(f"{_f(r, 'mean_diff', '+' + spec)} [{_f(r, 'ci_low', '+' + spec)}, "
                             f"{_f(r, 'ci_high', '+' + spec)}] | {_f(r, 'perm_p', '.3f')} | {_f(r, 'perm_p_holm', '.3f')}")
            lines.append(f"| {label(cell[0])} | {against} | " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("report", type=Path, help="a `vlmsafe report` --out folder")
    parser.add_argument("--drop", action="append", default=[], metavar="TEXT",
                        help="text to drop from the variant labels (repeatable), e.g. ' (surrogate'")
    args = parser.parse_args(argv)
    if not (args.report / "training.csv").is_file():
        parser.error(f"{args.report} holds no training.csv: give the --out folder of `vlmsafe report`")

    def label(variant: str) -> str:
        for text in args.drop:
            variant = variant.replace(text, "")
        return variant.strip()

    print("\n".join(cell_table(args.report, label) + [""] + test_table(args.report, label)))


if __name__ == "__main__":
    main()
