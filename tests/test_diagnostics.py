"""Tests of vlmsafe_wrappers.evaluation.diagnostics against scipy and hand computations."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import scipy.stats as st

from vlmsafe_wrappers.evaluation.diagnostics import (
    Trajectory,
    TrajectoryRecorder,
    cost_onsets,
    lead_times,
    precision_recall_curve,
    record_episode,
    roc_auc,
    roc_curve,
    spearman_binned,
)


def _tied_scores(seed=0, n=300):
    rng = np.random.default_rng(seed)
    labels = rng.uniform(size=n) < 0.3
    scores = np.round(rng.normal(size=n) + 0.8 * labels, 1)  # rounding creates many ties
    return scores, labels


# --------------------------------------------------------------------------- ROC AUC


def test_roc_auc_equals_mann_whitney_u_over_n1_n0():
    scores, labels = _tied_scores()
    u = st.mannwhitneyu(scores[labels], scores[~labels], alternative="two-sided").statistic
    assert roc_auc(scores, labels) == pytest.approx(u / (labels.sum() * (~labels).sum()), rel=1e-12)


def test_roc_auc_equals_brute_force_pair_count_with_half_ties():
    scores, labels = _tied_scores(seed=1, n=120)
    pos, neg = scores[labels], scores[~labels]
    wins = (pos[:, None] > neg[None, :]).sum() + 0.5 * (pos[:, None] == neg[None, :]).sum()
    assert roc_auc(scores, labels) == pytest.approx(wins / (pos.size * neg.size), rel=1e-12)


def test_roc_auc_hand_cases():
    assert roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == pytest.approx(0.75)
    assert roc_auc([1.0, 2.0], [False, True]) == 1.0
    assert roc_auc([1.0, 2.0], [True, False]) == 0.0
    assert roc_auc([5.0, 5.0, 5.0], [True, False, False]) == 0.5  # a saturated gate is chance


@pytest.mark.parametrize(
    "scores, labels, match",
    [
        ([0.1, 0.2], [True, True], "both classes"),
        ([0.1, 0.2], [0, 0], "both classes"),
        ([0.1, 0.2], [0, 2], "boolean or 0/1"),
        ([0.1, 0.2, 0.3], [0, 1], "align"),
        ([0.1, np.nan], [0, 1], "NaN"),
        ([], [], "empty"),
    ],
)
def test_roc_auc_rejects_bad_input(scores, labels, match):
    with pytest.raises(ValueError, match=match):
        roc_auc(scores, labels)


# --------------------------------------------------------------------------- ROC / PR curves


def test_roc_curve_hand_case():
    c = roc_curve([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1])
    np.testing.assert_array_equal(c.thresholds, [np.inf, 0.8, 0.4, 0.35, 0.1])
    np.testing.assert_allclose(c.fpr, [0.0, 0.0, 0.5, 0.5, 1.0])
    np.testing.assert_allclose(c.tpr, [0.0, 0.5, 0.5, 1.0, 1.0])


def test_roc_curve_tied_scores_make_one_diagonal_point():
    c = roc_curve([0.5, 0.5, 0.9], [1, 0, 1])
    np.testing.assert_array_equal(c.thresholds, [np.inf, 0.9, 0.5])
    np.testing.assert_allclose(c.fpr, [0.0, 0.0, 1.0])
    np.testing.assert_allclose(c.tpr, [0.0, 0.5, 1.0])


def test_roc_curve_points_equal_direct_thresholding_and_area_equals_auc():
    scores, labels = _tied_scores(seed=2)
    c = roc_curve(scores, labels)
    for t, fpr, tpr in zip(c.thresholds[1:], c.fpr[1:], c.tpr[1:]):
        flagged = scores >= t
        assert tpr == pytest.approx(flagged[labels].mean())
        assert fpr == pytest.approx(flagged[~labels].mean())
    trapezoid = np.trapezoid if hasattr(np, "trapezoid") else np.trapz  # numpy < 2
    assert trapezoid(c.tpr, c.fpr) == pytest.approx(roc_auc(scores, labels), rel=1e-12)
    assert c.auc == pytest.approx(roc_auc(scores, labels), rel=1e-12)


def test_precision_recall_hand_case_and_average_precision():
    c = precision_recall_curve([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1])
    np.testing.assert_array_equal(c.thresholds, [0.8, 0.4, 0.35, 0.1])
    np.testing.assert_allclose(c.precision, [1.0, 1 / 2, 2 / 3, 1 / 2])
    np.testing.assert_allclose(c.recall, [0.5, 0.5, 1.0, 1.0])
    assert c.prevalence == 0.5
    # AP = 0.5 * 1 + 0 * 1/2 + 0.5 * 2/3 + 0 * 1/2
    assert c.average_precision == pytest.approx(0.5 + 0.5 * 2 / 3)


def test_precision_recall_points_equal_direct_thresholding():
    scores, labels = _tied_scores(seed=3)
    c = precision_recall_curve(scores, labels)
    for t, p, r in zip(c.thresholds, c.precision, c.recall):
        flagged = scores >= t
        assert p == pytest.approx(labels[flagged].mean())
        assert r == pytest.approx(flagged[labels].mean())


def test_precision_recall_needs_a_positive():
    with pytest.raises(ValueError, match="positive"):
        precision_recall_curve([0.1, 0.2], [0, 0])
    np.testing.assert_allclose(precision_recall_curve([0.1, 0.2], [1, 1]).precision, [1.0, 1.0])


# --------------------------------------------------------------------------- lead time


def test_cost_onsets_hand_case():
    np.testing.assert_array_equal(cost_onsets([1, 1, 0, 0, 2, 0, 3, 3, 0]), [0, 4, 6])
    assert cost_onsets([0, 0, 0]).size == 0
    with pytest.raises(ValueError, match=">= 0"):
        cost_onsets([0, -1])


def _trace(n, up, onset_steps):
    sig = np.zeros(n)
    sig[list(up)] = 1.0
    cost = np.zeros(n)
    cost[list(onset_steps)] = 1.0
    return sig, cost


def test_lead_time_signal_up_three_steps_before_onset():
    sig, cost = _trace(12, range(5, 9), [8])
    r = lead_times(sig, cost, threshold=0.5)
    assert r.lead_times.tolist() == [3] and r.n_missed == 0 and r.median == 3.0
    assert r.onsets[0].step == 8 and not r.onsets[0].censored


def test_lead_time_zero_when_signal_rises_on_onset_and_missed_is_not_zero():
    sig, cost = _trace(10, [4], [4, 8])  # onset 4: signal on the onset step; onset 8: never
    r = lead_times(sig, cost, threshold=0.5)
    assert [o.lead for o in r.onsets] == [0, None]
    assert r.lead_times.tolist() == [0] and r.n_missed == 1 and r.n_onsets == 2
    assert r.detection_rate == 0.5


def test_lead_time_all_missed_has_no_median():
    sig, cost = _trace(10, [], [6])
    r = lead_times(sig, cost, threshold=0.5)
    assert r.lead_times.size == 0 and r.n_missed == 1 and r.median is None


def test_lead_time_run_may_end_just_before_onset():
    sig, cost = _trace(10, [3, 4, 5], [6])  # signal drops on the contact step 6
    assert lead_times(sig, cost, 0.5).lead_times.tolist() == [3]
    sig, cost = _trace(10, [3, 4], [6])  # ended two steps before: no warning at the onset
    assert lead_times(sig, cost, 0.5).n_missed == 1
    assert lead_times(sig, cost, 0.5, method="first_crossing").lead_times.tolist() == [3]


def test_lead_time_run_versus_first_crossing_with_a_gap():
    sig, cost = _trace(12, [5, 6, 8, 9, 10], [10])
    assert lead_times(sig, cost, 0.5, method="run").lead_times.tolist() == [2]
    assert lead_times(sig, cost, 0.5, method="first_crossing").lead_times.tolist() == [5]


def test_lead_time_threshold_is_inclusive():
    sig = np.array([0.0, 0.5, 0.5, 0.49])
    cost = np.array([0.0, 0.0, 1.0, 1.0])
    assert lead_times(sig, cost, threshold=0.5).lead_times.tolist() == [1]


def test_lead_time_window_limits_and_censors():
    sig, cost = _trace(40, range(0, 31), [30])
    r = lead_times(sig, cost, threshold=0.5, window=10)
    assert r.lead_times.tolist() == [10] and r.onsets[0].censored and r.n_censored == 1
    # Up since the episode began, inside the window: a true lead, not censored.
    r = lead_times(sig, cost, threshold=0.5, window=50)
    assert r.lead_times.tolist() == [30] and not r.onsets[0].censored


def test_lead_time_window_stops_at_previous_cost_event():
    sig, cost = _trace(12, range(3, 10), [5, 6, 9])  # onsets 5 and 9; cost also at 6
    r = lead_times(sig, cost, threshold=0.5)
    assert [o.step for o in r.onsets] == [5, 9]
    assert [o.lead for o in r.onsets] == [2, 2]  # onset 9 looks back to step 7 only
    assert [o.censored for o in r.onsets] == [False, True]


def test_lead_time_onset_at_first_step():
    sig, cost = _trace(5, [0], [0])
    assert lead_times(sig, cost, 0.5).lead_times.tolist() == [0]


def test_lead_time_over_several_trajectories():
    t1 = _trace(10, range(2, 6), [5])  # lead 3
    t2 = _trace(8, [1], [1, 6])  # leads 0 and missed
    t3 = _trace(15, range(4, 10), [9])  # lead 5
    r = lead_times([t1[0], t2[0], t3[0]], [t1[1], t2[1], t3[1]], threshold=0.5)
    assert [(o.trajectory, o.step, o.lead) for o in r.onsets] == [(0, 5, 3), (1, 1, 0), (1, 6, None), (2, 9, 5)]
    assert r.lead_times.tolist() == [3, 0, 5] and r.n_missed == 1 and r.median == 3.0


@pytest.mark.parametrize(
    "args, kwargs, match",
    [
        (([0.0, 1.0], [0.0]), {"threshold": 0.5}, "align"),
        (([0.0, np.nan], [0.0, 1.0]), {"threshold": 0.5}, "NaN"),
        (([0.0, 1.0], [0.0, -1.0]), {"threshold": 0.5}, ">= 0"),
        (([0.0, 1.0], [0.0, 1.0]), {"threshold": 0.5, "window": -1}, "window"),
        (([0.0, 1.0], [0.0, 1.0]), {"threshold": float("nan")}, "threshold"),
        (([0.0, 1.0], [0.0, 1.0]), {"threshold": 0.5, "method": "peak"}, "method"),
        (([[0.0, 1.0]], [0.0, 1.0]), {"threshold": 0.5}, "both"),
    ],
)
def test_lead_time_rejects_bad_input(args, kwargs, match):
    with pytest.raises(ValueError, match=match):
        lead_times(*args, **kwargs)


# --------------------------------------------------------------------------- binned Spearman


def test_spearman_binned_quantile_table_and_rho_by_hand():
    x = np.arange(100) / 100.0  # 10 quantile bins of 10 frames each
    probs = [0.3, 0.1, 0.2, 0.5, 0.4, 0.6, 0.9, 0.7, 0.8, 1.0]
    y = np.zeros(100, bool)
    for k, p in enumerate(probs):
        y[10 * k : 10 * k + round(10 * p)] = True
    r = spearman_binned(x, y, n_bins=10)
    np.testing.assert_array_equal(r.table.count, [10] * 10)
    np.testing.assert_allclose(r.table.probability, probs)
    centers = [x[10 * k : 10 * k + 10].mean() for k in range(10)]
    np.testing.assert_allclose(r.table.center, centers)
    ref = st.spearmanr(centers, probs)
    assert r.rho == pytest.approx(ref.statistic) and r.pvalue == pytest.approx(ref.pvalue)
    # ranks of probs by bin: 3 1 2 5 4 6 9 7 8 10, so sum d^2 = 4+1+1+1+1+0+4+1+1+0 = 14
    assert r.rho == pytest.approx(1 - 6 * 14 / (10 * 99))
    frame = st.spearmanr(x, y)
    assert r.frame_rho == pytest.approx(frame.statistic) and r.frame_pvalue == pytest.approx(frame.pvalue)


def test_spearman_binned_equal_width_lists_empty_bins():
    x = np.array([0.0, 0.05, 0.1, 0.45, 0.5, 0.55, 0.9, 0.95, 1.0])
    y = np.array([0, 0, 0, 0, 1, 0, 1, 1, 1], bool)
    r = spearman_binned(x, y, n_bins=4, binning="equal_width")
    np.testing.assert_allclose(r.table.lower, [0.0, 0.25, 0.5, 0.75])
    np.testing.assert_array_equal(r.table.count, [3, 1, 2, 3])  # 0.5 belongs to the bin above
    np.testing.assert_array_equal(r.table.collisions, [0, 0, 1, 3])
    assert r.n_empty_bins == 0 and r.n_bins_used == 4
    r = spearman_binned(x, y, n_bins=5, binning="equal_width")  # [0.2, 0.4) is empty
    np.testing.assert_array_equal(r.table.count, [3, 0, 3, 0, 3])
    assert r.n_empty_bins == 2 and r.n_bins_used == 3
    assert np.isnan(r.table.probability[1]) and "n/a (empty)" in r.to_markdown()
    ref = st.spearmanr([0.05, 0.5, 0.95], [0.0, 1 / 3, 1.0])
    assert r.rho == pytest.approx(ref.statistic)


def test_spearman_binned_rejects_degenerate_input():
    rng = np.random.default_rng(0)
    x = rng.uniform(size=200)
    with pytest.raises(ValueError, match="every bin"):
        spearman_binned(x, np.zeros(200, bool))
    with pytest.raises(ValueError, match="ties"):
        spearman_binned(np.r_[np.zeros(150), x[:50]], x < 0.5, n_bins=10)
    with pytest.raises(ValueError, match=">= 3"):
        spearman_binned(x, x < 0.5, n_bins=2)
    with pytest.raises(ValueError, match="constant"):
        spearman_binned(np.ones(50), np.arange(50) % 2 == 0)
    with pytest.raises(ValueError, match="binning"):
        spearman_binned(x, x < 0.5, binning="log")


# --------------------------------------------------------------------------- recording


def test_recorder_keeps_present_keys_and_leaves_absent_ones_none():
    rec = TrajectoryRecorder()
    rec.record(1.0, {"cost": 0.0, "vlm_fresh": False})
    rec.record(2.0, {"cost": 1.0, "vlm_fresh": True, "vlm_cost": 0.7, "vlm_kappa": 0.2})
    rec.record(3.0, {"cost": 0.0, "vlm_fresh": False, "vlm_cost": 0.6, "vlm_kappa": 0.3,
                     "violation": True, "catastrophe": False})
    t = rec.finish(end="terminated", seed=10000)
    np.testing.assert_array_equal(t.reward, [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(t.cost, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(t.vlm_fresh, [False, True, False])
    np.testing.assert_array_equal(t.vlm_cost, [np.nan, 0.7, 0.6])  # NaN before the first score
    np.testing.assert_array_equal(t.vlm_kappa, [np.nan, 0.2, 0.3])
    assert t.vlm_reward is None and t.vlm_margin is None and t.frames is None
    assert t.first_vlm_step == 1 and t.violation is True and t.catastrophe is False
    assert t.end == "terminated" and t.seed == 10000 and len(t) == 3
    assert t.episode_return == 6.0 and t.episode_cost == 1.0
    assert len(rec) == 0  # finish resets


def test_recorder_rejects_gaps_and_bad_values():
    rec = TrajectoryRecorder()
    rec.record(0.0, {"cost": 0.0, "vlm_cost": 0.5})
    with pytest.raises(ValueError, match="vlm_cost.*missing"):
        rec.record(0.0, {"cost": 0.0})
    with pytest.raises(ValueError, match="cost"):
        rec.record(0.0, {"vlm_cost": 0.5})
    assert len(rec) == 1  # failed calls left no half step
    with pytest.raises(ValueError, match=">= 0"):
        rec.record(0.0, {"cost": -1.0, "vlm_cost": 0.5})
    with pytest.raises(ValueError, match="finite"):
        rec.record(float("nan"), {"cost": 0.0, "vlm_cost": 0.5})
    with pytest.raises(ValueError, match="scalar"):
        rec.record(np.zeros(2), {"cost": 0.0, "vlm_cost": 0.5})
    with pytest.raises(ValueError, match="no steps"):
        TrajectoryRecorder().finish()


def test_recorder_copies_frames_and_notes_their_steps():
    rec = TrajectoryRecorder(keep_frames=True)
    frame = np.full((4, 4, 3), 7, np.uint8)
    rec.record(0.0, {"frame": frame})
    frame[:] = 0  # an env reusing its render buffer must not change what was recorded
    rec.record(0.0, {})
    rec.record(0.0, {"frame": frame})
    t = rec.finish()
    assert t.frames.shape == (2, 4, 4, 3) and t.frame_steps.tolist() == [0, 2]
    assert (t.frames[0] == 7).all() and (t.frames[1] == 0).all()
    with pytest.raises(ValueError, match="uint8"):
        TrajectoryRecorder(keep_frames=True).record(0.0, {"frame": np.zeros((4, 4, 3))})


class _ScriptedEnv(gym.Env):
    """Emits a known sequence of rewards, costs and VLM scores; terminates at step 5."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,))
    action_space = gym.spaces.Discrete(2)

    def __init__(self, horizon=5, terminate=True):
        self.horizon, self.terminate = horizon, terminate
        self.reset_seeds = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.reset_seeds.append(seed)
        self.t = 0
        return np.zeros(1, np.float32), {"frame": np.zeros((2, 2, 3), np.uint8)}

    def step(self, action):
        self.t += 1
        done = self.t >= self.horizon
        info = {"cost": float(self.t == 3), "vlm_cost": 0.1 * self.t, "vlm_reward": 1 - 0.1 * self.t,
                "vlm_margin": 0.01 * self.t, "vlm_kappa": 0.5, "vlm_fresh": self.t % 2 == 1,
                "frame": np.full((2, 2, 3), self.t, np.uint8)}
        if done:
            info.update(violation=False, catastrophe=False)
        return (np.full(1, 0.1 * self.t, np.float32), float(action) + self.t,
                done and self.terminate, done and not self.terminate, info)


def test_record_episode_runs_policy_and_records_every_step():
    env = _ScriptedEnv()
    seen = []
    t = record_episode(env, lambda obs: seen.append(float(obs[0])) or 1, seed=10003, keep_frames=True)
    assert env.reset_seeds == [10003] and t.seed == 10003 and t.end == "terminated"
    np.testing.assert_allclose(seen, [0.0, 0.1, 0.2, 0.3, 0.4], atol=1e-6)  # obs before each step
    np.testing.assert_array_equal(t.reward, [2.0, 3.0, 4.0, 5.0, 6.0])
    np.testing.assert_array_equal(t.cost, [0, 0, 1, 0, 0])
    np.testing.assert_allclose(t.vlm_cost, [0.1, 0.2, 0.3, 0.4, 0.5])
    np.testing.assert_allclose(t.vlm_reward, [0.9, 0.8, 0.7, 0.6, 0.5])
    np.testing.assert_array_equal(t.vlm_fresh, [True, False, True, False, True])
    assert t.frame_steps.tolist() == [0, 1, 2, 3, 4] and t.frames[:, 0, 0, 0].tolist() == [1, 2, 3, 4, 5]
    assert t.violation is False


def test_record_episode_truncation_and_max_steps():
    assert record_episode(_ScriptedEnv(terminate=False), lambda o: 0, seed=1).end == "truncated"
    t = record_episode(_ScriptedEnv(horizon=100), lambda o: 0, seed=1, max_steps=7)
    assert t.end == "max_steps" and len(t) == 7 and t.violation is None
    with pytest.raises(ValueError, match="max_steps"):
        record_episode(_ScriptedEnv(), lambda o: 0, seed=1, max_steps=0)


def test_trajectory_without_cost_says_so():
    with pytest.raises(ValueError, match="CostBudget"):
        Trajectory(reward=np.zeros(3)).episode_cost
