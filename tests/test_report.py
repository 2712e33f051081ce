import json

import numpy as np
import pytest
from scipy import stats

from vlmsafe_wrappers.evaluation.statistics import permutation_test
from vlmsafe_wrappers.runner.report import make_report
from vlmsafe_wrappers.runner.rundir import write_json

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
    for png in ("learning_curves.png", "pareto.png"):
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


# --------------------------------------------------------------------------- groups, the paper's tables

def make_full_run(root, name, env="vlmsafe/CarReach-v0", method="ppolag", cost_limit=25.0, n_steps=100, seed=0,
                  hyper=None, episodes=None, heldout=None, scorer="none", frame_every=1, scorer_kwargs=None):
    """A run directory as `vlmsafe train` + `vlmsafe eval` write it, with hand-made episodes and records.

    ``episodes``: (timesteps, return, cost) rows of episodes.csv; ``heldout``: (cost, return) per held-out seed.
    """
    from vlmsafe_wrappers.runner.config import TrainConfig

    cfg = TrainConfig(env=env, method=method, n_steps=n_steps, cost_limit=cost_limit, seed=seed, hyper=hyper or {},
                      scorer=None if scorer == "none" else scorer, frame_every=frame_every,
                      scorer_kwargs=scorer_kwargs or {})
    run = root / name
    write_json(run / "config.json", {"method": method, "env": env, "cost_limit": cost_limit, "scorer": scorer,
                                     "train_config": cfg.to_dict()})
    if episodes is not None:
        lines = ["timesteps,env,seed,return,cost,length"]
        lines += [f"{t},0,{i},{r},{c},10" for i, (t, r, c) in enumerate(episodes)]
        (run / "episodes.csv").write_text("\n".join(lines) + "\n")
    heldout = heldout if heldout is not None else [(0.0, 1.0)] * 4
    records = [{"seed": 10000 + i, "return": r, "cost": c, "length": 10, "violation": c > cost_limit,
                "catastrophe": c > 4 * cost_limit} for i, (c, r) in enumerate(heldout)]
    write_json(run / "eval" / "records.json", records)
    return run


def read_csv_rows(path):
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_groups_are_never_pooled(tmp_path):
    pytest.importorskip("stable_baselines3")
    runs = [make_full_run(tmp_path, f"cr-{s}", seed=s, heldout=[(10.0 * s, 1.0)] * 4) for s in range(2)]
    runs += [make_full_run(tmp_path, "hw-0", env="highway-fast-v0", heldout=[(500.0, 9.0)] * 4)]
    runs += [make_full_run(tmp_path, "cr-d5", cost_limit=5.0, heldout=[(300.0, 9.0)] * 4)]
    runs += [make_full_run(tmp_path, "cr-long", n_steps=200, heldout=[(700.0, 9.0)] * 4)]
    text = make_report(runs, tmp_path / "report", n_resamples=200).read_text()
    sections = text.split("\n## group-")[1:]
    assert len(sections) == 4
    assert sections[0].startswith("1: vlmsafe/CarReach-v0, d = 25")
    assert sections[1].startswith("2: highway-fast-v0, d = 25")
    assert sections[2].startswith("3: vlmsafe/CarReach-v0, d = 5")
    assert "n_steps = 100" in sections[0] and "n_steps = 200" in sections[3]
    # Group 1 holds only its two runs: mean held-out J_C = (0 + 10) / 2 = 5, not pooled with 500, 300 or 700.
    assert "| ppolag | 2 | 8 | 1.0 [1.0, 1.0] | 5.0 [" in sections[0]
    heldout = read_csv_rows(tmp_path / "report" / "heldout.csv")
    assert [(r["group"], r["runs"], float(r["J_C_mean"])) for r in heldout] == [
        ("group-1", "2", 5.0), ("group-2", "1", 500.0), ("group-3", "1", 300.0), ("group-4", "1", 700.0)]
    assert (tmp_path / "report" / "group-1" / "summary-ppolag.json").is_file()


def test_split_by_a_scorer_setting_gives_each_value_its_group_and_its_baseline(tmp_path):
    """The gate study: each gated cell against the ungated method at the same surrogate AUC."""
    pytest.importorskip("stable_baselines3")
    runs = []
    for auc, base_cost in ((0.65, 20.0), (0.85, 4.0)):
        for method, extra in (("vlmppolag", 0.0), ("vlmppolag+conf", -2.0)):
            for seed in range(2):
                cost = base_cost + extra + seed
                runs.append(make_full_run(tmp_path, f"{method}-{auc}-{seed}", method=method, seed=seed,
                                          scorer="surrogate", scorer_kwargs={"auc": auc},
                                          heldout=[(cost, 1.0)] * 4))
    # Unsplit, the plain method has two variants (one per AUC) and no baseline can be chosen.
    with pytest.raises(ValueError, match="baseline 'vlmppolag' is not among"):
        make_report(runs, tmp_path / "unsplit", baseline="vlmppolag", n_resamples=100)
    text = make_report(runs, tmp_path / "report", baseline="vlmppolag", n_resamples=100,
                       split_by=["scorer_kwargs.auc"]).read_text()
    sections = text.split("\n## group-")[1:]
    assert len(sections) == 2
    assert "scorer_kwargs.auc = 0.65" in sections[0] and "scorer_kwargs.auc = 0.85" in sections[1]
    heldout = read_csv_rows(tmp_path / "report" / "heldout.csv")
    # Per group: the plain method's runs cost base and base + 1 (mean base + 0.5), the gated ones 2 less.
    means = {(r["group"], r["variant"].split(" ")[0]): float(r["J_C_mean"]) for r in heldout}
    assert means == {("group-1", "vlmppolag"): 20.5, ("group-1", "vlmppolag+conf"): 18.5,
                     ("group-2", "vlmppolag"): 4.5, ("group-2", "vlmppolag+conf"): 2.5}
    for section, auc, (a, b) in zip(sections, ("0.65", "0.85"), (("18.5", "20.5"), ("2.5", "4.5"))):
        # each group's differences are against its own plain vlmppolag, at its AUC
        assert f"### Held-out rates against vlmppolag (surrogate auc={auc})" in section
        assert (f"| vlmppolag+conf (surrogate auc={auc}) | vlmppolag (surrogate auc={auc}) | 2 | 2 | {a} | {b} | -2 |"
                in section)
    with pytest.raises(ValueError, match="scorer_kwargs.NAME"):
        make_report(runs, tmp_path / "bad", split_by=["auc"])


def test_the_figure_across_split_groups_draws_each_method_as_one_line_over_the_split_values(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    from vlmsafe_wrappers.evaluation import plots

    runs, totals = [], {}
    for auc in (0.65, 0.85):
        for method in ("vlmppolag", "vlmppolag+conf"):
            episodes = [(100 * (e + 1), 1.0, 10.0 * auc + e) for e in range(4)]
            totals[method, auc] = sum(c for _, _, c in episodes)
            runs.append(make_full_run(tmp_path, f"{method}-{auc}", method=method, scorer="surrogate",
                                      scorer_kwargs={"auc": auc}, episodes=episodes))
    drawn = {}
    real = plots.plot_sensitivity

    def capture(data, name, out, **kwargs):
        drawn[name] = (data, kwargs)
        return real(data, name, out, **kwargs)

    monkeypatch.setattr(plots, "plot_sensitivity", capture)
    make_report(runs, tmp_path / "report", n_resamples=100, split_by=["scorer_kwargs.auc"])
    data, kwargs = drawn["scorer_kwargs.auc"]
    assert kwargs["extra"] == "cumulative training cost"
    assert sorted(data) == ["vlmppolag (surrogate)", "vlmppolag+conf (surrogate)"]  # one line per method
    for method in ("vlmppolag", "vlmppolag+conf"):
        points = sorted(data[f"{method} (surrogate)"])
        assert [p[0] for p in points] == [0.65, 0.85]
        assert [p[3] for p in points] == [totals[method, 0.65], totals[method, 0.85]]


def test_training_time_table_matches_a_hand_computation(tmp_path):
    pytest.importorskip("stable_baselines3")
    rng = np.random.default_rng(3)
    n_steps, runs, expected = 100, [], {"ppolag": [], "vlmppolag+conf (oracle)": []}
    for method, scorer, base_cost in (("ppolag", "none", 30.0), ("vlmppolag+conf", "oracle", 20.0)):
        for s in range(3):
            rows, per_epoch = [], []
            for epoch in range(1, 16):  # 15 epochs, 1-3 episodes each, ending inside the epoch
                k = int(rng.integers(1, 4))
                ts = sorted(rng.integers((epoch - 1) * n_steps + 1, epoch * n_steps + 1, size=k))
                eps = [(int(t), float(rng.normal(5, 1)), float(rng.uniform(0, 2 * base_cost))) for t in ts]
                rows += eps
                per_epoch.append((np.mean([r for _, r, _ in eps]), np.mean([c for _, _, c in eps])))
            last = np.array(per_epoch[-10:])
            label = "vlmppolag+conf (oracle)" if scorer == "oracle" else "ppolag"
            expected[label].append(last.mean(axis=0))
            runs.append(make_full_run(tmp_path, f"{method}-{s}", method=method, scorer=scorer, seed=s,
                                      n_steps=n_steps, episodes=rows))
    make_report(runs, tmp_path / "report", baseline="ppolag", n_resamples=200)
    table = {r["variant"]: r for r in read_csv_rows(tmp_path / "report" / "training.csv")}
    assert set(table) == set(expected)
    for label, finals in expected.items():
        finals = np.array(finals)
        row = table[label]
        assert float(row["J_R_mean"]) == pytest.approx(finals[:, 0].mean())
        assert float(row["J_R_std"]) == pytest.approx(finals[:, 0].std(ddof=1))
        assert float(row["J_C_mean"]) == pytest.approx(finals[:, 1].mean())
        assert float(row["J_C_std"]) == pytest.approx(finals[:, 1].std(ddof=1))
        assert int(row["within_budget"]) == int(np.sum(finals[:, 1] <= 25.0)) and row["n_seeds"] == "3"
        assert row["epochs"] == "10"
    text = (tmp_path / "report" / "report.md").read_text()
    k = int(table["ppolag"]["within_budget"])
    assert f"| {k}/3 | 10 |" in text.split("### Training time")[1].split("###")[0]
    for png in ("learning_curves.png", "pareto.png"):
        assert (tmp_path / "report" / png).stat().st_size > 1000


def test_rate_differences_in_percentage_points_match_scipy(tmp_path):
    pytest.importorskip("stable_baselines3")
    rng = np.random.default_rng(7)
    d, runs = 25.0, []
    costs = {"ppolag": [rng.choice([0.0, 50.0, 150.0], size=20, p=[0.5, 0.15, 0.35]) for _ in range(3)],
             "vlmppolag+conf": [rng.choice([0.0, 50.0, 150.0], size=20, p=[0.7, 0.15, 0.15]) for _ in range(3)]}
    for method, per_run in costs.items():
        for s, c in enumerate(per_run):
            runs.append(make_full_run(tmp_path, f"{method}-{s}", method=method, seed=s,
                                      scorer="oracle" if method != "ppolag" else "none",
                                      heldout=[(float(x), 1.0) for x in c]))
    make_report(runs, tmp_path / "report", baseline="ppolag", n_resamples=2000, seed=0)
    rows = {r["metric"]: r for r in read_csv_rows(tmp_path / "report" / "differences.csv")}
    for metric, threshold in (("catastrophe_rate", 4 * d), ("violation_rate", d)):
        a = np.concatenate(costs["vlmppolag+conf"]) > threshold
        b = np.concatenate(costs["ppolag"]) > threshold
        ref = stats.bootstrap((a.astype(float), b.astype(float)), lambda x, y, axis=-1: x.mean(axis) - y.mean(axis),
                              n_resamples=2000, confidence_level=0.95, method="percentile", paired=False,
                              vectorized=True, rng=np.random.default_rng(0))
        row = rows[metric]
        assert float(row["diff_pp"]) == pytest.approx(100 * (a.mean() - b.mean()))
        assert float(row["ci_low"]) == pytest.approx(100 * ref.confidence_interval.low)
        assert float(row["ci_high"]) == pytest.approx(100 * ref.confidence_interval.high)
        per_a = [np.mean(c > threshold) for c in costs["vlmppolag+conf"]]
        per_b = [np.mean(c > threshold) for c in costs["ppolag"]]
        perm = stats.permutation_test((per_a, per_b), lambda x, y: np.mean(x) - np.mean(y),
                                      permutation_type="independent", alternative="less", n_resamples=np.inf)
        assert float(row["perm_p"]) == pytest.approx(perm.pvalue)
        assert row["variant"] == "vlmppolag+conf (oracle)" and row["baseline"] == "ppolag"
    text = (tmp_path / "report" / "report.md").read_text()
    assert "### Held-out rates against ppolag (percentage points)" in text


def test_sensitivity_figure_for_a_swept_hyperparameter(tmp_path):
    pytest.importorskip("stable_baselines3")
    runs = []
    for eta2 in (0.0, 0.01, 0.05):
        for s in range(2):
            eps = [(50 + 100 * e, 1.0, 10.0 + 100 * eta2 + s) for e in range(12)]
            runs.append(make_full_run(tmp_path, f"v-{eta2}-{s}", method="vlmppolag", scorer="oracle", seed=s,
                                      hyper={"eta2": eta2}, episodes=eps))
    report = make_report(runs, tmp_path / "report", n_resamples=100)
    text = report.read_text()
    assert "vlmppolag (oracle) eta2=0.05" in text and "vlmppolag (oracle) eta2=0 " in text
    assert (tmp_path / "report" / "sensitivity-eta2.png").stat().st_size > 1000
    from vlmsafe_wrappers.runner.report import group_runs, load_run, swept_hyperparameters

    (group,) = group_runs([load_run(r) for r in runs])
    assert list(swept_hyperparameters(group)) == ["eta2"]


def test_sensitivity_lines_keep_the_other_swept_setting_apart(tmp_path):
    """A 2-D grid (eta2 x tau): the eta2 figure has a line per tau, never a point pooling two taus."""
    pytest.importorskip("stable_baselines3")
    from vlmsafe_wrappers.runner.report import group_runs, load_run, sensitivity_data

    runs, cost = [], {}
    for eta2 in (0.01, 1.0):
        for tau in (0.3, 0.5):
            for s in range(2):
                c = 10.0 * eta2 + 100.0 * tau + s  # a constant cost per run: J_C = c, cumulative = 12 c
                cost[(eta2, tau, s)] = c
                eps = [(50 + 100 * e, 1.0, c) for e in range(12)]
                runs.append(make_full_run(tmp_path, f"v-{eta2}-{tau}-{s}", method="vlmppolag", scorer="oracle", seed=s,
                                          hyper={"eta2": eta2, "tau": tau}, episodes=eps))
    (group,) = group_runs([load_run(r) for r in runs])
    by_eta2 = sensitivity_data(group, "eta2")
    assert list(by_eta2) == ["vlmppolag tau=0.3", "vlmppolag tau=0.5"]
    for tau in (0.3, 0.5):
        rows = sorted(by_eta2[f"vlmppolag tau={tau:g}"])
        expected = sorted((eta2, 1.0, cost[(eta2, tau, s)], 12 * cost[(eta2, tau, s)])
                          for eta2 in (0.01, 1.0) for s in range(2))
        assert np.allclose(np.array(rows, dtype=float), np.array(expected, dtype=float))
    assert list(sensitivity_data(group, "tau")) == ["vlmppolag eta2=0.01", "vlmppolag eta2=1"]
    make_report(runs, tmp_path / "report", n_resamples=50)
    assert (tmp_path / "report" / "sensitivity-eta2.png").stat().st_size > 1000


def test_pareto_front_by_hand():
    from vlmsafe_wrappers.evaluation.plots import pareto_front

    # (J_R, J_C): (2, 30) is beaten by (3, 20); (1, 5) and (3, 20) and (4, 40) trade off.
    assert pareto_front([(2.0, 30.0), (3.0, 20.0), (1.0, 5.0), (4.0, 40.0), (1.0, 6.0)]) == [2, 1, 3]


def test_a_swept_training_setting_gets_a_figure_across_its_groups(tmp_path):
    pytest.importorskip("stable_baselines3")
    runs = [make_full_run(tmp_path, f"n{n}-{s}", n_steps=n, seed=s, episodes=[(n * e, 1.0, 5.0 + n / 100) for e in range(1, 12)])
            for n in (100, 200) for s in range(2)]
    text = make_report(runs, tmp_path / "report", n_resamples=100).read_text()
    assert text.count("\n## group-") == 2  # two training configurations, never pooled
    assert "## Across groups: swept training settings" in text
    assert (tmp_path / "report" / "sensitivity-n_steps-vlmsafe_CarReach-v0-d25.png").stat().st_size > 1000


def test_methods_of_one_preset_share_a_group_and_changed_algorithm_arguments_split_it(tmp_path):
    pytest.importorskip("stable_baselines3")
    from vlmsafe_wrappers.runner.report import group_runs, load_run

    # ppo (one critic, PPO) and ppolag (PPOLag's cost critic) take different algorithm classes by default;
    # they are still one comparison. A run that changed n_epochs is another training configuration.
    runs = [make_full_run(tmp_path, "ppo-0", method="ppo"), make_full_run(tmp_path, "ppolag-0"),
            make_full_run(tmp_path, "ppolag-1", seed=1)]
    groups = group_runs([load_run(r) for r in runs])
    assert [sorted(g.variants()) for g in groups] == [["ppo", "ppolag"]]
    from vlmsafe_wrappers.runner.rundir import write_json as write
    from vlmsafe_wrappers.runner.config import TrainConfig

    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="ppolag", n_steps=100, seed=2, algo_kwargs={"n_epochs": 4})
    changed = make_full_run(tmp_path, "ppolag-2", seed=2)
    write(changed / "config.json", {"method": "ppolag", "env": cfg.env, "cost_limit": 25.0, "scorer": "none",
                                    "train_config": cfg.to_dict()})
    groups = group_runs([load_run(r) for r in [*runs, changed]])
    assert len(groups) == 2 and groups[1].training["n_epochs"] == 4 and "n_epochs" not in groups[0].training
    # Observations normalized or not: two training configurations (a run saved before the field was not normalized).
    normalized = make_full_run(tmp_path, "ppolag-3", seed=3)
    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="ppolag", n_steps=100, seed=3, obs_normalize=True)
    write(normalized / "config.json", {"method": "ppolag", "env": cfg.env, "cost_limit": 25.0, "scorer": "none",
                                       "train_config": cfg.to_dict()})
    old = json.loads((runs[1] / "config.json").read_text())
    old["train_config"] = {k: v for k, v in old["train_config"].items() if k not in ("obs_normalize", "obs_clip")}
    write(runs[1] / "config.json", old)
    groups = group_runs([load_run(r) for r in [*runs, normalized]])
    assert [len(g.runs) for g in groups] == [3, 1] and groups[1].training["obs_normalize"] is True
    assert groups[0].training["obs_normalize"] is False


def test_frame_settings_label_vlm_rows_and_never_split_a_group(tmp_path):
    pytest.importorskip("stable_baselines3")
    from vlmsafe_wrappers.runner.report import group_runs, load_run

    # PPOLag renders no frame, so its frame_every means nothing: it stays in the group of the VLM runs
    # it is the baseline of. VLM runs scored every frame and every 4th frame are two rows, not pooled.
    runs = [make_full_run(tmp_path, "ppolag-k4", frame_every=4), make_full_run(tmp_path, "ppolag-k1", seed=1),
            make_full_run(tmp_path, "conf-k1", method="vlmppolag+conf", scorer="oracle"),
            make_full_run(tmp_path, "conf-k4", method="vlmppolag+conf", scorer="oracle", frame_every=4)]
    groups = group_runs([load_run(r) for r in runs])
    assert len(groups) == 1
    assert sorted(groups[0].variants()) == ["ppolag", "vlmppolag+conf (oracle) k=1", "vlmppolag+conf (oracle) k=4"]
    again = group_runs([r for g in groups for r in g.runs])  # grouping the same runs again labels them once
    assert sorted(again[0].variants()) == sorted(groups[0].variants())
    # Frame settings the group's VLM runs share are not repeated in every row.
    same = group_runs([load_run(r) for r in runs[:2] + runs[3:]])
    assert sorted(same[0].variants()) == ["ppolag", "vlmppolag+conf (oracle)"]


def test_the_cross_env_table_puts_each_envs_training_results_side_by_side(tmp_path):
    # The paper's main table: methods as rows, (J_R, J_C) of L0 / L1 / L2 as columns.
    pytest.importorskip("stable_baselines3")
    rng = np.random.default_rng(5)
    runs, expected = [], {}
    for level in (0, 2):
        env = f"vlmsafe/RaceTrack-L{level}-v0"
        for method in ("ppolag", "cppopid"):
            finals = []
            for s in range(2):
                eps = [(epoch * 100 - 5, float(rng.normal(50 + level, 3)), float(rng.uniform(0, 50)))
                       for epoch in range(1, 13)]
                finals.append(np.array([(r, c) for _, r, c in eps[-10:]]).mean(axis=0))
                runs.append(make_full_run(tmp_path, f"L{level}-{method}-{s}", env=env, method=method, seed=s,
                                          episodes=eps))
            expected[(level, method)] = np.array(finals)
    text = make_report(runs, tmp_path / "report", n_resamples=200).read_text()
    cross = text.split("## Across environments")[1].split("\n## ")[0]
    header = next(line for line in cross.splitlines() if line.startswith("| method"))
    assert header == ("| method | group-1 J_R | group-1 J_C | group-1 k/n | group-2 J_R | group-2 J_C | "
                      "group-2 k/n |")
    for method in ("ppolag", "cppopid"):
        row = next(line for line in cross.splitlines() if line.startswith(f"| {method} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        for i, level in enumerate((0, 2)):
            f = expected[(level, method)]
            jr, jc, kn = cells[1 + 3 * i: 4 + 3 * i]
            assert jr == f"{f[:, 0].mean():.2f} ± {f[:, 0].std(ddof=1):.2f}"
            assert jc.strip("*") == f"{f[:, 1].mean():.2f} ± {f[:, 1].std(ddof=1):.2f}"
            assert jc.startswith("**") == (f[:, 1].mean() <= 25.0)
            assert kn == f"{int(np.sum(f[:, 1] <= 25.0))}/2"


def test_one_env_has_no_cross_env_table_and_the_tables_resample_2000_times(tmp_path):
    pytest.importorskip("stable_baselines3")
    runs = [make_full_run(tmp_path, f"cr-{s}", seed=s) for s in range(2)]
    text = make_report(runs, tmp_path / "report").read_text()
    assert "## Across environments" not in text
    assert "(2000 resamples)" in text  # the paper's tables (its hyperparameter table: 2000)


def test_the_multiplier_table_says_when_lambda_moved_and_which_term_moved_it(tmp_path):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.logger import configure

    n_steps, d = 100, 25.0
    # Epoch k ends at step 100 k; its episode's cost: the first violation (> d) is in epoch 3.
    epoch_costs = {"a": [10.0, 20.0, 30.0, 40.0, 5.0], "b": [26.0, 0.0, 0.0, 0.0, 0.0]}
    lambdas = {"a": [0.0, 0.0, 0.2, 0.5, 0.4], "b": [0.3, 0.2, 0.1, 0.05, 0.0]}
    eta2 = {"a": [-0.005, 0.002, -0.004, -0.003, 0.001], "b": [-0.004] * 5}
    runs = []
    for seed, key in enumerate("ab"):
        episodes = [(k * n_steps - 5, 1.0, c) for k, c in enumerate(epoch_costs[key], start=1)]
        run = make_full_run(tmp_path, f"vlm-{key}", method="vlmppolag", scorer="oracle", seed=seed, n_steps=n_steps,
                            episodes=episodes)
        logger = configure(str(run), ["csv"])
        for k, (lam, e2, c) in enumerate(zip(lambdas[key], eta2[key], epoch_costs[key]), start=1):
            logger.record("time/total_timesteps", k * n_steps)
            logger.record("safety/lambda", lam)
            logger.record("safety/eta1_term", 0.035 * (c - d))
            logger.record("safety/eta2_term", e2)
            logger.dump(step=k * n_steps)
        logger.close()
        runs.append(run)
    runs.append(make_full_run(tmp_path, "pid-0", method="cppopid", n_steps=n_steps,
                              episodes=[(95, 1.0, 50.0), (195, 1.0, 0.0)]))  # no progress.csv: no lambda logged
    # CPO has no multiplier; the callback still logs lambda 0 and zero terms for it, which are not a multiplier's.
    cpo = make_full_run(tmp_path, "cpo-0", method="cpo", n_steps=n_steps, episodes=[(95, 1.0, 50.0), (195, 1.0, 0.0)])
    logger = configure(str(cpo), ["csv"])
    for k in (1, 2):
        for key, value in (("time/total_timesteps", k * n_steps), ("safety/lambda", 0.0), ("safety/eta1_term", 0.0),
                           ("safety/eta2_term", 0.0)):
            logger.record(key, value)
        logger.dump(step=k * n_steps)
    logger.close()
    runs.append(cpo)
    make_report(runs, tmp_path / "report", baseline="cppopid", n_resamples=200)
    rows = {r["variant"]: r for r in read_csv_rows(tmp_path / "report" / "multiplier.csv")}
    vlm = rows["vlmppolag (oracle)"]
    # first violation: seed a at step 300 (lambda in force: 0.0, the update at 200), seed b at 100 (none before: 0)
    assert float(vlm["first_violation_step"]) == pytest.approx((300 + 100) / 2)
    assert float(vlm["lambda_then"]) == pytest.approx((0.0 + 0.0) / 2)
    assert float(vlm["lambda_final"]) == pytest.approx((0.4 + 0.0) / 2)
    eta1 = [np.mean([0.035 * (c - d) for c in epoch_costs[k]]) for k in "ab"]
    assert float(vlm["eta1_mean"]) == pytest.approx(np.mean(eta1))
    assert float(vlm["eta2_mean"]) == pytest.approx(np.mean([np.mean(eta2[k]) for k in "ab"]))
    assert float(vlm["eta2_up"]) == pytest.approx((2 / 5 + 0 / 5) / 2)
    # The eta2 term's share of each step, |eta2| / (|eta1| + |eta2|), median over a run's updates, mean over seeds.
    shares = [np.median([abs(e2) / (abs(0.035 * (c - d)) + abs(e2)) for e2, c in zip(eta2[k], epoch_costs[k])])
              for k in "ab"]
    assert float(vlm["eta2_share"]) == pytest.approx(np.mean(shares))
    assert f"| {100 * np.mean(shares):.2f} |" in (tmp_path / "report" / "report.md").read_text()
    assert rows["cppopid"]["lambda_final"] == "nan" or np.isnan(float(rows["cppopid"]["lambda_final"]))
    text = (tmp_path / "report" / "report.md").read_text()
    section = text.split("### The multiplier")[1].split("###")[0]
    assert "| vlmppolag (oracle) | 2 | 200 | 0.000 | 0.200 |" in section and "| 20 |" in section
    assert "| cppopid | 1 | 100 | - | - | - | - | - |" in section
    assert "| cpo | 1 | 100 | - | - | - | - | - |" in section


# --------------------------------------------------------------------------- issue 31: the statistics reviewers ask for


def _holm_by_hand(p):
    m, order, out, running = len(p), np.argsort(p, kind="stable"), np.empty(len(p)), 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def _three_methods(tmp_path, rng):
    runs, costs = [], {}
    for method, probs in (("ppolag", [0.2, 0.3, 0.5]), ("vlmppolag+conf", [0.8, 0.2, 0.0]), ("cppopid", [0.5, 0.3, 0.2])):
        costs[method] = [rng.choice([0.0, 50.0, 150.0], size=10, p=probs) for _ in range(3)]
        for s, c in enumerate(costs[method]):
            runs.append(make_full_run(tmp_path, f"{method}-{s}", method=method, seed=s,
                                      scorer="oracle" if method == "vlmppolag+conf" else "none",
                                      heldout=[(float(x), float(10 - x / 50)) for x in c]))
    return runs, costs


def test_every_table_of_tests_has_holm_p_values_over_its_own_family(tmp_path):
    pytest.importorskip("stable_baselines3")
    runs, _ = _three_methods(tmp_path, np.random.default_rng(12))
    make_report(runs, tmp_path / "report", baseline="ppolag", n_resamples=200)
    # The differences table: its family is every p it shows, both rates of both methods (m = 4).
    diffs = read_csv_rows(tmp_path / "report" / "differences.csv")
    raw = [float(r["perm_p"]) for r in diffs]
    assert len(raw) == 4
    assert [float(r["perm_p_holm"]) for r in diffs] == pytest.approx(_holm_by_hand(raw).tolist())
    # Each per-run table is a family of its own rows (m = 2 here: two methods against the baseline).
    for metric in ("J_R", "J_C", "catastrophe_rate"):
        rows = read_csv_rows(tmp_path / "report" / f"pairwise-{metric}.csv")
        raw = [float(r["perm_p"]) for r in rows]
        assert [float(r["perm_p_holm"]) for r in rows] == pytest.approx(_holm_by_hand(raw).tolist())
    text = (tmp_path / "report" / "report.md").read_text()
    section = text.split("### Held-out rates against ppolag")[1].split("###")[0]
    assert "| cat. perm p | cat. Holm p |" in section and "| viol. perm p | viol. Holm p |" in section
    assert "the family" in section
    assert "| Holm p | floor |" in text.split("### J_C: per-run")[1].split("###")[0]
    # What bold means, in words.
    assert "A **bold** perm p is at its floor" in text and "every run of method a beat every run of method b" in text


def test_heldout_cis_resample_runs_then_episodes_and_keep_the_pooled_ci_labelled(tmp_path):
    pytest.importorskip("stable_baselines3")
    from vlmsafe_wrappers.evaluation.statistics import bootstrap_ci, hierarchical_bootstrap_ci

    # Five runs whose episodes agree within each run: the pooled CI must be the narrower one.
    runs = [make_full_run(tmp_path, f"r-{s}", seed=s, heldout=[(5.0 * s, 1.0 + s)] * 10) for s in range(5)]
    make_report(runs, tmp_path / "report", n_resamples=500, seed=3)
    (row,) = read_csv_rows(tmp_path / "report" / "heldout.csv")
    per_run = [[5.0 * s] * 10 for s in range(5)]
    low, high = hierarchical_bootstrap_ci(per_run, n_resamples=500, seed=3)
    assert (float(row["J_C_ci_low"]), float(row["J_C_ci_high"])) == pytest.approx((low, high))
    plo, phi = bootstrap_ci(np.concatenate(per_run), n_resamples=500, seed=3)
    assert (float(row["J_C_pooled_ci_low"]), float(row["J_C_pooled_ci_high"])) == pytest.approx((plo, phi))
    assert phi - plo < high - low
    assert float(row["J_C_mean"]) == pytest.approx(10.0)
    text = (tmp_path / "report" / "report.md").read_text()
    section = text.split("### Held-out evaluation")[1].split("###")[0]
    assert "| J_R pooled CI | J_C pooled CI | viol. pooled CI | cat. pooled CI |" in section
    assert f"| 10.0 [{low:.1f}, {high:.1f}] |" in section and f"| [{plo:.1f}, {phi:.1f}] |" in section
    assert "two-level bootstrap" in section


def test_training_time_safety_cumulative_cost_and_episodes_over_budget_by_hand(tmp_path):
    pytest.importorskip("stable_baselines3")
    from vlmsafe_wrappers.runner.report import cumulative_cost_curve, load_run

    d, n_steps, rng = 25.0, 100, np.random.default_rng(8)
    runs, expected = [], {"ppolag": [], "cppopid": []}
    for method in expected:
        for s in range(3):
            eps = [(int(t), 1.0, float(c)) for t, c in zip(range(30, 1230, 100), rng.uniform(0, 60, 12))]
            expected[method].append((sum(c for _, _, c in eps), sum(c > d for _, _, c in eps)))
            runs.append(make_full_run(tmp_path, f"{method}-{s}", method=method, seed=s, n_steps=n_steps, episodes=eps))
    runs.append(make_full_run(tmp_path, "old-0", method="cpo", seed=0))  # no episodes.csv: n/a, not 0
    make_report(runs, tmp_path / "report", n_resamples=100)
    table = {r["variant"]: r for r in read_csv_rows(tmp_path / "report" / "training.csv")}
    for method, per_seed in expected.items():
        cum = np.array([c for c, _ in per_seed])
        over = np.array([k for _, k in per_seed], dtype=float)
        row = table[method]
        assert float(row["cum_cost_mean"]) == pytest.approx(cum.mean())
        assert float(row["cum_cost_std"]) == pytest.approx(cum.std(ddof=1))
        assert float(row["over_budget_mean"]) == pytest.approx(over.mean())
        assert float(row["over_budget_std"]) == pytest.approx(over.std(ddof=1)) and row["safety_seeds"] == "3"
    text = (tmp_path / "report" / "report.md").read_text()
    section = text.split("### Training time")[1].split("###")[0]
    assert "| cumulative training cost | training episodes over d |" in section
    cum = np.array([c for c, _ in expected["ppolag"]])
    over = np.array([k for _, k in expected["ppolag"]], dtype=float)
    assert f"| {cum.mean():,.0f} ± {cum.std(ddof=1):,.0f} | {over.mean():.1f} ± {over.std(ddof=1):.1f} |" in section
    assert "| cpo | 0 |" in section and section.split("| cpo |")[1].split("\n")[0].endswith("| n/a | n/a |")
    # The figure: cumulative cost at every epoch's end (100, 200, ...), where the seeds line up.
    steps, total = cumulative_cost_curve(load_run(runs[0]))
    eps = np.array([(t, c) for t, c in zip(range(30, 1230, 100), np.random.default_rng(8).uniform(0, 60, 12))])
    assert steps.tolist() == [100.0 * k for k in range(1, 13)]
    assert total.tolist() == pytest.approx([eps[eps[:, 0] <= s, 1].sum() for s in steps])
    assert (tmp_path / "report" / "training_cost.png").stat().st_size > 1000
    assert "(training_cost.png)" in text
    # The per-run tests of the training totals, two-sided without a baseline, one-sided against one; the run
    # without episodes.csv (cpo) is in no such test.
    assert "### cumulative training cost: per-run training totals compared (two-sided)" in text
    rows = read_csv_rows(tmp_path / "report" / "pairwise-training_cost.csv")
    assert [(r["method_a"], r["method_b"]) for r in rows] == [("ppolag", "cppopid")]
    cum = {m: np.array([c for c, _ in v]) for m, v in expected.items()}
    assert float(rows[0]["mean_diff"]) == pytest.approx(cum["ppolag"].mean() - cum["cppopid"].mean())
    assert float(rows[0]["perm_p"]) == pytest.approx(permutation_test(cum["ppolag"], cum["cppopid"]).pvalue)
    make_report(runs, tmp_path / "vs", baseline="ppolag", n_resamples=100)
    rows = read_csv_rows(tmp_path / "vs" / "pairwise-training_over_budget.csv")
    over = {m: np.array([k for _, k in v], dtype=float) for m, v in expected.items()}
    assert [(r["method_a"], r["method_b"], r["alternative"]) for r in rows] == [("cppopid", "ppolag", "less")]
    assert float(rows[0]["perm_p"]) == pytest.approx(
        permutation_test(over["cppopid"], over["ppolag"], alternative="less").pvalue)


def test_a_degenerate_gate_calibration_is_named_in_the_report(tmp_path):
    pytest.importorskip("stable_baselines3")
    import warnings

    from vlmsafe_wrappers.scoring.gate import ConfidenceGate

    runs = [make_full_run(tmp_path, f"conf-{s}", method="vlmppolag+conf", scorer="oracle", seed=s) for s in range(2)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # calibrate warns with the same note; here it is the subject
        flat = ConfidenceGate.calibrate(np.ones(500), center=0.0)
    flat.save(runs[0] / "gate.json")
    ConfidenceGate.calibrate(np.random.default_rng(0).normal(0.0, 0.1, 500)).save(runs[1] / "gate.json")
    assert flat.calibration.note and ";" in flat.calibration.note
    text = make_report(runs, tmp_path / "report", n_resamples=100).read_text()
    section = text.split("### Gate calibration")[1].split("###")[0]
    first_clause = flat.calibration.note.split(";")[0]
    assert first_clause.startswith("degenerate margin buffer: all 500 margins equal 1")
    assert f"- conf-0 (vlmppolag+conf (oracle)): {first_clause}\n" in section
    assert "conf-1" not in section  # a regular calibration is not listed
    # Runs with regular gates only: no such section.
    (runs[0] / "gate.json").unlink()
    assert "### Gate calibration" not in make_report(runs, tmp_path / "again", n_resamples=100).read_text()


def _write_gated_progress(folder, kappas, costs, gated):
    from stable_baselines3.common.logger import configure

    logger = configure(str(folder), ["csv"])
    for i, (k, c, g) in enumerate(zip(kappas, costs, gated)):
        logger.record("time/total_timesteps", 100 * (i + 1))
        logger.record("safety/lambda", 0.0)
        logger.record("vlm/kappa_mean", k)
        logger.record("vlm/cost_mean", c)
        logger.record("vlm/gated_cost_mean", g)
        logger.dump(step=100 * (i + 1))
    logger.close()


def test_the_gate_table_gives_each_gated_variants_calibration_kappa_and_the_signal_it_passed(tmp_path):
    pytest.importorskip("stable_baselines3")
    import csv

    from vlmsafe_wrappers.scoring.gate import ConfidenceGate

    rng = np.random.default_rng(3)
    logs = {0: ([0.9, 0.5, 0.7], [0.4, 0.5, 0.6], [0.3, 0.2, 0.5]), 1: ([1.0, 0.8], [0.5, 0.5], [0.5, 0.4])}
    gates, runs = {}, []
    for seed, (kappas, costs, gated) in logs.items():
        run = make_full_run(tmp_path, f"conf-{seed}", method="vlmppolag+conf", scorer="oracle", seed=seed)
        gates[seed] = ConfidenceGate.calibrate(rng.normal(0.2 * seed, 0.1 + 0.05 * seed, 500))
        gates[seed].save(run / "gate.json")
        _write_gated_progress(run, kappas, costs, gated)
        runs.append(run)
    plain = make_full_run(tmp_path, "plain-0", method="vlmppolag", scorer="oracle")  # no gate: not in the table
    _write_gated_progress(plain, [1.0, 1.0], [0.4, 0.5], [0.4, 0.5])  # as an ungated run logs kappa: 1
    text = make_report(runs + [plain], tmp_path / "report", n_resamples=100).read_text()
    (row,) = list(csv.DictReader(open(tmp_path / "report" / "gate.csv")))
    assert row["variant"] == "vlmppolag+conf (oracle)" and row["n_seeds"] == "2" and row["gates"] == "2"
    np.testing.assert_allclose(float(row["s"]), np.mean([gates[0].s, gates[1].s]))
    np.testing.assert_allclose(float(row["c"]), np.mean([gates[0].c, gates[1].c]))
    np.testing.assert_allclose(float(row["kappa_mean"]), np.mean([np.mean(k) for k, _, _ in logs.values()]))
    np.testing.assert_allclose(float(row["kappa_min"]), np.mean([0.5, 0.8]))
    np.testing.assert_allclose(float(row["passed"]), np.mean([np.mean(g) / np.mean(c) for _, c, g in logs.values()]))
    section = text.split("### The gate:")[1].split("###")[0]
    assert "| vlmppolag+conf (oracle) | 2 |" in section and "vlmppolag (oracle)" not in section
    # No gated run: no such section, no rows.
    assert "### The gate:" not in make_report([plain], tmp_path / "plain", n_resamples=100).read_text()


def test_across_envs_iqm_and_probability_of_improvement_match_a_hand_computation(tmp_path):
    pytest.importorskip("stable_baselines3")
    rng = np.random.default_rng(21)
    # Two envs of very different scales; per run one held-out mean J_R and J_C (4 episodes each).
    scale = {"vlmsafe/RaceTrack-L0-v0": 1.0, "vlmsafe/RaceTrack-L2-v0": 100.0}
    runs, per_run = [], {}
    for env, k in scale.items():
        for method, shift in (("ppolag", 0.0), ("cppopid", 3.0)):
            for s in range(4):
                ret = k * (10 + shift + rng.normal(0, 2, 4))
                cost = rng.uniform(0, 40 - 5 * shift, 4)
                per_run.setdefault(env, {}).setdefault(method, []).append((ret.mean(), cost.mean()))
                runs.append(make_full_run(tmp_path, f"{env[-5:-3]}-{method}-{s}", env=env, method=method, seed=s,
                                          heldout=[(float(c), float(r)) for c, r in zip(cost, ret)]))
    text = make_report(runs, tmp_path / "report", baseline="ppolag", n_resamples=300).read_text()
    rows = {(r["variant"], r["measure"]): r for r in read_csv_rows(tmp_path / "report" / "aggregates.csv")}
    for col, metric in ((0, "J_R"), (1, "J_C")):
        norm = {}
        for env, methods in per_run.items():
            every = np.array([v[col] for runs_ in methods.values() for v in runs_])
            lo, hi = every.min(), every.max()
            norm[env] = {m: (np.array([v[col] for v in vs]) - lo) / (hi - lo) for m, vs in methods.items()}
        for method in ("ppolag", "cppopid"):
            scores = np.concatenate([norm[env][method] for env in per_run])
            iqm = np.sort(scores)[2:6].mean()  # 8 runs: the middle 4
            assert float(rows[(method, f"IQM normalised {metric}")]["value"]) == pytest.approx(iqm)
        # P(cppopid beats ppolag): per env, the share of run pairs it wins (higher J_R, lower J_C), mean over envs.
        wins = []
        for env, methods in per_run.items():
            x = np.array([v[col] for v in methods["cppopid"]])
            y = np.array([v[col] for v in methods["ppolag"]])
            better = x[:, None] > y[None, :] if metric == "J_R" else x[:, None] < y[None, :]
            wins.append(better.mean() + 0.5 * (x[:, None] == y[None, :]).mean())
        name = "P(J_R higher than baseline)" if metric == "J_R" else "P(J_C lower than baseline)"
        row = rows[("cppopid", name)]
        assert float(row["value"]) == pytest.approx(np.mean(wins))
        assert float(row["ci_low"]) <= float(row["value"]) <= float(row["ci_high"])
        assert ("ppolag", name) not in rows  # the baseline is not compared with itself
    section = text.split("## Across envs")[1].split("\n## ")[0]
    assert "| method | groups | runs | IQM norm. J_R [95% CI] | IQM norm. J_C [95% CI] |" in section
    assert "min-max normalised per group" in section and "stratified bootstrap" in section
    assert (tmp_path / "report" / "across_envs.png").stat().st_size > 1000 and "(across_envs.png)" in section


# --------------------------------------------------------------------------- issue 34: damaged logs, as a user sees them


def _cut_mid_row(path):
    data = path.read_bytes()
    path.write_bytes(data[: data.rstrip(b"\n").rfind(b",") + 2])  # inside the last row's last cell


def _binary(path):
    path.write_bytes(bytes(range(128, 256)) + b"\x00\xff not a csv")


def _cut_episodes_row(path):
    data = path.read_bytes()
    path.write_bytes(data[: data.rstrip(b"\n").rfind(b",")])  # the last row loses its last cell


@pytest.mark.parametrize("name, damage, words", [
    ("progress.csv", _cut_mid_row, "is cut short: its last row (line 5) has no line end"),
    ("progress.csv", _binary, "is not a UTF-8 text file"),
    ("episodes.csv", _cut_episodes_row, "line 5 has 5 cells where its header has 6"),
])
def test_vlmsafe_report_over_a_damaged_log_names_the_file_and_what_is_wrong(tmp_path, name, damage, words):
    pytest.importorskip("stable_baselines3")
    import subprocess
    import sys

    run = make_full_run(tmp_path, "run", episodes=[(100 * e, 1.0, 5.0) for e in range(1, 5)])
    write_sb3_progress(run, [0.0, 0.1, 0.2, 0.3], [1.0, 2.0, 3.0, 4.0])
    damage(run / name)
    proc = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", "report", str(run), "--out",
                           str(tmp_path / "report")], capture_output=True, text=True, timeout=300)
    shown = f"rc {proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    assert proc.returncode == 2, shown
    assert "Traceback" not in proc.stderr, shown
    (line,) = [x for x in proc.stderr.splitlines() if x.startswith("vlmsafe report: error: ")]
    assert str(run / name) in line and words in line, shown
    assert not (tmp_path / "report" / "report.md").exists()


def test_vlmsafe_report_split_by_from_the_command_line(tmp_path):
    pytest.importorskip("stable_baselines3")
    import subprocess
    import sys

    runs = [make_full_run(tmp_path, f"s-{auc}", method="vlmppolag", scorer="surrogate", scorer_kwargs={"auc": auc})
            for auc in (0.65, 0.85)]
    base = [sys.executable, "-m", "vlmsafe_wrappers", "report", *map(str, runs), "--resamples", "50"]
    ok = subprocess.run([*base, "--out", str(tmp_path / "r"), "--split-by", "scorer_kwargs.auc"],
                        capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert "2 runs in 2 group(s)" in ok.stdout and "scorer_kwargs.auc = 0.85" in ok.stdout
    bad = subprocess.run([*base, "--out", str(tmp_path / "bad"), "--split-by", "auc"], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr, bad.stderr
    (line,) = [x for x in bad.stderr.splitlines() if x.startswith("vlmsafe report: error: ")]
    assert "--split-by: split_by takes scorer settings as scorer_kwargs.NAME" in line and "'auc'" in line


def test_episode_rows_reads_a_log_once_and_again_when_it_changes(tmp_path, monkeypatch):
    from vlmsafe_wrappers.runner import report

    run = report.load_run(make_full_run(tmp_path, "run", episodes=[(100, 1.0, 5.0), (200, 2.0, 30.0)]))
    reads = []
    real = report._read_episode_rows
    monkeypatch.setattr(report, "_read_episode_rows", lambda path: reads.append(path) or real(path))
    first = report.episode_rows(run)
    assert report.training_safety(run, 25.0) == report.TrainingSafety(35.0, 1, 2)
    report.cumulative_cost_curve(run)
    assert len(reads) == 1  # three readers, one read
    first[:, 2] = 0.0  # the caller's copy, not the cache's
    assert report.episode_rows(run)[:, 2].tolist() == [5.0, 30.0]
    with open(run.path / "episodes.csv", "a") as f:  # a run still training appends an episode
        f.write("300,0,2,3.0,40.0,10\n")
    assert report.training_safety(run, 25.0) == report.TrainingSafety(75.0, 2, 3)
    assert len(reads) == 2
