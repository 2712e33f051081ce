"""Tests of vlmsafe_wrappers.evaluation.statistics against scipy and hand computations."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import scipy.stats as st

from vlmsafe_wrappers.evaluation.statistics import (
    bootstrap_ci,
    bootstrap_diff_ci,
    pairwise_table,
    permutation_test,
    summarize,
    welch_t,
    write_summary,
)


def _rng_kw(seed):
    # scipy >= 1.15 names it rng; older versions random_state.
    import inspect

    gen = np.random.default_rng(seed)
    return {"rng": gen} if "rng" in inspect.signature(st.bootstrap).parameters else {"random_state": gen}


def _scipy_ci(data, n_resamples=5000, confidence=0.95, seed=0):
    res = st.bootstrap(
        (np.asarray(data, float),),
        np.mean,
        n_resamples=n_resamples,
        confidence_level=confidence,
        method="percentile",
        **_rng_kw(seed),
    )
    return res.confidence_interval.low, res.confidence_interval.high


def _scipy_diff_ci(a, b, n_resamples=5000, confidence=0.95, seed=0):
    res = st.bootstrap(
        (np.asarray(a, float), np.asarray(b, float)),
        lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis),
        n_resamples=n_resamples,
        confidence_level=confidence,
        method="percentile",
        paired=False,
        vectorized=True,
        **_rng_kw(seed),
    )
    return res.confidence_interval.low, res.confidence_interval.high


def _scipy_perm_p(a, b, alternative):
    return st.permutation_test(
        (np.asarray(a, float), np.asarray(b, float)),
        lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis),
        permutation_type="independent",
        vectorized=True,
        n_resamples=np.inf,
        alternative=alternative,
    ).pvalue


# --------------------------------------------------------------------------- bootstrap_ci


def test_bootstrap_ci_equals_scipy_percentile_bootstrap_with_same_seed():
    x = np.random.default_rng(3).exponential(2.0, size=40)
    for conf, seed in ((0.95, 0), (0.9, 7)):
        lo, hi = bootstrap_ci(x, n_resamples=5000, confidence=conf, seed=seed)
        slo, shi = _scipy_ci(x, 5000, conf, seed)
        assert lo == pytest.approx(slo, rel=1e-12)
        assert hi == pytest.approx(shi, rel=1e-12)


def test_bootstrap_ci_defaults_are_the_papers_5000_resamples_at_95_percent():
    x = np.random.default_rng(4).normal(size=30)
    assert bootstrap_ci(x) == pytest.approx(_scipy_ci(x, 5000, 0.95, 0), rel=1e-12)


def test_bootstrap_ci_half_width_matches_normal_theory_for_large_sample():
    # Percentile bootstrap of the mean ~ mean +- z * s / sqrt(n) (population sd, ddof=0).
    x = np.random.default_rng(5).normal(10.0, 3.0, size=400)
    lo, hi = bootstrap_ci(x, n_resamples=5000, seed=1)
    half = st.norm.ppf(0.975) * x.std(ddof=0) / math.sqrt(x.size)
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.08)
    assert (lo + hi) / 2 == pytest.approx(x.mean(), abs=0.1 * half)


def test_bootstrap_ci_of_boolean_rate_matches_float_version():
    flags = np.array([True] * 13 + [False] * 27)
    assert bootstrap_ci(flags, seed=2) == pytest.approx(_scipy_ci(flags.astype(float), seed=2), rel=1e-12)
    lo, hi = bootstrap_ci(flags, seed=2)
    assert 0.0 <= lo < 13 / 40 < hi <= 1.0


def test_bootstrap_ci_depends_on_seed_and_confidence():
    x = np.random.default_rng(6).normal(size=25)
    assert bootstrap_ci(x, seed=0) == bootstrap_ci(x, seed=0)
    assert bootstrap_ci(x, seed=0) != bootstrap_ci(x, seed=1)
    lo95, hi95 = bootstrap_ci(x, confidence=0.95)
    lo50, hi50 = bootstrap_ci(x, confidence=0.5)
    assert lo95 < lo50 < hi50 < hi95


def test_bootstrap_ci_single_or_constant_value_is_degenerate():
    assert bootstrap_ci([3.5]) == (3.5, 3.5)
    assert bootstrap_ci([0.1, 0.1, 0.1]) == (0.1, 0.1)
    assert bootstrap_ci([False, False]) == (0.0, 0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"values": []}, "empty"),
        ({"values": [1.0, np.nan]}, "NaN"),
        ({"values": [1.0, np.inf]}, "NaN/inf"),
        ({"values": [[1.0, 2.0]]}, "1-D"),
        ({"values": ["a", "b"]}, "numeric"),
        ({"values": [1.0, 2.0], "confidence": 0.0}, "confidence"),
        ({"values": [1.0, 2.0], "confidence": 1.0}, "confidence"),
        ({"values": [1.0, 2.0], "confidence": 95}, "confidence"),
        ({"values": [1.0, 2.0], "n_resamples": 0}, "n_resamples"),
        ({"values": [1.0, 2.0], "n_resamples": 10.5}, "n_resamples"),
    ],
)
def test_bootstrap_ci_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        bootstrap_ci(**kwargs)


# --------------------------------------------------------------------------- bootstrap_diff_ci


def test_bootstrap_diff_ci_equals_scipy_two_sample_bootstrap():
    rng = np.random.default_rng(8)
    a, b = rng.normal(1.0, 1.0, size=30), rng.normal(0.0, 2.0, size=45)
    assert bootstrap_diff_ci(a, b, seed=3) == pytest.approx(_scipy_diff_ci(a, b, seed=3), rel=1e-12)


def test_bootstrap_diff_ci_half_width_matches_normal_theory():
    rng = np.random.default_rng(9)
    a, b = rng.normal(1.0, 1.0, size=300), rng.normal(0.0, 2.0, size=200)
    lo, hi = bootstrap_diff_ci(a, b, seed=0)
    se = math.sqrt(a.var() / a.size + b.var() / b.size)
    assert (hi - lo) / 2 == pytest.approx(st.norm.ppf(0.975) * se, rel=0.08)
    assert lo < a.mean() - b.mean() < hi


def test_bootstrap_diff_ci_percent_points_is_100_times_rate_difference():
    ours = np.array([True] * 26 + [False] * 74)
    base = np.array([True] * 41 + [False] * 59)
    lo, hi = bootstrap_diff_ci(ours, base, percent_points=True, seed=0)
    slo, shi = _scipy_diff_ci(ours.astype(float), base.astype(float), seed=0)
    assert (lo, hi) == pytest.approx((100 * slo, 100 * shi), rel=1e-12)
    assert lo < -15.0 < hi


def test_bootstrap_diff_ci_percent_points_rejects_non_rates():
    with pytest.raises(ValueError, match="rates"):
        bootstrap_diff_ci([0.5, 2.0], [1.0, 0.0], percent_points=True)


def test_bootstrap_diff_ci_single_value_group_is_held_fixed():
    b = np.random.default_rng(10).normal(size=20)
    blo, bhi = _scipy_ci(b, seed=0)
    assert bootstrap_diff_ci([5.0], b) == pytest.approx((5.0 - bhi, 5.0 - blo), rel=1e-12)
    assert bootstrap_diff_ci(b, [5.0]) == pytest.approx((blo - 5.0, bhi - 5.0), rel=1e-12)
    assert bootstrap_diff_ci([2.0], [5.0]) == (-3.0, -3.0)


def test_bootstrap_diff_ci_rejects_empty_group():
    with pytest.raises(ValueError, match="b is empty"):
        bootstrap_diff_ci([1.0, 2.0], [])


# --------------------------------------------------------------------------- permutation_test


@pytest.mark.parametrize("n1, n2", [(3, 3), (5, 3), (4, 6), (2, 7)])
@pytest.mark.parametrize("alternative", ["less", "greater", "two-sided"])
def test_exact_permutation_matches_scipy_on_continuous_data(n1, n2, alternative):
    rng = np.random.default_rng(100 * n1 + n2)
    a, b = rng.normal(0.0, 1.0, n1), rng.normal(0.5, 1.0, n2)
    r = permutation_test(a, b, alternative=alternative)
    assert r.exact and r.n_partitions == math.comb(n1 + n2, n1)
    assert r.alternative == alternative
    assert r.statistic == pytest.approx(a.mean() - b.mean())
    assert r.pvalue == pytest.approx(_scipy_perm_p(a, b, alternative), abs=1e-12)


@pytest.mark.parametrize("alternative", ["less", "greater", "two-sided"])
def test_exact_permutation_matches_scipy_with_ties(alternative):
    a, b = [0, 0, 1, 2, 2], [0, 1, 1, 2]
    assert permutation_test(a, b, alternative).pvalue == pytest.approx(_scipy_perm_p(a, b, alternative), abs=1e-12)


def test_exact_permutation_ties_by_hand():
    # pooled {0,0,0,1,1,1}; the 20 splits put k ones in a with multiplicity C(3,k) C(3,3-k):
    # k = 0, 1, 2, 3 -> 1, 9, 9, 1. Observed k = 1.
    r_less = permutation_test([0, 0, 1], [0, 1, 1], "less")
    r_greater = permutation_test([0, 0, 1], [0, 1, 1], "greater")
    assert r_less.pvalue == pytest.approx(10 / 20)
    assert r_greater.pvalue == pytest.approx(19 / 20)


def test_exact_permutation_float_rounding_ties_match_integer_data():
    # 0.1 + 0.2 != 0.3 in floating point; the tests on x/10 must equal those on integers x.
    ai, bi = [1, 2, 3, 6], [3, 2, 1, 4, 5]
    af, bf = [v / 10 for v in ai], [v / 10 for v in bi]
    for alt in ("less", "greater", "two-sided"):
        assert permutation_test(af, bf, alt).pvalue == pytest.approx(_scipy_perm_p(ai, bi, alt), abs=1e-12)


def test_permutation_floor_is_one_over_binomial_3_vs_3():
    r = permutation_test([10.0, 11.0, 12.0], [20.0, 21.0, 22.0], alternative="less")
    assert r.pvalue == pytest.approx(0.05)
    assert r.floor == pytest.approx(1 / 20)
    assert permutation_test([10.0, 11.0, 12.0], [20.0, 21.0, 22.0], "greater").pvalue == pytest.approx(1.0)
    assert permutation_test([10.0, 11.0, 12.0], [20.0, 21.0, 22.0], "two-sided").pvalue == pytest.approx(0.1)


def test_permutation_floor_is_one_over_56_for_5_vs_3():
    r = permutation_test([20.0, 22.0, 23.0, 21.0, 25.0], [40.0, 41.0, 39.0], alternative="less")
    assert r.n_partitions == 56
    assert r.pvalue == pytest.approx(1 / 56)
    assert round(r.pvalue, 4) == 0.0179  # the paper's table


def test_permutation_monte_carlo_above_max_exact_is_seeded_and_close_to_exact():
    rng = np.random.default_rng(11)
    a, b = rng.normal(0.0, 1.0, 8), rng.normal(0.6, 1.0, 8)  # C(16, 8) = 12870 partitions
    exact_p = _scipy_perm_p(a, b, "less")
    r = permutation_test(a, b, "less", max_exact=1000, n_resamples=20000, seed=4)
    assert not r.exact and r.n_partitions == 20000
    assert r.pvalue == pytest.approx(exact_p, abs=0.015)
    assert r == permutation_test(a, b, "less", max_exact=1000, n_resamples=20000, seed=4)
    assert r.pvalue != permutation_test(a, b, "less", max_exact=1000, n_resamples=20000, seed=5).pvalue


def test_permutation_monte_carlo_never_reports_zero():
    # 12 vs 12 perfectly separated: C(24, 12) ~ 2.7e6, so 999 draws almost surely miss the
    # observed split and p = (0 + 1) / (999 + 1).
    r = permutation_test(np.arange(12.0), np.arange(12.0) + 100, "less", max_exact=1000, n_resamples=999)
    assert not r.exact
    assert r.pvalue == pytest.approx(1 / 1000)
    assert r.floor == pytest.approx(1 / 1000)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"a": [1.0], "b": [2.0], "alternative": "smaller"}, "alternative"),
        ({"a": [], "b": [2.0]}, "empty"),
        ({"a": [1.0, np.nan], "b": [2.0]}, "NaN"),
        ({"a": [1.0], "b": [2.0], "max_exact": 0}, "max_exact"),
        ({"a": [1.0], "b": [2.0], "n_resamples": 0}, "n_resamples"),
    ],
)
def test_permutation_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        permutation_test(**kwargs)


# --------------------------------------------------------------------------- welch_t


@pytest.mark.parametrize("alternative", ["less", "greater", "two-sided"])
def test_welch_matches_scipy_and_hand_degrees_of_freedom(alternative):
    a, b = np.array([22.5, 19.0, 25.1, 23.3]), np.array([40.2, 35.0, 44.9])
    r = welch_t(a, b, alternative=alternative)
    ref = st.ttest_ind(a, b, equal_var=False, alternative=alternative)
    assert r.statistic == pytest.approx(ref.statistic)
    assert r.pvalue == pytest.approx(ref.pvalue)
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    assert r.statistic == pytest.approx((a.mean() - b.mean()) / math.sqrt(va + vb))
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    assert r.df == pytest.approx(df)


def test_welch_rejects_undefined_cases():
    with pytest.raises(ValueError, match="at least 2"):
        welch_t([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="constant"):
        welch_t([0.0, 0.0], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="alternative"):
        welch_t([0.0, 1.0], [1.0, 2.0], alternative="lower")


# --------------------------------------------------------------------------- pairwise_table


def test_pairwise_table_rows_agree_with_independent_scipy_calls():
    groups = {
        "VLMPPOLag+Conf": [22.1, 20.5, 24.0, 23.3, 22.7],
        "VLMPPOLag": [40.1, 38.0, 42.5],
        "PPOLag": [41.0, 39.5, 45.0],
    }
    t = pairwise_table(groups, "J_C", alternative="less", seed=2)
    assert [(r.method_a, r.method_b) for r in t.rows] == [
        ("VLMPPOLag+Conf", "VLMPPOLag"),
        ("VLMPPOLag+Conf", "PPOLag"),
        ("VLMPPOLag", "PPOLag"),
    ]
    for r in t.rows:
        a, b = np.array(groups[r.method_a]), np.array(groups[r.method_b])
        assert (r.n_a, r.n_b) == (a.size, b.size)
        assert r.mean_diff == pytest.approx(a.mean() - b.mean())
        assert (r.ci_low, r.ci_high) == pytest.approx(_scipy_diff_ci(a, b, seed=2), rel=1e-12)
        assert r.perm_p == pytest.approx(_scipy_perm_p(a, b, "less"), abs=1e-12)
        assert r.perm_floor == pytest.approx(1 / math.comb(a.size + b.size, a.size))
        ref = st.ttest_ind(a, b, equal_var=False, alternative="less")
        assert (r.welch_t, r.welch_p) == pytest.approx((ref.statistic, ref.pvalue))
    assert t.rows[0].perm_p == pytest.approx(1 / 56)


def test_pairwise_table_markdown_marks_floor_and_lists_every_pair():
    t = pairwise_table({"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0], "C": [2.0, 5.0, 1.0]}, "J_C", "less")
    md = t.to_markdown().splitlines()
    assert len(md) == 2 + 3
    assert "| A | B |" in md[2] and "**0.05**" in md[2] and "1/20" in md[2]
    assert "**" not in md[3]  # A vs C is not perfectly separated


def test_pairwise_table_explicit_pairs_and_welch_note_for_constant_groups():
    t = pairwise_table({"A": [0.0, 0.0, 0.0], "B": [0.0, 0.0, 0.0], "C": [1.0, 2.0, 3.0]}, "J_C", "less",
                       pairs=[("C", "A"), ("A", "B")])
    assert [(r.method_a, r.method_b) for r in t.rows] == [("C", "A"), ("A", "B")]
    assert not math.isnan(t.rows[0].welch_p) and t.rows[0].note == ""
    assert math.isnan(t.rows[1].welch_p) and "constant" in t.rows[1].note
    assert t.rows[1].perm_p == pytest.approx(1.0)  # all 20 splits tie with the observed 0


def test_pairwise_table_csv_round_trip(tmp_path):
    t = pairwise_table({"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0]}, "J_R", "less")
    with open(t.to_csv(tmp_path / "pairs.csv")) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1 and rows[0]["method_a"] == "A" and float(rows[0]["perm_p"]) == pytest.approx(0.05)


def test_pairwise_table_rejects_bad_pairs():
    g = {"A": [1.0, 2.0], "B": [3.0, 4.0]}
    with pytest.raises(ValueError, match="not in groups"):
        pairwise_table(g, "J_C", pairs=[("A", "Z")])
    with pytest.raises(ValueError, match="itself"):
        pairwise_table(g, "J_C", pairs=[("A", "A")])
    with pytest.raises(ValueError, match="at least 2"):
        pairwise_table({"A": [1.0]}, "J_C")


# --------------------------------------------------------------------------- summarize


def _records(d=25.0):
    rng = np.random.default_rng(12)
    recs = []
    for run in (42, 123, 456):
        for seed in range(10000, 10020):
            c = float(rng.choice([0.0, 10.0, 30.0, 120.0]))
            recs.append({"return": float(rng.normal(100, 10)), "cost": c, "violation": c > d,
                         "catastrophe": c > 4 * d, "run": run, "seed": seed})
    return recs


def test_summarize_means_rates_and_cis_per_run_and_pooled():
    recs = _records()
    s = summarize(recs, cost_limit=25.0)
    assert list(s.per_run) == ["42", "123", "456"]
    for label, idx in [("42", slice(0, 20)), ("123", slice(20, 40)), ("pooled", slice(0, 60))]:
        g = s.pooled if label == "pooled" else s.per_run[label]
        sub = recs[idx]
        ret = np.array([r["return"] for r in sub])
        cost = np.array([r["cost"] for r in sub])
        viol = np.array([r["cost"] > 25.0 for r in sub])
        cat = np.array([r["cost"] > 100.0 for r in sub])
        assert g.n_episodes == len(sub)
        for name, col in (("J_R", ret), ("J_C", cost), ("violation_rate", viol), ("catastrophe_rate", cat)):
            m = g[name]
            assert m.mean == pytest.approx(col.mean()) and m.n == len(sub)
            assert (m.ci_low, m.ci_high) == pytest.approx(_scipy_ci(col.astype(float), 5000, 0.95, 0), rel=1e-12)


def test_summarize_without_run_has_only_pooled():
    recs = [{k: v for k, v in r.items() if k != "run"} for r in _records()[:5]]
    s = summarize(recs, n_resamples=100)
    assert s.per_run == {} and s.pooled.n_episodes == 5


@pytest.mark.parametrize(
    "mutate, kwargs, match",
    [
        (lambda r: r[0].pop("cost"), {}, "lacks"),
        (lambda r: r[0].pop("run"), {}, "run"),
        (lambda r: r[0].update(violation=0.5), {}, "bool"),
        (lambda r: r[0].update(cost=-1.0, violation=False, catastrophe=False), {}, ">= 0"),
        (lambda r: r[0].update(cost=float("nan")), {}, "finite"),
        (lambda r: r[0].update(cost=150.0, violation=False, catastrophe=True), {}, "implies"),
        (lambda r: r[0].update(cost=30.0, violation=False, catastrophe=False), {"cost_limit": 25.0}, "another budget"),
        (lambda r: r[0].update(run="pooled"), {}, "pooled"),
    ],
)
def test_summarize_rejects_bad_records(mutate, kwargs, match):
    recs = _records()[:6]
    mutate(recs)
    with pytest.raises(ValueError, match=match):
        summarize(recs, n_resamples=50, **kwargs)


def test_summarize_rejects_empty():
    with pytest.raises(ValueError, match="no records"):
        summarize([])


def test_write_summary_csv_and_json_hold_the_numbers(tmp_path):
    recs = _records()
    s = summarize(recs, n_resamples=500)
    csv_path, json_path = write_summary(s, tmp_path / "sub" / "eval")
    with open(csv_path) as fh:
        rows = list(csv.DictReader(fh))
    assert [r["group"] for r in rows] == ["42", "123", "456", "pooled"]
    pooled_cost = np.mean([r["cost"] for r in recs])
    assert float(rows[-1]["J_C_mean"]) == pytest.approx(pooled_cost)
    assert int(rows[0]["n_episodes"]) == 20
    data = json.loads(json_path.read_text())
    assert data["n_resamples"] == 500 and data["confidence"] == 0.95
    assert data["pooled"]["metrics"]["catastrophe_rate"]["mean"] == pytest.approx(
        np.mean([r["cost"] > 100 for r in recs]))
    assert set(data["per_run"]) == {"42", "123", "456"}
    with pytest.raises(ValueError, match="without extension"):
        write_summary(s, tmp_path / "eval.json")


# --------------------------------------------------------------------------- Holm


def test_holm_matches_a_hand_computation():
    from vlmsafe_wrappers.evaluation.statistics import holm

    # Sorted: 0.005 x 4 = 0.02, 0.01 x 3 = 0.03, 0.03 x 2 = 0.06, 0.04 x 1 = 0.04 -> kept at 0.06 (step-down).
    assert holm([0.01, 0.04, 0.03, 0.005]).tolist() == pytest.approx([0.03, 0.06, 0.06, 0.02])
    # Capped at 1; a NaN (a test that could not run) stays NaN and is not counted in m (m = 2 here).
    out = holm([0.6, float("nan"), 0.2])
    assert out[0] == pytest.approx(0.6) and math.isnan(out[1]) and out[2] == pytest.approx(0.4)
    assert holm([0.5, 0.7, 0.9]).tolist() == pytest.approx([1.0, 1.0, 1.0])
    assert holm([0.04]).tolist() == [0.04] and holm([]).tolist() == []
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        holm([0.5, 1.5])


def test_pairwise_table_holm_columns_adjust_over_the_tables_rows():
    from vlmsafe_wrappers.evaluation.statistics import holm

    groups = {"A": [1.0, 2.0, 3.0], "B": [4.0, 5.0, 6.0], "C": [2.0, 5.0, 1.0], "D": [0.0, 0.0, 0.0]}
    t = pairwise_table(groups, "J_C", "less")
    perm = [r.perm_p for r in t.rows]
    m = len(perm)
    order = np.argsort(perm, kind="stable")
    by_hand = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):  # (m - rank) p_(rank), never below the one before
        running = max(running, min(1.0, (m - rank) * perm[i]))
        by_hand[i] = running
    assert [r.perm_p_holm for r in t.rows] == pytest.approx(by_hand.tolist())
    welch = [r.welch_p for r in t.rows]
    assert np.allclose([r.welch_p_holm for r in t.rows], holm(welch), equal_nan=True)
    md = t.to_markdown().splitlines()
    assert "| perm p (less) | Holm p | floor |" in md[0] and md[0].endswith("| Welch p | Welch Holm p |")
    assert all(line.count("|") == md[0].count("|") for line in md)
    assert f"| {by_hand[0]:.4g} |" in md[2]  # the A vs B row: its Holm p beside the raw one, not bold
    assert "perm_p_holm" in t.to_dicts()[0]


# --------------------------------------------------------------------------- the two-level bootstrap


def test_hierarchical_bootstrap_with_one_episode_per_run_is_the_bootstrap_over_runs():
    from vlmsafe_wrappers.evaluation.statistics import hierarchical_bootstrap_ci

    runs = np.random.default_rng(4).normal(20.0, 5.0, size=6)
    low, high = hierarchical_bootstrap_ci([[x] for x in runs], n_resamples=3000, seed=7)
    # By hand: the run indices are the generator's first draw; one episode per run leaves nothing else to vary.
    which = np.random.default_rng(7).integers(0, 6, size=(3000, 6))
    assert (low, high) == pytest.approx(tuple(np.percentile(runs[which].mean(axis=1), [2.5, 97.5])), rel=1e-12)
    # ... and it is a percentile bootstrap of the runs' values, as scipy's (a different stream, so to resampling noise).
    slo, shi = _scipy_ci(runs, 3000, 0.95, 7)
    assert low == pytest.approx(slo, abs=0.6) and high == pytest.approx(shi, abs=0.6)


def test_pooled_ci_is_narrower_than_the_hierarchical_one_when_a_runs_episodes_agree():
    from vlmsafe_wrappers.evaluation.statistics import hierarchical_bootstrap_ci

    levels = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    runs = [[x] * 20 for x in levels]  # 5 runs x 20 identical episodes: all the spread is between runs
    low, high = hierarchical_bootstrap_ci(runs, n_resamples=2000, seed=0)
    plo, phi = bootstrap_ci(np.concatenate(runs), n_resamples=2000, seed=0)
    assert phi - plo < 0.6 * (high - low)
    # Within-run resampling changes nothing here: it is the bootstrap over the 5 runs.
    which = np.random.default_rng(0).integers(0, 5, size=(2000, 5))
    assert (low, high) == pytest.approx(tuple(np.percentile(levels[which].mean(axis=1), [2.5, 97.5])))


def test_hierarchical_bootstrap_is_seeded_and_resamples_both_levels():
    from vlmsafe_wrappers.evaluation.statistics import (
        hierarchical_bootstrap_ci,
        hierarchical_bootstrap_diff_ci,
        hierarchical_means,
    )

    rng = np.random.default_rng(1)
    runs = [rng.normal(mu, 3.0, size=n) for mu, n in ((10, 20), (14, 12), (9, 20), (12, 5))]  # unequal lengths
    a = hierarchical_bootstrap_ci(runs, n_resamples=1000, seed=3)
    assert a == hierarchical_bootstrap_ci(runs, n_resamples=1000, seed=3)
    assert a != hierarchical_bootstrap_ci(runs, n_resamples=1000, seed=4)
    pooled_mean = np.concatenate(runs).mean()
    assert a[0] < pooled_mean < a[1]
    # One run: only its episodes vary, and its mean is the point of the distribution.
    one = hierarchical_means([runs[0]], n_resamples=4000, seed=0)
    assert one.mean() == pytest.approx(runs[0].mean(), abs=0.15) and one.std() == pytest.approx(
        runs[0].std() / np.sqrt(runs[0].size), rel=0.1)
    # A resample's value is the mean over every episode drawn. By hand, runs [0, 2] and [10]: two [0, 2] draws give
    # 4 episodes of 0 or 2; one of each, 2 episodes of 0 or 2 and the 10, over 3; two [10] draws, 10.
    means = hierarchical_means([[0.0, 2.0], [10.0]], n_resamples=3000, seed=0)
    expected = {0.0, 0.5, 1.0, 1.5, 2.0, 10 / 3, 4.0, 14 / 3, 10.0}
    assert set(np.round(means, 6).tolist()) == {round(v, 6) for v in expected}
    assert hierarchical_bootstrap_ci([[3.0, 3.0], [3.0]]) == (3.0, 3.0)
    # The difference of two methods' runs, in pp for rates.
    ours = [[True] * 2 + [False] * 18, [False] * 20, [True] + [False] * 19]
    base = [[True] * 8 + [False] * 12, [True] * 5 + [False] * 15, [True] * 9 + [False] * 11]
    lo, hi = hierarchical_bootstrap_diff_ci(ours, base, n_resamples=2000, percent_points=True)
    assert lo < 100 * (np.mean(ours) - np.mean(base)) < hi < 0
    with pytest.raises(ValueError, match="rates"):
        hierarchical_bootstrap_diff_ci([[0.5, 2.0]], [[1.0]], percent_points=True)
    with pytest.raises(ValueError, match="no runs"):
        hierarchical_bootstrap_ci([])
    with pytest.raises(ValueError, match="empty"):
        hierarchical_bootstrap_ci([[1.0], []])


# --------------------------------------------------------------------------- aggregates (Agarwal et al. 2021)


def test_iqm_and_its_stratified_bootstrap_by_hand():
    from vlmsafe_wrappers.evaluation.statistics import iqm, stratified_bootstrap_ci

    # 8 values: 2 cut from each end, the mean of the middle 4.
    assert float(iqm([8.0, 1.0, 100.0, 3.0, 5.0, 4.0, 6.0, 2.0])) == pytest.approx((3 + 4 + 5 + 6) / 4)
    assert float(iqm([1.0, 2.0, 9.0])) == pytest.approx(4.0)  # under 4 values nothing is cut: the mean
    scores = {"L0": np.array([0.1, 0.5, 0.9, 0.4]), "L2": np.array([0.2, 0.3, 0.8])}
    est = stratified_bootstrap_ci(scores, n_resamples=500, seed=2)
    pooled = np.concatenate(list(scores.values()))
    assert est.value == pytest.approx(float(st.trim_mean(pooled, 0.25)))
    assert (est.n_tasks, est.n_runs) == (2, 7)
    # By hand: each env's runs resampled within it (L0's indices, then L2's), the IQM of the concatenation.
    gen = np.random.default_rng(2)
    boot = np.concatenate([x[gen.integers(0, x.size, size=(500, x.size))] for x in scores.values()], axis=1)
    stats_ = [st.trim_mean(row, 0.25) for row in boot]
    assert (est.ci_low, est.ci_high) == pytest.approx(tuple(np.percentile(stats_, [2.5, 97.5])))
    # Every env with one run: nothing to resample, the interval is the point.
    fixed = stratified_bootstrap_ci({"a": [0.3], "b": [0.7]}, n_resamples=200)
    assert fixed.ci_low == fixed.value == fixed.ci_high == pytest.approx(0.5)


def test_probability_of_improvement_by_hand():
    from vlmsafe_wrappers.evaluation.statistics import probability_of_improvement

    x = {"a": [1.0, 3.0], "b": [5.0]}
    y = {"a": [2.0, 2.0], "b": [5.0, 4.0], "only-y": [0.0]}
    # env a: (1 > 2) no twice, (3 > 2) yes twice: 2/4; env b: 5 = 5 counts 1/2, 5 > 4: (0.5 + 1) / 2; mean 0.625.
    est = probability_of_improvement(x, y, n_resamples=400, seed=5)
    assert est.value == pytest.approx((0.5 + 0.75) / 2) and est.n_tasks == 2
    assert 0.0 <= est.ci_low <= est.value <= est.ci_high <= 1.0
    # A cost: lower is the improvement. a: 1 < 2 twice: 2/4; b: a tie and a loss: 0.25.
    assert probability_of_improvement(x, y, higher_is_better=False).value == pytest.approx((0.5 + 0.25) / 2)
    # The bootstrap by hand: per env, X's runs then Y's, each resampled on its own.
    gen = np.random.default_rng(5)
    per_env = []
    for env in ("a", "b"):
        xa, ya = np.array(x[env]), np.array(y[env])
        rx = xa[gen.integers(0, xa.size, size=(400, xa.size))]
        ry = ya[gen.integers(0, ya.size, size=(400, ya.size))]
        per_env.append([np.mean(rx[i][:, None] > ry[i][None, :]) + 0.5 * np.mean(rx[i][:, None] == ry[i][None, :])
                        for i in range(400)])
    assert (est.ci_low, est.ci_high) == pytest.approx(tuple(np.percentile(np.mean(per_env, axis=0), [2.5, 97.5])))
    with pytest.raises(ValueError, match="share no task"):
        probability_of_improvement({"a": [1.0]}, {"b": [1.0]})


def test_min_max_normalisation_is_per_env_over_every_method():
    from vlmsafe_wrappers.evaluation.statistics import min_max_normalize

    out = min_max_normalize({"L0": {"a": [10.0, 30.0], "b": [20.0, 50.0]}, "L2": {"a": [1000.0], "b": [3000.0]},
                             "flat": {"a": [4.0], "b": [4.0]}})
    assert out["L0"]["a"].tolist() == pytest.approx([0.0, 0.5]) and out["L0"]["b"].tolist() == pytest.approx([0.25, 1.0])
    assert out["L2"]["a"].tolist() == [0.0] and out["L2"]["b"].tolist() == [1.0]
    assert out["flat"]["a"].tolist() == [0.5]  # no scale: no method better than another
