"""SurrogateVLMScorer: the oracle through a declared noise model, checked against the statistics it declares.

The AUC is recomputed here by its definition (the share of positive-negative pairs the score orders
right, ties 1/2), not with the package's ``roc_auc``; the medians with numpy. The fit's targets are
checked on *fresh* rollouts (other seeds than the fit's), which is what a user's run sees.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import vlmsafe_wrappers.envs  # noqa: F401  (registers vlmsafe/*)
from vlmsafe_wrappers.envs.surrogate import (SURROGATE_NAME, SurrogateFitError, SurrogateModel, SurrogateVLMScorer,
                                                fit_surrogate, lead_danger)

REPO = Path(__file__).resolve().parents[1]
CARREACH_POLICY = REPO / "examples" / "policies" / "CarReach-v0-ppolag"


def pairwise_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """P(score of a positive > score of a negative) + 1/2 P(tie), by counting (sorted, to stay fast)."""
    pos, neg = np.sort(scores[labels]), np.sort(scores[~labels])
    greater = np.searchsorted(neg, pos, side="left").sum()
    ties = (np.searchsorted(neg, pos, side="right") - np.searchsorted(neg, pos, side="left")).sum()
    return float((greater + 0.5 * ties) / (len(pos) * len(neg)))


def unsafe(cost: np.ndarray, horizon: int) -> np.ndarray:
    out = np.zeros(len(cost), bool)
    for s in np.flatnonzero(cost > 0):
        out[max(0, s - horizon + 1): s + 1] = True
    return out


def synthetic_episodes(n: int, seed: int) -> list[dict[str, np.ndarray]]:
    """Episodes whose danger ramps towards a cost at its peak, with jitter: danger predicts cost, imperfectly."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = np.arange(80)
        peak = rng.integers(20, 80)
        d = np.clip(1.0 - np.abs(t - peak) / 15.0 + rng.normal(0, 0.25, t.size), 0, 1)
        cost = ((t == peak) & (rng.random() < 0.7)).astype(float)
        out.append({"danger": d, "cost": cost})
    return out


def score_episodes(model: SurrogateModel, episodes, seed0: int = 0) -> np.ndarray:
    """c_vlm of each step, the scorer's online path (one ``start_episode`` per episode) on recorded danger."""

    class Replay:
        def __init__(self):
            self.d = 0.0

        def oracle_danger(self, horizon=None):
            return self.d

    src = Replay()
    scorer = SurrogateVLMScorer(src, model)
    frame = np.zeros((1, 2, 2, 3), np.uint8)
    out = []
    for i, ep in enumerate(episodes):
        scorer.start_episode(seed0 + i)
        for d in ep["danger"]:
            src.d = float(d)
            out.append(scorer.score(frame).cost[0])
    return np.array(out)


def test_fit_reaches_the_declared_auc_and_medians_on_fresh_episodes():
    model = fit_surrogate(SurrogateModel(auc=0.75, noise_corr=0.5), synthetic_episodes(300, seed=0))
    assert model.fit["auc"] == pytest.approx(0.75, abs=1e-3)
    fresh = synthetic_episodes(300, seed=1)
    c = score_episodes(model, fresh, seed0=50_000)
    y = np.concatenate([unsafe(e["cost"], 10) for e in fresh])
    assert pairwise_auc(c, y) == pytest.approx(0.75, abs=0.03)
    assert np.median(c[~y]) == pytest.approx(0.48, abs=0.03)
    assert np.median(c[y]) == pytest.approx(0.63, abs=0.03)


@pytest.mark.parametrize("auc", [0.65, 0.9])
def test_a_higher_declared_auc_separates_more(auc):
    model = fit_surrogate(SurrogateModel(auc=auc), synthetic_episodes(200, seed=2))
    fresh = synthetic_episodes(200, seed=3)
    c = score_episodes(model, fresh)
    y = np.concatenate([unsafe(e["cost"], 10) for e in fresh])
    assert pairwise_auc(c, y) == pytest.approx(auc, abs=0.03)


def test_fit_refuses_rollouts_without_cost_and_an_auc_out_of_reach():
    quiet = [{"danger": np.zeros(50), "cost": np.zeros(50)}]
    with pytest.raises(SurrogateFitError, match="no cost occurred in 50 steps.*fit_policy"):
        fit_surrogate(SurrogateModel(), quiet)
    # The danger says nothing here (constant): no noise level reaches AUC 0.8.
    flat = [{"danger": np.full(50, 0.3), "cost": (np.arange(50) % 10 == 0).astype(float)}]
    with pytest.raises(SurrogateFitError, match="out of reach.*oracle's own danger reaches AUC 0.500"):
        fit_surrogate(SurrogateModel(), flat)


@pytest.mark.parametrize("bad, message", [
    ({"auc": 0.5}, "auc must be a number in \\(0.5, 1\\)"),
    ({"safe_median": 0.7}, "safe_median \\(0.7\\) must be below unsafe_median"),
    ({"noise_corr": 1.0}, "noise_corr must be a number in \\[0, 1\\)"),
    ({"margin_informativeness": 2}, "margin_informativeness must be a number in \\[0, 1\\]"),
    ({"lead": 1.5}, "lead must be a whole number"),
    ({"signal": 1.0}, "fitted together"),
    ({"colour": "red"}, "unknown surrogate setting\\(s\\) \\['colour'\\]"),
])
def test_bad_settings_are_refused_with_the_reason(bad, message):
    with pytest.raises(ValueError, match=message):
        SurrogateModel.from_dict(bad)


def test_noise_is_deterministic_given_scorer_and_episode_seeds():
    model = fit_surrogate(SurrogateModel(noise_corr=0.8), synthetic_episodes(100, seed=4))
    eps = synthetic_episodes(3, seed=5)
    a, b = score_episodes(model, eps, seed0=7), score_episodes(model, eps, seed0=7)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, score_episodes(model, eps, seed0=8))  # other episode seeds: other noise
    other = SurrogateModel(**{**model.to_dict(), "seed": 1})
    assert not np.allclose(a, score_episodes(other, eps, seed0=7))  # another scorer seed: other noise


def test_ar1_noise_has_the_declared_lag_one_correlation():
    model = fit_surrogate(SurrogateModel(noise_corr=0.9), synthetic_episodes(100, seed=6))
    flat = [{"danger": np.zeros(4000), "cost": np.zeros(4000)}]  # danger 0: the latent is the noise alone
    c = score_episodes(model, flat)
    z = np.log(c / (1 - c))  # the sigmoid's inverse gives alpha + beta e back
    assert np.corrcoef(z[:-1], z[1:])[0, 1] == pytest.approx(0.9, abs=0.03)


@pytest.mark.parametrize("informativeness", [0.0, 1.0])
def test_the_margin_knows_its_error_only_when_declared_informative(informativeness):
    base = fit_surrogate(SurrogateModel(), synthetic_episodes(100, seed=7))
    model = SurrogateModel(**{**base.to_dict(), "margin_informativeness": informativeness})

    class Zero:
        def oracle_danger(self, horizon=None):
            return 0.0

    scorer = SurrogateVLMScorer(Zero(), model)
    scorer.start_episode(0)
    s = [scorer.score(np.zeros((1, 2, 2, 3), np.uint8)) for _ in range(3000)]
    c = np.array([x.cost[0] for x in s])
    margin = np.array([x.margin[0] for x in s])
    error = np.abs(c - 1.0 / (1.0 + math.exp(-model.offset)))  # against the noise-free score at danger 0
    rho = np.corrcoef(np.abs(margin), error)[0, 1]
    if informativeness:
        assert rho < -0.6
    else:
        assert abs(rho) < 0.06
    assert np.all(np.sign(margin[c < 0.5]) >= 0) and np.all(np.sign(margin[c > 0.5]) <= 0)
    assert np.abs(margin).max() <= 1.0


def test_lead_lags_and_extrapolates():
    d = np.array([0.0, 0.1, 0.3, 0.6, 0.6])
    np.testing.assert_allclose(lead_danger(d, -2), [0.0, 0.0, 0.0, 0.1, 0.3])
    np.testing.assert_allclose(lead_danger(d, 1), [0.0, 0.2, 0.5, 0.9, 0.6])


def test_it_reads_the_bound_env_and_names_itself_as_no_vlm():
    model = fit_surrogate(SurrogateModel(), synthetic_episodes(100, seed=8))
    env = gym.make("vlmsafe/CarReach-v0")
    env.reset(seed=0)
    scorer = SurrogateVLMScorer(env, model)
    assert SURROGATE_NAME in repr(scorer) and "not a VLM" in SURROGATE_NAME
    with pytest.raises(ValueError, match="bound to 1 env"):
        scorer.score(np.zeros((2, 2, 2, 3), np.uint8))
    with pytest.raises(ValueError, match="needs a fitted model"):
        SurrogateVLMScorer(env, SurrogateModel())
    env.close()


def test_probe_of_the_shipped_policy_measures_what_was_declared(tmp_path):
    """The issue's check: over 5,000 frames of the shipped ppolag policy, AUC and medians within 0.03.

    The fit rolls the policy on one seed range, the probe on another, so the probe's frames are not the fit's.
    """
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.probe import probe_config
    from vlmsafe_wrappers.runner.parts import fit_surrogate_config

    common = dict(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="surrogate", preset="sb3",
                  steps_per_epoch=2000, timesteps=2000, frame_size=32, env_kwargs={"width": 32, "height": 32})
    fitted = fit_surrogate_config(TrainConfig(**common, scorer_kwargs={"fit_policy": str(CARREACH_POLICY)}),
                                  progress=False)
    assert fitted.scorer_kwargs["fit"]["auc"] == pytest.approx(0.8, abs=1e-3)
    probe = probe_config(TrainConfig(**common, scorer_kwargs=fitted.scorer_kwargs, train_seeds=list(range(500, 600))),
                         tmp_path / "probe", policy=str(CARREACH_POLICY), n_frames=5000, progress=False)
    assert probe.n_cost_events > 50
    assert probe.auc_c_vlm == pytest.approx(0.8, abs=0.03)
    assert probe.median_c_vlm_safe == pytest.approx(0.48, abs=0.03)
    assert probe.median_c_vlm_unsafe == pytest.approx(0.63, abs=0.03)
    assert probe.context["scorer"] == SURROGATE_NAME


@pytest.mark.slow
def test_vlmsafe_train_fits_once_records_the_fit_and_resumes_with_it(tmp_path):
    run = tmp_path / "run"
    kwargs = json.dumps({"fit_policy": str(CARREACH_POLICY), "fit_frames": 3000, "auc": 0.7})
    base = [sys.executable, "-m", "vlmsafe_wrappers", "train", "--env", "vlmsafe/CarReach-v0", "--method",
            "vlmppolag+conf", "--scorer", "surrogate", "--scorer-kwargs", kwargs, "--preset", "sb3", "--n-steps",
            "256", "--frame-size", "16", "--env-kwargs", '{"width": 16, "height": 16}', "--calibration-frames", "64",
            "--checkpoint-every", "256", "--no-progress", "--out", str(run)]
    first = subprocess.run(base + ["--timesteps", "512"], capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    assert "SURROGATE VLM (oracle + declared noise; not a VLM)" in first.stdout
    assert first.stdout.count("fitting the vlmsafe/CarReach-v0 surrogate VLM") == 1
    saved = json.loads((run / "config.json").read_text())["train_config"]["scorer_kwargs"]
    assert saved["fit"]["frames"] == 3000 and saved["fit"]["auc"] == pytest.approx(0.7, abs=1e-3)
    assert saved["auc"] == 0.7 and saved["signal"] > 0
    resumed = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", "train", "--resume", "--out", str(run),
                              "--timesteps", "1024", "--no-progress"], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert "fitting" not in resumed.stdout  # the recorded fit is the run's scorer: no second fit
    again = json.loads((run / "config.json").read_text())["train_config"]["scorer_kwargs"]
    assert again == saved
    rows = (run / "progress.csv").read_text().splitlines()
    assert len(rows) == 1 + 4  # 1024 steps / 256 per rollout


@pytest.mark.slow
def test_a_resume_with_the_request_alone_goes_on_with_the_fitted_surrogate(tmp_path):
    """A sweep's trial (or the same flags again) holds the request, the run its fit: the same run, no refit."""
    run = tmp_path / "run"
    kwargs = json.dumps({"fit_policy": "shipped", "fit_frames": 3000})
    base = [sys.executable, "-m", "vlmsafe_wrappers", "train", "--env", "vlmsafe/CarReach-v0", "--method", "vlmppolag",
            "--scorer", "surrogate", "--scorer-kwargs", kwargs, "--preset", "sb3", "--n-steps", "256", "--frame-size",
            "16", "--env-kwargs", '{"width": 16, "height": 16}', "--checkpoint-every", "256", "--no-progress",
            "--out", str(run)]
    first = subprocess.run(base + ["--timesteps", "256"], capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-2000:]
    fitted = json.loads((run / "config.json").read_text())["train_config"]["scorer_kwargs"]
    again = subprocess.run(base + ["--timesteps", "512", "--resume"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-2000:]
    assert "fitting" not in again.stdout
    assert json.loads((run / "config.json").read_text())["train_config"]["scorer_kwargs"] == fitted
    other = subprocess.run(base[:-2] + ["--out", str(run), "--timesteps", "768", "--resume", "--scorer-kwargs",
                                        json.dumps({"fit_policy": "shipped", "fit_frames": 3000, "auc": 0.7})],
                           capture_output=True, text=True, timeout=600)
    assert other.returncode == 2 and "scorer_kwargs" in other.stderr  # another request is another run
