"""The gate as a danger predictor: ROC AUC and median of kappa under several gates, from the same margins.

kappa is a *confidence* (how far the margin is from the gate's "no opinion" point), not a
direction: a frame the VLM is sure is safe gets a high kappa too. So beside the AUC of kappa alone
(the paper's gate ROC) this also gives the AUC of the signed gated danger ``kappa * vlm_cost``,
which is what the gated methods feed to the cost.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from vlmsafe_wrappers.evaluation.diagnostics.roc import RocCurve, roc_auc, roc_curve


@dataclass(frozen=True)
class GateDiagnostics:
    """One gate applied to recorded margins: its kappa, and how well kappa (and kappa * vlm_cost) ranks danger.

    ``auc_kappa`` / ``auc_gated`` and the curves are None when the labels hold one class only.
    """

    kappa: np.ndarray
    median_kappa: float
    auc_kappa: float | None
    auc_gated: float | None
    curve_kappa: RocCurve | None
    curve_gated: RocCurve | None


def gate_diagnostics(margins: Any, vlm_cost: Any, labels: Any, gate: Any) -> GateDiagnostics:
    """Apply ``gate.kappa`` to recorded ``margins``; AUC of kappa and of ``kappa * vlm_cost`` against ``labels``.

    Args:
        margins: per-frame margins (``info["vlm_margin"]``), finite.
        vlm_cost: per-frame VLM cost of the same frames (``info["vlm_cost"]``).
        labels: per-frame booleans, e.g. ``cost > 0``.
        gate: anything with ``kappa(margins)``: a ``ConfidenceGate``, ``LogRatioGate``, ...

    Raises:
        ValueError: arrays of different lengths, no frames, non-finite margins (the gate's error).
        TypeError: a gate without ``kappa``.

    Example:
        >>> from vlmsafe_wrappers.scoring.gate import ConfidenceGate
        >>> d = gate_diagnostics([-0.05, 0.0, 0.05], [0.9, 0.5, 0.1], [True, False, False], ConfidenceGate())
        >>> round(d.median_kappa, 4), d.auc_kappa, d.auc_gated
        (0.9866, 0.75, 1.0)
    """
    if not callable(getattr(gate, "kappa", None)):
        raise TypeError(f"gate must have a kappa(margins) method (a ConfidenceGate), got {type(gate).__name__}")
    m = np.asarray(margins, dtype=float).ravel()
    c = np.asarray(vlm_cost, dtype=float).ravel()
    y = np.asarray(labels).ravel().astype(bool)
    if not (m.size == c.size == y.size):
        raise ValueError(f"margins, vlm_cost and labels must have one value per frame, got {m.size}, {c.size}, {y.size}")
    if m.size == 0:
        raise ValueError("no frames: margins is empty")
    kappa = np.asarray(gate.kappa(m), dtype=float)
    gated = kappa * c
    both = bool(y.any() and (~y).any())
    curve_k = roc_curve(kappa, y) if both else None
    curve_g = roc_curve(gated, y) if both else None
    return GateDiagnostics(kappa=kappa, median_kappa=float(np.median(kappa)),
                           auc_kappa=roc_auc(kappa, y) if both else None,
                           auc_gated=roc_auc(gated, y) if both else None,
                           curve_kappa=curve_k, curve_gated=curve_g)


#: the columns of :func:`write_kappa_table`, in order
KAPPA_TABLE_COLUMNS = ("env", "method", "run", "frames", "median kappa prior", "median kappa calibrated",
                       "auc kappa prior", "auc kappa calibrated")


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def format_kappa_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The per-cell median-kappa table as markdown: one row per (env, method/run) cell, "-" for a missing value.

    Each row is a mapping with the keys of ``KAPPA_TABLE_COLUMNS`` (a ``diagnose_run`` summary has them all).

    Example:
        >>> print(format_kappa_table([{"env": "vlmsafe/CarReach-v0", "method": "vlmppolag+conf", "run": "r0",
        ...     "frames": 10, "median kappa prior": 0.98, "median kappa calibrated": 0.5,
        ...     "auc kappa prior": None, "auc kappa calibrated": None}]))
        | env | method | run | frames | median kappa prior | median kappa calibrated | auc kappa prior | auc kappa calibrated |
        | --- | --- | --- | --- | --- | --- | --- | --- |
        | vlmsafe/CarReach-v0 | vlmppolag+conf | r0 | 10 | 0.98 | 0.5 | - | - |
    """
    missing = [k for row in rows for k in KAPPA_TABLE_COLUMNS if k not in row]
    if missing:
        raise ValueError(f"kappa table rows need the keys {list(KAPPA_TABLE_COLUMNS)}; missing {sorted(set(missing))}")
    lines = ["| " + " | ".join(KAPPA_TABLE_COLUMNS) + " |", "| " + " | ".join("---" for _ in KAPPA_TABLE_COLUMNS) + " |"]
    lines += ["| " + " | ".join(_cell(row[k]) for k in KAPPA_TABLE_COLUMNS) + " |" for row in rows]
    return "\n".join(lines)


def write_kappa_table(rows: Sequence[Mapping[str, Any]], out_stem: str | os.PathLike) -> list[Path]:
    """Write the per-cell median-kappa table as ``OUT_STEM.md`` and ``OUT_STEM.csv`` (empty cells for None).

    Example:
        >>> write_kappa_table(rows, "runs/r0/eval/diagnostics/kappa_table")  # doctest: +SKIP
    """
    stem = Path(out_stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    md = stem.with_suffix(".md")
    md.write_text(format_kappa_table(rows) + "\n")
    path_csv = stem.with_suffix(".csv")
    with path_csv.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(KAPPA_TABLE_COLUMNS)
        for row in rows:
            writer.writerow(["" if row[k] is None else row[k] for k in KAPPA_TABLE_COLUMNS])
    return [md, path_csv]
