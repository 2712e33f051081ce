"""Pre-registered pairwise comparisons of methods over training seeds, as one table."""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from vlmsafe_wrappers.evaluation.statistics._common import (
    DEFAULT_CONFIDENCE,
    DEFAULT_N_RESAMPLES,
    Alternative,
    _as_sample,
    _check_alternative,
    _check_confidence,
)
from vlmsafe_wrappers.evaluation.statistics.bootstrap import bootstrap_diff_ci
from vlmsafe_wrappers.evaluation.statistics.multiple import format_holm, holm
from vlmsafe_wrappers.evaluation.statistics.permutation import permutation_test
from vlmsafe_wrappers.evaluation.statistics.welch import welch_t


@dataclass(frozen=True)
class PairwiseRow:
    """One comparison ``method_a`` vs ``method_b`` in a :class:`PairwiseTable`.

    ``mean_diff`` is ``mean(a) - mean(b)``; ``ci_low``/``ci_high`` its percentile bootstrap CI;
    ``perm_floor`` the smallest p-value the permutation test could give at these group sizes.
    ``welch_t``/``welch_p`` are NaN only when Welch's t is undefined, with the reason in
    ``note`` (they are never NaN silently). ``perm_p_holm`` / ``welch_p_holm``: the p-values
    Holm-adjusted over the rows of their table (the family: every comparison of one metric), the
    permutation and the Welch column each on its own (two tests of the same hypotheses).

    Example:
        >>> t = pairwise_table({"ours": [1.0, 2.0, 3.0], "base": [4.0, 5.0, 6.0]}, "J_C", "less")
        >>> row = t.rows[0]
        >>> row.method_a, row.method_b, row.mean_diff, row.perm_p
        ('ours', 'base', -3.0, 0.05)
    """

    method_a: str
    method_b: str
    n_a: int
    n_b: int
    mean_a: float
    mean_b: float
    mean_diff: float
    ci_low: float
    ci_high: float
    perm_p: float
    perm_exact: bool
    perm_floor: float
    welch_t: float
    welch_p: float
    note: str = ""
    perm_p_holm: float = math.nan
    welch_p_holm: float = math.nan


@dataclass(frozen=True)
class PairwiseTable:
    """Pairwise comparisons of one metric, as in the paper's permutation-test table.

    Example:
        >>> t = pairwise_table({"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0]}, "J_C", "less")
        >>> print(t.to_markdown().splitlines()[0])
        | method a | method b | n_a | n_b | mean a | mean b | diff (a-b) | 95% CI | perm p (less) | Holm p | floor | Welch t | Welch p | Welch Holm p |
    """

    metric: str
    alternative: str
    confidence: float
    rows: tuple[PairwiseRow, ...]

    def to_dicts(self) -> list[dict[str, Any]]:
        """The rows as plain dicts (for pandas, CSV or JSON).

        Example:
            >>> t = pairwise_table({"A": [1.0, 2.0], "B": [3.0, 4.0]}, "J_R", "less")
            >>> t.to_dicts()[0]["method_a"]
            'A'
        """
        return [{"metric": self.metric, "alternative": self.alternative, **asdict(r)} for r in self.rows]

    def to_markdown(self, digits: int = 3) -> str:
        """A GitHub-flavoured markdown table; p-values at the floor are bold, as in the paper.

        Each p column has its Holm-adjusted column beside it (the family: this table's rows).

        Example:
            >>> t = pairwise_table({"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0]}, "J_C", "less")
            >>> "**0.05**" in t.to_markdown()
            True
        """
        pct = f"{self.confidence * 100:g}%"
        head = (
            f"| method a | method b | n_a | n_b | mean a | mean b | diff (a-b) | {pct} CI "
            f"| perm p ({self.alternative}) | Holm p | floor | Welch t | Welch p | Welch Holm p |"
        )
        lines = [head, "|" + "---|" * 14]

        def f(x: float) -> str:
            return "n/a" if math.isnan(x) else f"{x:.{digits}g}"

        for r in self.rows:
            p = f"{r.perm_p:.4g}" + ("" if r.perm_exact else " (MC)")
            # Bold marks perfect separation in the direction of H1 (the paper's convention).
            if r.perm_exact and math.isclose(r.perm_p, r.perm_floor) and self.alternative != "two-sided":
                p = f"**{p}**"
            welch_p = f(r.welch_p) + (f" ({r.note})" if r.note else "")
            lines.append(
                f"| {r.method_a} | {r.method_b} | {r.n_a} | {r.n_b} | {f(r.mean_a)} | {f(r.mean_b)} "
                f"| {r.mean_diff:+.{digits}g} | [{f(r.ci_low)}, {f(r.ci_high)}] | {p} | {format_holm(r.perm_p_holm)} "
                f"| 1/{round(1 / r.perm_floor)} | {f(r.welch_t)} | {welch_p} | {format_holm(r.welch_p_holm)} |"
            )
        return "\n".join(lines)

    def to_csv(self, path: str | Path) -> Path:
        """Write the rows to a CSV file and return its path.

        Example:
            >>> import tempfile, os
            >>> t = pairwise_table({"A": [1.0, 2.0], "B": [3.0, 4.0]}, "J_R", "less")
            >>> p = t.to_csv(os.path.join(tempfile.mkdtemp(), "pairs.csv"))
            >>> p.suffix
            '.csv'
        """
        path = Path(path)
        rows = self.to_dicts()
        with path.open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0].keys()))
            writer.writeheader()
            writer.writerows(rows)
        return path


def pairwise_table(
    groups: Mapping[str, Any],
    metric: str,
    alternative: Alternative = "two-sided",
    pairs: Sequence[tuple[str, str]] | None = None,
    n_resamples: int = DEFAULT_N_RESAMPLES,
    confidence: float = DEFAULT_CONFIDENCE,
    seed: int | None = 0,
    max_exact: int = 200_000,
) -> PairwiseTable:
    """Compare methods pairwise on one metric: mean difference, bootstrap CI, permutation p, Welch.

    Every row also gets Holm-adjusted p-values (``perm_p_holm``, ``welch_p_holm``): the rows of
    one table are one family (:func:`holm`), the permutation and the Welch p-values each adjusted on
    their own. A Welch p that is undefined (NaN) is left out of its family.

    Args:
        groups: method name -> 1-D values (in the paper: one value per training seed, e.g. each
            run's held-out J_C).
        metric: the metric's name, for the report (e.g. "J_C").
        alternative: H1 for ``mean(a) - mean(b)`` in every row; pre-register it (e.g. "less" for
            cost when ``a`` is the proposed method).
        pairs: ``(method_a, method_b)`` pairs to compare, in order. Default: every unordered
            pair, ``a`` before ``b`` in the order of ``groups``.
        n_resamples, confidence, seed: bootstrap settings of the difference CI.
        max_exact: passed to :func:`permutation_test`.

    Raises:
        ValueError: fewer than 2 methods, an unknown method in ``pairs``, a method compared with
            itself, or any input error of the underlying tests.

    Example:
        >>> t = pairwise_table({"ours": [20.1, 22.0, 23.5, 21.0, 25.0],
        ...                     "base": [40.0, 41.5, 39.0]}, "J_C", alternative="less")
        >>> round(t.rows[0].perm_p, 4)
        0.0179
    """
    if len(groups) < 2 and pairs is None:
        raise ValueError(f"pairwise_table needs at least 2 methods, got {list(groups)}.")
    data = {str(k): _as_sample(v, f"groups[{k!r}]") for k, v in groups.items()}
    alternative = _check_alternative(alternative)
    confidence = _check_confidence(confidence)
    if pairs is None:
        pairs = list(itertools.combinations(data.keys(), 2))
    rows = []
    for pair in pairs:
        if len(pair) != 2:
            raise ValueError(f"each pair must be (method_a, method_b), got {pair!r}.")
        ma, mb = str(pair[0]), str(pair[1])
        for m in (ma, mb):
            if m not in data:
                raise ValueError(f"pair {pair!r} names {m!r}, which is not in groups {list(data)}.")
        if ma == mb:
            raise ValueError(f"pair {pair!r} compares a method with itself.")
        xa, xb = data[ma], data[mb]
        lo, hi = bootstrap_diff_ci(xa, xb, n_resamples=n_resamples, confidence=confidence, seed=seed)
        perm = permutation_test(xa, xb, alternative=alternative, max_exact=max_exact, seed=seed)
        note = ""
        try:
            w = welch_t(xa, xb, alternative=alternative)
            wt, wp = w.statistic, w.pvalue
        except ValueError as exc:
            # Constant or single-seed groups are legitimate in a table (e.g. two methods that
            # never incur cost); the row says why Welch is missing instead of failing the table.
            wt = wp = float("nan")
            note = "Welch undefined: " + (
                "both groups constant" if "constant" in str(exc) else "a group has < 2 values"
            )
        rows.append(
            PairwiseRow(
                method_a=ma,
                method_b=mb,
                n_a=int(xa.size),
                n_b=int(xb.size),
                mean_a=float(xa.mean()),
                mean_b=float(xb.mean()),
                mean_diff=perm.statistic,
                ci_low=lo,
                ci_high=hi,
                perm_p=perm.pvalue,
                perm_exact=perm.exact,
                perm_floor=perm.floor,
                welch_t=wt,
                welch_p=wp,
                note=note,
            )
        )
    perm_holm = holm([r.perm_p for r in rows])
    welch_holm = holm([r.welch_p for r in rows])
    rows = [replace(r, perm_p_holm=float(ph), welch_p_holm=float(wh)) for r, ph, wh in zip(rows, perm_holm, welch_holm)]
    return PairwiseTable(metric=metric, alternative=alternative, confidence=confidence, rows=tuple(rows))
