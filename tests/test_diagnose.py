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
