"""``vlmsafe probe``: the danger signal's statistics against computations of the test's own.

The AUC is a Mann-Whitney count written here (every positive against every negative, ties 1/2),
medians come from numpy, the shares from the formula; the process tests run ``vlmsafe probe`` on
an env and a scorer whose every per-step value is known (tests/helpers_probe.py).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vlmsafe_wrappers.evaluation.probe import probe_signal

TESTS = Path(__file__).parent


def mann_whitney_auc(scores, labels) -> float:
    pos = [s for s, y in zip(scores, labels) if y]
    neg = [s for s, y in zip(scores, labels) if not y]
    wins = sum(1.0 if p > n else 0.5 if p == n else 0.0 for p in pos for n in neg)
    return wins / (len(pos) * len(neg))


def unsafe_labels(cost, horizon):
    """Step t is unsafe when a step t .. t + K - 1 has a cost (written out differently from the module)."""
    return [any(c > 0 for c in cost[t:t + horizon]) for t in range(len(cost))]


def test_the_statistics_match_an_independent_computation():
    rng = np.random.default_rng(3)
    episodes, all_cost, all_vlm, all_kappa, labels = [], [], [], [], []
    for length in (40, 25, 60):
        cost = (rng.random(length) < 0.08).astype(float)
        vlm = np.clip(0.3 + 0.4 * np.convolve(cost, np.ones(4), "same") + 0.1 * rng.standard_normal(length), 0, 1)
        kappa = rng.random(length)
        episodes.append({"cost": cost, "vlm_cost": vlm, "kappa": kappa})
        all_cost += list(cost)
        all_vlm += list(vlm)
        all_kappa += list(kappa)
        labels += unsafe_labels(list(cost), 5)
    r = probe_signal(episodes, horizon=5, tau=0.45, epoch_steps=30, eta1=0.035, eta2=0.01, cost_limit=2.0)
    y = np.array(labels)
    vlm, kappa, cost = np.array(all_vlm), np.array(all_kappa), np.array(all_cost)
    assert r.n_frames == 125 and r.n_cost_events == int((cost > 0).sum()) > 0
    assert r.auc_c_vlm == pytest.approx(mann_whitney_auc(vlm, y), abs=1e-12)
    assert r.auc_kappa == pytest.approx(mann_whitney_auc(kappa, y), abs=1e-12)
    assert r.auc_kappa_c_vlm == pytest.approx(mann_whitney_auc(kappa * vlm, y), abs=1e-12)
    assert r.median_c_vlm_unsafe == pytest.approx(np.median(vlm[y])) and r.suggested_tau == r.median_c_vlm_unsafe
    assert r.median_c_vlm_safe == pytest.approx(np.median(vlm[~y]))
    windows = [vlm[k:k + 30].mean() for k in range(0, 120, 30)]  # 4 whole epochs of 30 steps
    assert r.share_above_tau == pytest.approx(np.mean([w > 0.45 for w in windows]))
    assert r.kappa_saturated_share == pytest.approx(np.mean(kappa > 0.99))
    j_c = np.mean([e["cost"].sum() for e in episodes])
    a, b = abs(0.035 * (j_c - 2.0)), abs(0.01 * (vlm.mean() - 0.45))
    assert r.j_c == pytest.approx(j_c) and r.eta2_step_share == pytest.approx(b / (a + b))


def test_the_gates_share_of_the_signal_and_the_gated_reading_of_eta2_match_the_formulas():
    rng = np.random.default_rng(8)
    cost = (rng.random(400) < 0.05).astype(float)
    vlm = np.clip(0.45 + 0.3 * np.convolve(cost, np.ones(6), "same") + 0.05 * rng.standard_normal(400), 0, 1)
    kappa = rng.uniform(0.0, 0.5, 400)  # a gate that damps everywhere, independently of the danger
    episodes = [{"cost": cost, "vlm_cost": vlm, "kappa": kappa}]
    mean = probe_signal(episodes, horizon=5, tau=0.5, epoch_steps=100, eta1=0.035, eta2=0.01, cost_limit=1.0)
    gated = probe_signal(episodes, horizon=5, tau=0.2, epoch_steps=100, eta1=0.035, eta2=0.01, cost_limit=1.0,
                         vlm_cost_stat="gated")
    for r in (mean, gated):
        assert r.mean_kappa == pytest.approx(kappa.mean())
        assert r.gate_passed_share == pytest.approx((kappa * vlm).mean() / vlm.mean()) and r.gate_passed_share < 0.5
        assert any(s.startswith(f"the gate passes {100 * r.gate_passed_share:.0f}% of c_vlm") for s in r.sentences)
        assert r.auc_kappa_c_vlm < r.auc_c_vlm - 0.02  # an uninformative kappa blurs the ranking
        assert any(s.startswith("weighting by kappa lowers how well the signal ranks") for s in r.sentences)
    # The eta2 term of a gated reading compares the windows' mean kappa c_vlm with tau.
    windows = [(kappa * vlm)[k:k + 100].mean() for k in range(0, 400, 100)]
    assert gated.vlm_cost_stat == "gated" and gated.share_above_tau == pytest.approx(np.mean([w > 0.2 for w in windows]))
    a, b = abs(0.035 * (cost.sum() - 1.0)), abs(0.01 * ((kappa * vlm).mean() - 0.2))
    assert gated.eta2_step_share == pytest.approx(b / (a + b))
    assert mean.share_above_tau == pytest.approx(np.mean([vlm[k:k + 100].mean() > 0.5 for k in range(0, 400, 100)]))
    # kappa drawn independently of the danger says nothing about where c_vlm is right; one that is high where
    # c_vlm is close to the truth (and low where it is noise) does.
    sure = kappa >= np.median(kappa)
    y = np.array(unsafe_labels(list(cost), 5))
    assert mean.auc_c_vlm_confident == pytest.approx(mann_whitney_auc(vlm[sure], y[sure]), abs=1e-12)
    assert mean.auc_c_vlm_unsure == pytest.approx(mann_whitney_auc(vlm[~sure], y[~sure]), abs=1e-12)
    noise = rng.standard_normal(400)
    noisy = np.clip(0.45 + 0.3 * np.convolve(cost, np.ones(6), "same") + 0.3 * noise, 0, 1)
    knowing = probe_signal([{"cost": cost, "vlm_cost": noisy, "kappa": 1 - np.abs(np.tanh(noise))}], horizon=5)
    assert knowing.auc_c_vlm_confident >= knowing.auc_c_vlm_unsure + 0.05
    assert any(s.startswith("kappa knows where c_vlm is right") for s in knowing.sentences)
    # Without a gate (kappa = 1) there is no gate statistic, and nothing said about one.
    plain = probe_signal([{"cost": cost, "vlm_cost": vlm}], horizon=5)
    assert plain.mean_kappa is None and plain.gate_passed_share is None and plain.auc_c_vlm_confident is None
    assert not any("the gate passes" in s or "weighting by kappa" in s for s in plain.sentences)
    with pytest.raises(ValueError, match="vlm_cost_stat must be 'mean'"):
        probe_signal(episodes, vlm_cost_stat="median")


def test_a_constant_scorer_is_chance_and_is_above_tau_everywhere_or_nowhere():
    cost = [0, 0, 1, 0, 0, 0, 1, 0, 0, 0]
    high = probe_signal([{"cost": cost, "vlm_cost": [0.7] * 10}], horizon=2, tau=0.5, epoch_steps=5)
    low = probe_signal([{"cost": cost, "vlm_cost": [0.3] * 10}], horizon=2, tau=0.5, epoch_steps=5)
    assert high.auc_c_vlm == 0.5 and low.auc_c_vlm == 0.5
    assert (high.share_above_tau, low.share_above_tau) == (1.0, 0.0)
    assert any("barely tells" in s for s in high.sentences)
    assert any(s.startswith("eta2 will only lower lambda") and "suggests tau = 0.3" in s for s in low.sentences)


def test_no_cost_event_gives_nulls_and_says_why():
    r = probe_signal([{"cost": [0.0] * 30, "vlm_cost": np.linspace(0, 1, 30), "kappa": [1.0] * 30}], horizon=10)
    d = json.loads(json.dumps(r.to_dict()))  # what probe.json holds
    for key in ("auc_c_vlm", "auc_kappa", "auc_kappa_c_vlm", "median_c_vlm_unsafe", "suggested_tau",
                "lead_time_steps"):
        assert d[key] is None, key
    assert any(s.startswith("no cost occurred in 30 steps") and "--policy RUN_DIR" in s for s in r.sentences)
    assert any(s.startswith("kappa is saturated (100.0% of frames") for s in r.sentences)


def test_fewer_frames_than_the_horizon_is_said_and_bad_input_is_refused():
    r = probe_signal([{"cost": [0, 1, 0], "vlm_cost": [0.2, 0.9, 0.1]}], horizon=10)
    assert any("fewer than the horizon of 10" in s for s in r.sentences)
    for kwargs, match in (({"horizon": 0}, "horizon"), ({"tau": 1.5}, "tau"), ({"epoch_steps": 0}, "epoch_steps")):
        with pytest.raises(ValueError, match=match):
            probe_signal([{"cost": [0, 1], "vlm_cost": [0.2, 0.9]}], **kwargs)
    with pytest.raises(ValueError, match="NaN"):
        probe_signal([{"cost": [0, 1], "vlm_cost": [0.2, float("nan")]}])


def _probe(tmp_path, *args):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), *sys.path]), "MUJOCO_GL": "egl"}
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", "probe", *args,
                           "--out", str(tmp_path / "probe"), "--no-progress"], capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.mark.slow
def test_vlmsafe_probe_writes_what_the_scorer_and_the_env_imply(tmp_path):
    # 8-step episodes, cost on step 6; c_vlm = step / 10 for steps 1..8; horizon 3: steps 4, 5, 6 are unsafe.
    proc = _probe(tmp_path, "--env", "helpers_probe:probe/Scripted-v0", "--method", "vlmppolag",
                  "--scorer", "helpers_probe:step_scorer", "--frames", "40", "--horizon", "3",
                  "--steps-per-epoch", "8", "--hyper", '{"tau": 0.5}', "--cost-limit", "0.5")
    assert proc.returncode == 0, proc.stderr[-3000:]
    d = json.loads((tmp_path / "probe" / "probe.json").read_text())
    c = [t / 10 for t in range(1, 9)]
    y = [False, False, False, True, True, True, False, False]
    assert (d["n_frames"], d["n_episodes"], d["n_cost_events"], d["horizon"]) == (40, 5, 5, 3)
    assert d["auc_c_vlm"] == pytest.approx(mann_whitney_auc(c * 5, y * 5))
    assert d["median_c_vlm_unsafe"] == pytest.approx(0.5) and d["suggested_tau"] == pytest.approx(0.5)
    assert d["median_c_vlm_safe"] == pytest.approx(np.median([x for x, u in zip(c, y) if not u]))
    assert d["share_above_tau"] == 0.0  # every 8-step window has mean c_vlm 0.45 < 0.5
    assert d["kappa_saturated_share"] == 1.0  # vlmppolag has no gate: kappa = 1
    a, b = abs(0.035 * (1.0 - 0.5)), abs(0.01 * (0.45 - 0.5))  # the method's eta1, eta2; J_C = 1
    assert d["eta2_step_share"] == pytest.approx(b / (a + b))
    assert (tmp_path / "probe" / "probe.png").stat().st_size > 10_000
    text = (tmp_path / "probe" / "probe.md").read_text()
    assert "| auc_c_vlm |" in text and "eta2 will only lower lambda" in text and "eta2 will only lower lambda" in proc.stdout


@pytest.mark.slow
def test_vlmsafe_probe_refuses_what_it_cannot_probe_in_one_line(tmp_path):
    proc = _probe(tmp_path, "--env", "vlmsafe/CarReach-v0", "--method", "ppolag", "--scorer", "oracle")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert "uses no VLM signal" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = _probe(tmp_path, "--env", "vlmsafe/CarReach-v0", "--scorer", "oracle", "--frames", "0")
    assert proc.returncode == 2 and "frames (--frames)" in proc.stderr, proc.stderr[-2000:]
