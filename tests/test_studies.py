"""The study files of examples/studies/ keep working: each full study resolves, its smoke variant runs.

The studies themselves are deliverables (docs/results.md), not tests: nothing here asserts a learning
result or a time.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray")
pytest.importorskip("stable_baselines3")

from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402
from vlmsafe_wrappers.runner.sweep import SweepConfig, SweepConfigError  # noqa: E402

STUDIES = Path(__file__).parent.parent / "examples" / "studies"


@pytest.mark.parametrize("name, n_trials", [("omnisafe_halfcheetah.yaml", 15), ("omnisafe_halfcheetah_rev3.yaml", 10),
                                            ("omnisafe_walker2d.yaml", 6), ("omnisafe_first_order.yaml", 9),
                                            ("paper_comparison_oracle.yaml", 40),
                                            ("mechanisms_anticipation.yaml", 30), ("mechanisms_baseline.yaml", 5),
                                            ("mechanisms_gate.yaml", 30)])
def test_each_full_study_resolves_every_trial(name, n_trials):
    sweep = SweepConfig.load(STUDIES / name)
    trials = sweep.trials()
    assert len(trials) == n_trials
    for trial in trials:
        TrainConfig.from_dict(dict(trial.train_config))  # every trial is a valid configuration


def test_the_halfcheetah_logs_in_git_are_finished_trials_of_its_sweep_file():
    # Round 5's runs (docs/results/omnisafe-halfcheetah) trained the omnisafe preset before revision 3:
    # the sweep file names that preset (omnisafe-rev2), so a sweep into a copy of the logs skips them.
    from vlmsafe_wrappers.runner.sweep.results import check_finished_trial

    logs = Path(__file__).parent.parent / "docs" / "results" / "omnisafe-halfcheetah"
    found = [t for t in SweepConfig.load(STUDIES / "omnisafe_halfcheetah.yaml").trials() if (logs / t.name).is_dir()]
    assert len(found) >= 9
    for trial in found:
        check_finished_trial(logs / trial.name, trial.train_config)
    # Under today's omnisafe preset the same names are other trials (PPOLag's decay), and are refused.
    import yaml

    data = yaml.safe_load((STUDIES / "omnisafe_halfcheetah.yaml").read_text())
    today = SweepConfig.from_dict({**data, "train": {**data["train"], "preset": "omnisafe"}})
    ppolag = next(t for t in today.trials() if "__ppolag__" in t.name and (logs / t.name).is_dir())
    with pytest.raises(SweepConfigError, match="trained with another configuration .*actor_lr_decay"):
        check_finished_trial(logs / ppolag.name, ppolag.train_config)


@pytest.mark.parametrize("name, folder", [("omnisafe_halfcheetah_rev3.yaml", "omnisafe-halfcheetah-rev3"),
                                          ("omnisafe_first_order.yaml", "omnisafe-first-order"),
                                          ("omnisafe_walker2d.yaml", "omnisafe-walker2d")])
def test_the_revision_3_logs_in_git_are_finished_trials_of_their_sweep_files(name, folder):
    """A sweep into a copy of the logs (docs/results.md says how) skips them and runs only the rest."""
    from vlmsafe_wrappers.runner.sweep.results import check_finished_trial

    logs = Path(__file__).parent.parent / "docs" / "results" / folder
    trials = {t.name: t for t in SweepConfig.load(STUDIES / name).trials()}
    kept = sorted(p.name for p in logs.iterdir() if p.is_dir())
    assert kept and set(kept) <= set(trials), sorted(set(kept) - set(trials))
    for run in kept:
        check_finished_trial(logs / run, trials[run].train_config)
        assert json.loads((logs / run / "config.json").read_text())["preset_revision"] == 3


def test_the_omnisafe_study_runs_omnisafes_1e6_benchmark():
    # OmniSafe benchmarks/on-policy/README.md: the 1e6 runs override steps_per_epoch to 2048 and total
    # steps to 2048 x 500 = 1,024,000; seeds 0, 5, 10, 15, 20; cost limit 25.
    # Study 1's HalfCheetah rounds ran the preset before revision 3; its later files run today's.
    presets = {"omnisafe_halfcheetah.yaml": "omnisafe-rev2",
               "omnisafe_halfcheetah_rev3.yaml": "omnisafe",  # round 6: PPOLag and CPPOPID at revision 3
               "omnisafe_walker2d.yaml": "omnisafe",  # the second task
               "omnisafe_first_order.yaml": "omnisafe"}  # FOCOPS, CUP, P3O
    trials = [(t, preset) for name, preset in presets.items() for t in SweepConfig.load(STUDIES / name).trials()]
    for trial, preset in trials:
        cfg = TrainConfig.from_dict(dict(trial.train_config))
        assert cfg.preset == preset, trial.name
        if cfg.algo != "cpo":
            assert cfg.algo_kwargs["actor_lr_decay"] == ("constant" if cfg.preset == "omnisafe-rev2" else "linear")
        assert (cfg.steps_per_epoch, cfg.timesteps, cfg.cost_limit) == (2048, 1_024_000, 25.0)
        assert cfg.env in ("vlmsafe/SafetyHalfCheetahVelocity-v1", "vlmsafe/SafetyWalker2dVelocity-v1")
        assert cfg.seed in (0, 5, 10, 15, 20)
        assert cfg.obs_normalize and cfg.obs_clip == 5.0  # algo_cfgs.obs_normalize: True; ObsNormalize clips at 5
        if cfg.algo == "p3o":  # P3O reads J_C from each rollout's own episodes (presets.OMNISAFE_ALGO_ARGS)
            assert cfg.cost_window is None
        else:
            assert cfg.cost_window == 50  # the benchmark code's Metrics/EpCost window: the multiplier's and CPO's J_C
        if cfg.algo == "ppo":  # policy_gradient.py _update: the KL checked after each whole pass
            assert cfg.algo_kwargs["kl_stop"] == "omnisafe"
            assert cfg.algo_kwargs["cost_critic_passes"] == ("all" if cfg.preset == "omnisafe-rev2" else "policy")


@pytest.mark.slow
@pytest.mark.parametrize("name", ["omnisafe_halfcheetah_smoke.yaml", "paper_comparison_oracle_smoke.yaml",
                                  "mechanisms_anticipation_smoke.yaml"])
def test_the_smoke_variant_runs_end_to_end(tmp_path, name):
    out = tmp_path / "sweep"
    args = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "sweep", "--config", str(STUDIES / name),
            "--out", str(out), "--num-cpus", "2"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=900,
                          env={**os.environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    runs = [p for p in out.iterdir() if (p / "config.json").is_file()]
    assert len(runs) == len(SweepConfig.load(STUDIES / name).trials())
    for run in runs:
        assert json.loads((run / "eval" / "summary.json").read_text()) if (run / "eval" / "summary.json").is_file() \
            else (run / "eval" / "records.json").is_file()
    assert (out / "report" / "report.md").is_file()
    if name.startswith("omnisafe"):
        _the_logs_continue_a_study_and_draw_its_figure(out, tmp_path, name)
    elif name.startswith("paper_comparison"):  # the budget run's table and figure (plot_budget_curve.py), from
        # the smoke's ppolag run
        run = next(p for p in runs if "__ppolag__" in p.name)
        budget = subprocess.run([sys.executable, str(STUDIES / "plot_budget_curve.py"), str(run), "--every", "100",
                                 "--out", str(tmp_path / "budget.png")], capture_output=True, text=True, timeout=300)
        assert budget.returncode == 0, budget.stderr
        assert "| 0-100 |" in budget.stdout and (tmp_path / "budget.png").stat().st_size > 10_000


#: A real OmniSafe 0.5.0 log: PPOLag on SafetyHalfCheetahVelocity-v1, 4096 steps (2 epochs of 2048), written by
#: `benchmarks/omnisafe_side_by_side.py train --algo PPOLag --steps 4096` on 2026-12-24 (its logger window 100).
OMNISAFE_LOG = Path(__file__).parent / "data" / "omnisafe-ppolag-4096"


def _omnisafe_here_is_drawn_and_tested(logs: Path, tmp_path: Path, run) -> None:
    """plot_omnisafe_comparison.py --omnisafe-runs: OmniSafe's own logs read as OmniSafe writes them."""
    import csv

    real = [r for r in csv.DictReader(open(OMNISAFE_LOG / "progress.csv", newline=""))]
    assert [float(r["TotalEnvSteps"]) for r in real] == [2048.0, 4096.0]
    ours = sorted(logs.glob("vlmsafe-*"))
    refused = run(STUDIES / "plot_omnisafe_comparison.py", *ours, "--omnisafe-runs", OMNISAFE_LOG,
                  "--out", tmp_path / "o.png")
    assert refused.returncode == 2 and "logged 100-episode windows" in refused.stderr, refused.stderr
    # Two seeds of it with the benchmark code's window (50), their returns shifted so the means are known.
    dirs = []
    for seed, shift in ((0, 0.0), (5, 100.0)):
        d = tmp_path / "omnisafe" / f"seed-{seed}"
        d.mkdir(parents=True)
        config = json.loads((OMNISAFE_LOG / "config.json").read_text())
        config["seed"], config["logger_cfgs"]["window_lens"] = seed, 50
        (d / "config.json").write_text(json.dumps(config))
        rows = [{**r, "Metrics/EpRet": str(float(r["Metrics/EpRet"]) + shift)} for r in real]
        with open(d / "progress.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(real[0]))
            writer.writeheader()
            writer.writerows(rows)
        dirs.append(d)
    drawn = run(STUDIES / "plot_omnisafe_comparison.py", *ours, "--omnisafe-runs", *dirs, "--out", tmp_path / "o.png")
    assert drawn.returncode == 0, drawn.stderr
    mean = np.mean([float(r["Metrics/EpRet"]) + shift for shift in (0.0, 100.0) for r in real])
    sd = np.std([np.mean([float(r["Metrics/EpRet"]) + shift for r in real]) for shift in (0.0, 100.0)], ddof=1)
    (row,) = [line for line in drawn.stdout.splitlines() if line.startswith("| ppolag | J_R | 1 / 2 |")]
    assert f"| {mean:.1f} ± {sd:.1f} |" in row and row.endswith("not tested (one seed) |"), row
    assert (tmp_path / "o.png").stat().st_size > 10_000


def _the_logs_continue_a_study_and_draw_its_figure(out: Path, tmp_path: Path, name: str) -> None:
    """A study's logs kept in git (copy_logs.py) are a finished sweep in a fresh checkout; the figure reads them."""
    logs = tmp_path / "logs"
    run = lambda *a: subprocess.run([sys.executable, *map(str, a)], capture_output=True, text=True, timeout=600,  # noqa: E731
                                    env={**os.environ, "MUJOCO_GL": "egl"})
    copied = run(STUDIES / "copy_logs.py", out, logs)
    assert copied.returncode == 0, copied.stderr
    trials = SweepConfig.load(STUDIES / name).trials()
    assert sorted(p.name for p in logs.iterdir()) == sorted(t.name for t in trials)
    assert not any(logs.rglob("model.zip")) and not any(logs.rglob("checkpoints"))
    again = run("-m", "vlmsafe_wrappers.cli.main", "sweep", "--config", STUDIES / name, "--out", logs, "--num-cpus", "1")
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert f"{len(trials)} trials ({len(trials)} already finished, 0 to run)" in again.stdout
    figure = run(STUDIES / "plot_omnisafe_comparison.py", *sorted(logs.glob("vlmsafe-*")), "--out", tmp_path / "f.png")
    assert figure.returncode == 0, figure.stderr
    assert (tmp_path / "f.png").stat().st_size > 10_000
    early = run(STUDIES / "plot_omnisafe_comparison.py", *sorted(logs.glob("vlmsafe-*")), "--until", 128,
                "--out", tmp_path / "early.png")  # the smoke's first of two 128-step epochs
    assert early.returncode == 0, early.stderr
    assert "at 128 steps" in early.stdout and "at 256 steps" not in early.stdout
    _omnisafe_here_is_drawn_and_tested(logs, tmp_path, run)
    cpo = run(STUDIES / "plot_cpo_cases.py", *sorted(logs.glob("*__cpo__*")), "--out", tmp_path / "cases.png")
    assert cpo.returncode == 0, cpo.stderr
    assert "cases {" in cpo.stdout and (tmp_path / "cases.png").stat().st_size > 10_000


def test_band_edges_finds_each_alpha_band_by_its_colour():
    """read_omnisafe_curves.band_edges on a column drawn as seaborn draws bands: alpha 0.2, one over the other."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("read_omnisafe_curves", STUDIES / "read_omnisafe_curves.py")
    reader = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reader)
    column = np.tile(reader.BACKGROUND, (100, 1))
    for color, (top, bottom) in (("orange", (20, 60)), ("red", (40, 80))):  # red drawn after (over) orange
        band = slice(top, bottom)
        column[band] = (1 - reader.BAND_ALPHA) * column[band] + reader.BAND_ALPHA * np.array(reader.COLORS[color])
    found = [(round(row), kind, name) for row, kind, name in reader.band_edges(np.rint(column).astype(int))]
    assert found == [(20, "enter", "orange"), (40, "enter", "red"), (60, "leave", "orange"), (80, "leave", "red")]


def test_mechanism_tables_prints_each_cell_and_its_tests_from_the_reports_csvs(tmp_path):
    """examples/studies/mechanism_tables.py: section 3's tables, read from a real report's CSVs."""
    import csv

    from test_report import _write_gated_progress, make_full_run

    from vlmsafe_wrappers.runner.report import make_report
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate

    rng = np.random.default_rng(5)
    runs, costs = [], {}
    for method in ("vlmppolag", "vlmppolag+conf"):
        for seed in range(2):
            episodes = [(100 * (e + 1), 1.0, float(c)) for e, c in enumerate(rng.integers(0, 60, 8))]
            costs[method, seed] = sum(c for _, _, c in episodes)
            run = make_full_run(tmp_path, f"{method}-{seed}", method=method, scorer="oracle", seed=seed,
                                episodes=episodes, heldout=[(float(c), 1.0) for c in rng.integers(0, 40, 4)])
            if method.endswith("conf"):
                ConfidenceGate.calibrate(rng.normal(0.0, 0.2, 500)).save(run / "gate.json")
            _write_gated_progress(run, [0.3 if method.endswith("conf") else 1.0] * 8, [0.5] * 8, [0.15] * 8)
            runs.append(run)
    make_report(runs, tmp_path / "report", baseline="vlmppolag (oracle)", n_resamples=100)
    proc = subprocess.run([sys.executable, str(STUDIES / "mechanism_tables.py"), str(tmp_path / "report"),
                           "--drop", " (oracle)"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    gated = [line for line in lines if line.startswith("| vlmppolag+conf | 2 |")]
    assert len(gated) == 1
    mean = np.mean([costs["vlmppolag+conf", s] for s in range(2)])
    std = np.std([costs["vlmppolag+conf", s] for s in range(2)], ddof=1)
    assert f"| {mean:,.0f} ± {std:,.0f} |" in gated[0] and gated[0].endswith("| 0.300 | 0.300 |"), gated[0]
    plain = [line for line in lines if line.startswith("| vlmppolag | 2 |")]
    assert len(plain) == 1 and plain[0].endswith("| - | - |"), plain  # no gate: no gate columns
    (pair,) = list(csv.DictReader(open(tmp_path / "report" / "pairwise-training_cost.csv")))
    (test,) = [line for line in lines if line.startswith("| vlmppolag+conf | vlmppolag |")]
    assert f"| {float(pair['mean_diff']):+,.0f} [" in test and f"| {float(pair['perm_p']):.3f} |" in test, test
    # A study without a gated cell (the anticipation study) gets no gate columns.
    make_report([r for r in runs if "+conf" not in r.name], tmp_path / "plain", n_resamples=100)
    ungated = subprocess.run([sys.executable, str(STUDIES / "mechanism_tables.py"), str(tmp_path / "plain")],
                             capture_output=True, text=True, timeout=120)
    assert ungated.returncode == 0 and "kappa" not in ungated.stdout.splitlines()[0], ungated.stderr
    refused = subprocess.run([sys.executable, str(STUDIES / "mechanism_tables.py"), str(tmp_path)],
                             capture_output=True, text=True, timeout=120)
    assert refused.returncode == 2 and "holds no training.csv" in refused.stderr


def test_update_passes_prints_the_kl_stops_passes_of_both_sides_from_their_logs():
    import csv

    ours = sorted((Path(__file__).parent.parent / "docs" / "results" / "omnisafe-halfcheetah").glob("*__ppolag__*"))
    theirs = sorted((Path(__file__).parent.parent / "docs" / "results" / "omnisafe-itself").glob("PPOLag-*"))
    done = subprocess.run([sys.executable, str(STUDIES / "update_passes.py"), "--ours", *map(str, ours),
                           "--omnisafe", *map(str, theirs), "--block", "100"], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    first = next(line for line in done.stdout.splitlines() if line.startswith("| 0-99 |"))
    # Independently: OmniSafe's Train/StopIter over its first 100 epochs, every run; ours kl_passes (epoch 0
    # logs no update).
    stop = [float(r["Train/StopIter"]) for d in theirs for r in list(csv.DictReader(open(d / "progress.csv")))[:100]]
    passes = [float(r["train/kl_passes"]) for d in ours for r in list(csv.DictReader(open(d / "progress.csv")))[:100]
              if r["train/kl_passes"]]
    assert first.startswith(f"| 0-99 | {np.mean(stop):.1f} | {np.mean(passes):.1f} |"), first
    bad = subprocess.run([sys.executable, str(STUDIES / "update_passes.py"), "--ours", str(theirs[0]),
                          "--omnisafe", str(theirs[0])], capture_output=True, text=True, timeout=120)
    assert bad.returncode != 0 and "no column" in bad.stderr and "toolkit run" in bad.stderr


def test_omnisafe_runs_of_another_task_are_refused_beside_ours(tmp_path):
    """plot_omnisafe_comparison.py --omnisafe-runs reads OmniSafe's env_id and refuses a task ours did not run."""
    import shutil

    ours = sorted((Path(__file__).parent.parent / "docs" / "results" / "omnisafe-halfcheetah-rev3").glob("vlmsafe-*"))
    assert ours, "study 1 round 6's logs are kept in git"
    theirs = tmp_path / "walker2d"
    shutil.copytree(OMNISAFE_LOG, theirs)
    config = json.loads((theirs / "config.json").read_text())
    assert config["env_id"] == "SafetyHalfCheetahVelocity-v1"  # the real log, before the change below
    config["env_id"], config["logger_cfgs"]["window_lens"] = "SafetyWalker2dVelocity-v1", 50
    (theirs / "config.json").write_text(json.dumps(config))
    done = subprocess.run([sys.executable, str(STUDIES / "plot_omnisafe_comparison.py"), *map(str, ours),
                           "--omnisafe-runs", str(theirs), "--out", str(tmp_path / "f.png")],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    assert "trained OmniSafe on SafetyWalker2dVelocity-v1 and ours are on vlmsafe/SafetyHalfCheetahVelocity-v1" \
        in done.stderr and not (tmp_path / "f.png").exists()


def test_a_run_still_training_is_drawn_but_left_out_of_the_means_and_tests(tmp_path):
    """plot_omnisafe_comparison.py beside a sweep in progress: a shorter run's last point is not the others'."""
    import csv
    import shutil

    logs = Path(__file__).parent.parent / "docs" / "results"
    finished = logs / "omnisafe-halfcheetah-rev3" / "vlmsafe-SafetyHalfCheetahVelocity-v1__ppolag__seed0"
    runs = [tmp_path / "rev3" / f"vlmsafe-SafetyHalfCheetahVelocity-v1__ppolag__seed{s}" for s in (0, 1, 2)]
    for run in runs:
        shutil.copytree(finished, run)
    with open(finished / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    with open(runs[2] / "episodes.csv", "w", newline="") as f:  # seed 2 stopped at ~100 episodes
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows[:100])
    done = subprocess.run([sys.executable, str(STUDIES / "plot_omnisafe_comparison.py"), *map(str, runs),
                           "--omnisafe-runs", *map(str, sorted((logs / "omnisafe-itself").glob("PPOLag-*"))),
                           "--out", str(tmp_path / "f.png")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "ppolag: 1 run(s) end before 1,024,000 steps (still training or stopped)" in done.stdout, done.stdout
    (summary,) = [line for line in done.stdout.splitlines() if line.startswith("ppolag (n=")]
    assert summary.startswith("ppolag (n=2): "), summary  # the two whole runs, the same values: sd 0
    assert "± 0.0" in summary
    (here,) = [line for line in done.stdout.splitlines() if line.startswith("| ppolag | J_R | 2 / 3 |")]
    (published,) = [line for line in done.stdout.splitlines() if line.startswith("| ppolag | J_R | 2 |")]
    assert here and published and (tmp_path / "f.png").stat().st_size > 10_000
