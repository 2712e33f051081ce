"""Evaluation: held-out seeds, episodes on them, statistics, danger-signal diagnostics, figures.

The seed pools load eagerly (they are light); the rest (scipy, matplotlib) on first access.
"""

from __future__ import annotations

import importlib
from typing import Any

from vlmsafe_wrappers.wrappers.held_out_seeds import (
    DEFAULT_EVAL_SEEDS,
    DEFAULT_TRAIN_SEEDS,
    AliasReport,
    HeldOutSeeds,
    find_aliases,
    fingerprint,
)

_LAZY = {
    "evaluate": "evaluate",
    "bootstrap_ci": "statistics",
    "bootstrap_diff_ci": "statistics",
    "permutation_test": "statistics",
    "welch_t": "statistics",
    "pairwise_table": "statistics",
    "summarize": "statistics",
    "write_summary": "statistics",
    "roc_auc": "diagnostics",
    "roc_curve": "diagnostics",
    "precision_recall_curve": "diagnostics",
    "lead_times": "diagnostics",
    "spearman_binned": "diagnostics",
    "Trajectory": "diagnostics",
    "TrajectoryRecorder": "diagnostics",
    "record_episode": "diagnostics",
    "write_episode_video": "video",
}

#: the subpackages and modules reachable as attributes (loaded on first use: they import scipy, matplotlib)
_SUBMODULES = ("plots", "statistics", "diagnostics", "video", "probe")

__all__ = ["DEFAULT_EVAL_SEEDS", "DEFAULT_TRAIN_SEEDS", "AliasReport", "HeldOutSeeds", "find_aliases", "fingerprint",
           *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(f"vlmsafe_wrappers.evaluation.{_LAZY[name]}"), name)
    if name in _SUBMODULES:  # vw.evaluation.statistics.summarize, as the docs write it, without an import line
        return importlib.import_module(f"vlmsafe_wrappers.evaluation.{name}")
    raise AttributeError(f"module 'vlmsafe_wrappers.evaluation' has no attribute {name!r}")
