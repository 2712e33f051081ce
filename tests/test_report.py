import json

import numpy as np
import pytest
from scipy import stats

from vlmsafe_wrappers.evaluation.report import make_report
from vlmsafe_wrappers.rundir import write_json

from test_plots import write_sb3_progress


def make_run(root, name, method, costs, returns, lambdas=None):
    run = root / name
    write_json(run / "config.json", {"method": method, "cost_limit": 25.0})
    records = [{"seed": 10000 + i, "return": r, "cost": c, "length": 10, "violation": c > 25, "catastrophe": c > 100}
               for i, (c, r) in enumerate(zip(costs, returns))]
    write_json(run / "eval" / "records.json", records)
    if lambdas is not None:
        write_sb3_progress(run, lambdas, costs[: len(lambdas)])
    return run


def test_report_table_tests_and_figures(tmp_path):
    pytest.importorskip("stable_baselines3")
    rng = np.random.default_rng(0)
    runs, ours_means, base_means = [], [], []
    for i in range(3):
        ours = rng.uniform(5, 20, 4)
        base = rng.uniform(30, 120, 4)
        ours_means.append(ours.mean())
        base_means.append(base.mean())
        runs.append(make_run(tmp_path, f"ours-{i}", "vlmppolag+conf", ours, [10.0] * 4, lambdas=[0.0, 0.1, 0.2]))
        runs.append(make_run(tmp_path, f"base-{i}", "ppolag", base, [12.0] * 4, lambdas=[0.0, 0.05, 0.1]))
    report = make_report(runs, tmp_path / "report", baseline="ppolag", n_resamples=500)
    text = report.read_text()
    assert "| vlmppolag+conf | 3 | 12 |" in text and "| ppolag | 3 | 12 |" in text
    # Every per-run mean cost of ours is below every baseline run: the exact one-sided floor 1/C(6,3) = 0.05.
    expected = stats.permutation_test((ours_means, base_means), lambda a, b: np.mean(a) - np.mean(b),
                                      permutation_type="independent", alternative="less", n_resamples=np.inf).pvalue
    assert expected == pytest.approx(0.05)
    assert "**0.05**" in text.split("## J_C")[1].split("##")[0]
    summary = json.loads((tmp_path / "report" / "summary-ppolag.json").read_text())
    all_base = [c for run in runs if run.name.startswith("base")
                for c in (r["cost"] for r in json.loads((run / "eval" / "records.json").read_text()))]
    assert summary["pooled"]["metrics"]["J_C"]["mean"] == pytest.approx(np.mean(all_base))
    for png in ("lambda.png", "learning_curves.png"):
        assert (tmp_path / "report" / png).stat().st_size > 1000 and f"({png})" in text


def test_report_errors(tmp_path):
    run = make_run(tmp_path, "a", "ppo", [1.0], [1.0])
    with pytest.raises(ValueError, match="baseline 'ppolag' is not among"):
        make_report([run], tmp_path / "out", baseline="ppolag")
    (run / "eval" / "records.json").unlink()
    with pytest.raises(FileNotFoundError, match="vlmsafe eval"):
        make_report([run], tmp_path / "out")
    with pytest.raises(FileNotFoundError, match="not a run directory"):
        make_report([tmp_path / "nothing"], tmp_path / "out")
