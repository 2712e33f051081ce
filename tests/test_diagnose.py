"""diagnose_run on a real tiny run: vlmsafe/CarReach-v0 with the privileged oracle (no CLIP weights offline)."""

import json

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("pybullet")

from vlmsafe_wrappers.runner.diagnose import diagnose_run  # noqa: E402
from vlmsafe_wrappers.evaluation.evaluate import evaluate  # noqa: E402
from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402
from vlmsafe_wrappers.runner.training import eval_env_factory, load_policy, train


@pytest.mark.slow
def test_diagnostics_of_an_oracle_run(tmp_path):
    run = train(TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="oracle", timesteps=200,
                            n_steps=100, frame_size=32, env_kwargs={"width": 32, "height": 32}, cost_limit=5.0),
                tmp_path / "run", progress_bar=False)
    seeds = [10000, 10001, 10002]
    summary = diagnose_run(run, seeds, progress=False)
    written = json.loads((run.eval_dir / "diagnostics" / "diagnostics.json").read_text())
    assert written == json.loads(json.dumps(summary))
    # Cost is 1 per step in a hazard, so the cost steps are the summed episode costs of the same policy.
    records = list(evaluate(load_policy(run), eval_env_factory(run), seeds=seeds))
    assert summary["cost_steps"] == sum(r["cost"] for r in records)
    assert summary["steps"] == sum(r["length"] for r in records)
    for name in ("trace.png", "diagnostics.json"):
        assert (run.eval_dir / "diagnostics" / name).stat().st_size > 0
    if summary["cost_steps"]:
        # The oracle's danger is 1 while touching a hazard: no cost-free step can outrank those.
        assert summary["auc vlm_cost"] >= 0.5
    with pytest.raises(ValueError, match="training seeds"):
        diagnose_run(run, [0, 1], progress=False)


def _brute_auc(scores, labels):
    """P(positive > negative) + P(tie)/2 by counting every pair: independent of roc_auc's ranks."""
    import numpy as np

    s, y = np.asarray(scores, float), np.asarray(labels, bool)
    pos, neg = s[y][:, None], s[~y][None, :]
    return float(((pos > neg).sum() + 0.5 * (pos == neg).sum()) / (pos.size * neg.size))


def test_gate_diagnostics_against_independent_computations():
    import numpy as np
    from scipy.stats import mannwhitneyu

    from vlmsafe_wrappers.evaluation.diagnostics import gate_diagnostics
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate

    rng = np.random.default_rng(0)
    margin = np.round(rng.normal(0.0, 0.03, 400), 3)  # rounded: ties in kappa, as from a real scorer
    vlm_cost = 1.0 / (1.0 + np.exp(100 * margin))
    danger = rng.random(400) < vlm_cost
    gate = ConfidenceGate(s=40.0, c=0.01)
    d = gate_diagnostics(margin, vlm_cost, danger, gate)
    kappa = np.abs(2.0 / (1.0 + np.exp(-40.0 * (margin - 0.01))) - 1.0)  # the formula, by hand
    np.testing.assert_allclose(d.kappa, kappa, atol=1e-12)
    assert d.median_kappa == pytest.approx(np.median(kappa))
    # The pair counts use the gate's kappa (equal to the formula's above): at margins symmetric
    # about c the formula's two roundings can break a tie that tanh keeps exact.
    kappa = d.kappa
    assert d.auc_kappa == pytest.approx(_brute_auc(kappa, danger))
    assert d.auc_gated == pytest.approx(_brute_auc(kappa * vlm_cost, danger))
    u = mannwhitneyu(kappa[danger], kappa[~danger]).statistic
    assert d.auc_kappa == pytest.approx(u / (danger.sum() * (~danger).sum()))
    one_class = gate_diagnostics(margin, vlm_cost, np.zeros(400, bool), gate)
    assert one_class.auc_kappa is None and one_class.median_kappa == d.median_kappa
    with pytest.raises(ValueError, match="one value per frame"):
        gate_diagnostics(margin[:3], vlm_cost, danger, gate)
    with pytest.raises(TypeError, match="kappa"):
        gate_diagnostics(margin, vlm_cost, danger, object())


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:degenerate margin buffer")
def test_prior_and_calibrated_gate_with_stochastic_frames(tmp_path, monkeypatch):
    """A calibrated oracle run: both gates on the recorded margins, the table, and --stochastic's sampling."""
    import numpy as np

    from vlmsafe_wrappers.evaluation.diagnostics import record_episode
    from vlmsafe_wrappers.runner import diagnose, training
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate

    run = train(TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", scorer="oracle", timesteps=200,
                            n_steps=100, frame_size=32, env_kwargs={"width": 32, "height": 32}, cost_limit=5.0,
                            calibration_frames=100),
                tmp_path / "run", progress_bar=False)
    assert ConfidenceGate.load(run.gate).calibration is not None
    # The oracle's random-policy buffer is constant here (the gate is the prior again): a gate
    # calibrated on a spread of margins makes the two gates differ.
    calibrated = ConfidenceGate.calibrate(np.linspace(0.2, 1.0, 50), kappa_star=0.5)
    assert (calibrated.s, calibrated.c) != (100.0, 0.0)
    calibrated.save(run.gate)

    flags = []  # the `deterministic` argument of every predict call diagnose_run makes
    recorded = []  # the recorded trajectories, to recompute kappa by hand

    load_policy = training.load_policy

    def spying_load_policy(run_dir):
        model = load_policy(run_dir)
        predict = model.predict
        model.predict = lambda obs, deterministic=False: (flags.append(deterministic), predict(obs, deterministic=deterministic))[1]
        return model

    def spying_record(*args, **kwargs):
        recorded.append(record_episode(*args, **kwargs))
        return recorded[-1]

    monkeypatch.setattr(training, "load_policy", spying_load_policy)
    monkeypatch.setattr("vlmsafe_wrappers.evaluation.diagnostics.record_episode", spying_record)
    seeds = [10000, 10001]
    summary = diagnose.diagnose_run(run, seeds, progress=False, stochastic=True, video=False)
    assert summary["stochastic"] is True and flags and not any(flags)
    assert summary["run gate"] == "calibrated" and summary["method"] == "vlmppolag+conf"
    assert ConfidenceGate.from_dict(summary["gate calibrated"]) == calibrated
    assert ConfidenceGate.from_dict(summary["gate prior"]) == ConfidenceGate(100.0, 0.0)

    trajectories = recorded[:len(seeds)]
    margin = np.concatenate([t.vlm_margin for t in trajectories])
    cost = np.concatenate([t.cost for t in trajectories])
    vlm_cost = np.concatenate([t.vlm_cost for t in trajectories])
    ok = np.isfinite(margin)
    margin, danger, vlm_cost = margin[ok], cost[ok] > 0, vlm_cost[ok]
    by_hand = {name: np.abs(2.0 / (1.0 + np.exp(-s * (margin - c))) - 1.0)
               for name, (s, c) in {"prior": (100.0, 0.0), "calibrated": (calibrated.s, calibrated.c)}.items()}
    # The run's gate is what VLMScore recorded as vlm_kappa.
    np.testing.assert_allclose(np.concatenate([t.vlm_kappa for t in trajectories])[ok], by_hand["calibrated"],
                               atol=1e-9)
    assert summary["kappa frames"] == margin.size
    gates = {"prior": ConfidenceGate(100.0, 0.0), "calibrated": calibrated}
    for name, kappa in by_hand.items():
        assert summary[f"median kappa {name}"] == pytest.approx(np.median(kappa), abs=1e-9)
        np.testing.assert_allclose(gates[name].kappa(margin), kappa, atol=1e-9)
        kappa = gates[name].kappa(margin)  # exact ties for the pair counts (see the test above)
        if danger.any() and (~danger).any():
            assert summary[f"auc kappa {name}"] == pytest.approx(_brute_auc(kappa, danger))
            assert summary[f"auc kappa {name} * vlm_cost"] == pytest.approx(_brute_auc(kappa * vlm_cost, danger))
            assert summary["auc kappa"] == pytest.approx(summary["auc kappa calibrated"])
            assert (run.eval_dir / "diagnostics" / "roc.png").stat().st_size > 0
        else:
            assert summary[f"auc kappa {name}"] is None
    table = (run.eval_dir / "diagnostics" / "kappa_table.md").read_text()
    assert "median kappa prior" in table and "vlmppolag+conf" in table
    rows = (run.eval_dir / "diagnostics" / "kappa_table.csv").read_text().splitlines()
    assert len(rows) == 2 and rows[1].startswith("vlmsafe/CarReach-v0,vlmppolag+conf,run,")
