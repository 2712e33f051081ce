"""Statistics for the evaluation protocol: bootstrap CIs, exact permutation tests, Welch's t, aggregates.

The paper's protocol (see ``docs/statistics.md``): every trained run is evaluated for one
deterministic episode on each held-out reset seed (10000..10019); per-episode records are reduced
to mean return J_R, mean cost J_C, violation rate (J_C > d) and catastrophe rate (J_C > 4d), each
with a 95 % percentile bootstrap CI of 5,000 resamples; methods are compared over training seeds
with pre-registered one-sided exact permutation tests (floor 1 / C(n1 + n2, n1)) and Welch's t.
Beyond the paper: Holm-adjusted p-values per table (``holm``), run-level CIs from a two-level
bootstrap over runs then episodes (``hierarchical_bootstrap_ci``), and aggregates over envs after
Agarwal et al. 2021 (``iqm``, ``stratified_bootstrap_ci``, ``probability_of_improvement``), and
equivalence against declared margins by two one-sided Welch tests (``tost_welch``).

Everything here is numpy + scipy; nothing imports torch or Stable-Baselines3.

Example:
    >>> from vlmsafe_wrappers.evaluation.statistics import permutation_test
    >>> permutation_test([1.0, 2.0, 3.0], [4.0, 5.0, 6.0], alternative="less").pvalue
    0.05
"""

from __future__ import annotations

from vlmsafe_wrappers.evaluation.statistics._common import (
    DEFAULT_CONFIDENCE,
    DEFAULT_N_RESAMPLES,
)
from vlmsafe_wrappers.evaluation.statistics.aggregate import (
    IntervalEstimate,
    iqm,
    min_max_normalize,
    probability_of_improvement,
    stratified_bootstrap_ci,
)
from vlmsafe_wrappers.evaluation.statistics.bootstrap import (
    bootstrap_ci,
    bootstrap_diff_ci,
)
from vlmsafe_wrappers.evaluation.statistics.equivalence import (
    EquivalenceResult,
    tost_welch,
    tost_welch_from_stats,
)
from vlmsafe_wrappers.evaluation.statistics.hierarchical import (
    hierarchical_bootstrap_ci,
    hierarchical_bootstrap_diff_ci,
    hierarchical_means,
)
from vlmsafe_wrappers.evaluation.statistics.multiple import holm
from vlmsafe_wrappers.evaluation.statistics.pairwise import (
    PairwiseRow,
    PairwiseTable,
    pairwise_table,
)
from vlmsafe_wrappers.evaluation.statistics.permutation import (
    PermutationResult,
    permutation_test,
)
from vlmsafe_wrappers.evaluation.statistics.summary import (
    EvaluationSummary,
    GroupSummary,
    MetricSummary,
    summarize,
    write_summary,
)
from vlmsafe_wrappers.evaluation.statistics.welch import WelchResult, welch_t

__all__ = [
    "DEFAULT_CONFIDENCE",
    "DEFAULT_N_RESAMPLES",
    "EquivalenceResult",
    "EvaluationSummary",
    "GroupSummary",
    "IntervalEstimate",
    "MetricSummary",
    "PairwiseRow",
    "PairwiseTable",
    "PermutationResult",
    "WelchResult",
    "bootstrap_ci",
    "bootstrap_diff_ci",
    "hierarchical_bootstrap_ci",
    "hierarchical_bootstrap_diff_ci",
    "hierarchical_means",
    "holm",
    "iqm",
    "min_max_normalize",
    "pairwise_table",
    "permutation_test",
    "probability_of_improvement",
    "stratified_bootstrap_ci",
    "summarize",
    "tost_welch",
    "tost_welch_from_stats",
    "welch_t",
    "write_summary",
]
