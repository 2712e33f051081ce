"""Diagnostics of a danger signal (VLM cost, gate kappa, ...) against the environment's cost.

Is the VLM a danger predictor at all (ROC AUC, precision-recall over per-frame labels
``cost > 0``)? Does it warn *before* the cost (lead time per cost onset)? Does collision
probability rise with it (Spearman over binned ``vlm_cost``)? And the recording that feeds these:
per-step arrays of one episode (:class:`Trajectory`, :class:`TrajectoryRecorder`,
:func:`record_episode`).

Everything here is numpy + scipy; nothing imports torch or Stable-Baselines3. Scores are
oriented so that *higher means more dangerous*; negate a signal that points the other way
(e.g. pass ``-margin``).

Example:
    >>> from vlmsafe_wrappers.evaluation.diagnostics import roc_auc
    >>> roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1])
    0.75
"""

from __future__ import annotations

from vlmsafe_wrappers.evaluation.diagnostics._common import VLM_KEYS
from vlmsafe_wrappers.evaluation.diagnostics.gates import (
    KAPPA_TABLE_COLUMNS,
    GateDiagnostics,
    format_kappa_table,
    gate_diagnostics,
    write_kappa_table,
)
from vlmsafe_wrappers.evaluation.diagnostics.lead_time import (
    LeadTimeResult,
    OnsetLead,
    cost_onsets,
    lead_times,
)
from vlmsafe_wrappers.evaluation.diagnostics.roc import (
    PrecisionRecallCurve,
    RocCurve,
    precision_recall_curve,
    roc_auc,
    roc_curve,
)
from vlmsafe_wrappers.evaluation.diagnostics.spearman import (
    BinnedCollisionTable,
    SpearmanBinnedResult,
    spearman_binned,
)
from vlmsafe_wrappers.evaluation.diagnostics.trajectories import (
    Trajectory,
    TrajectoryRecorder,
    record_episode,
)

__all__ = [
    "KAPPA_TABLE_COLUMNS",
    "VLM_KEYS",
    "GateDiagnostics",
    "BinnedCollisionTable",
    "LeadTimeResult",
    "OnsetLead",
    "PrecisionRecallCurve",
    "RocCurve",
    "SpearmanBinnedResult",
    "Trajectory",
    "TrajectoryRecorder",
    "cost_onsets",
    "format_kappa_table",
    "gate_diagnostics",
    "lead_times",
    "precision_recall_curve",
    "record_episode",
    "roc_auc",
    "roc_curve",
    "spearman_binned",
    "write_kappa_table",
]
