"""Evaluation: held-out seeds, statistics over episodes, and danger-signal diagnostics."""

from vlmsafe_wrappers.evaluation.seeds import (
    DEFAULT_EVAL_SEEDS,
    DEFAULT_TRAIN_SEEDS,
    AliasReport,
    HeldOutSeeds,
    find_aliases,
    fingerprint,
)

__all__ = ["DEFAULT_EVAL_SEEDS", "DEFAULT_TRAIN_SEEDS", "AliasReport", "HeldOutSeeds", "find_aliases", "fingerprint"]
