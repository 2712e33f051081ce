"""`vlmsafe sweep`: sweep files, and whole sweeps on Ray Tune in a subprocess (killed, resumed, a trial retried)."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

from vlmsafe_wrappers.runner.sweep import FINISHED_FILE, SweepConfig, parse_seeds  # noqa: E402
from vlmsafe_wrappers.runner.sweep.run import _check_resume  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CARREACH = {"width": 32, "height": 32, "max_episode_steps": 64}


def test_trials_cross_envs_methods_grid_and_seeds():
    sweep = SweepConfig.from_dict({
        "envs": ["vlmsafe/CarReach-v0", "highway-fast-v0"], "methods": ["ppolag", "vlmppolag", "cppopid"],
        "seeds": [0, 1], "scorer": "oracle", "timesteps": 512, "train": {"n_steps": 128, "preset": "paper"},
        "grid": {"eta2": [0.0, 0.05], "kp": [0.1, 0.2], "n_epochs": [2, 4]},
    })
    trials = sweep.trials()
    # eta2 varies vlmppolag only (a VLM term; ppolag has no VLM); kp only cppopid; n_epochs every method.
    per_env_seed = {"ppolag": 2, "vlmppolag": 4, "cppopid": 4}
    assert len(trials) == 2 * 2 * sum(per_env_seed.values())
    names = [t.name for t in trials]
    assert "vlmsafe-CarReach-v0__vlmppolag__eta2=0.05__n_epochs=4__seed1" in names
    assert "highway-fast-v0__ppolag__n_epochs=2__seed0" in names
    t = next(t for t in trials if t.name == "vlmsafe-CarReach-v0__vlmppolag__eta2=0.05__n_epochs=4__seed1")
    cfg = t.train_config
    assert (cfg["env"], cfg["method"], cfg["seed"], cfg["timesteps"], cfg["scorer"]) == (
        "vlmsafe/CarReach-v0", "vlmppolag", 1, 512, "oracle")
    # the paper preset's Adam on lambda beside the grid's eta2
    assert cfg["hyper"] == {"eta2": 0.05, "lambda_optimizer": "adam"} and cfg["algo_kwargs"]["n_epochs"] == 4
    assert cfg["critic_lr"] == 1e-3
    assert cfg["eval_seeds"] == list(range(10000, 10020))
    ppolag = next(t for t in trials if t.method == "ppolag")
    assert ppolag.train_config["scorer"] == "none"  # the sweep's scorer is for the methods that use a VLM


@pytest.mark.parametrize("data, match", [
    ({"methods": ["ppolag"]}, "'envs' is required"),
    ({"envs": ["CartPole-v1"], "methods": ["ppolag"], "grids": {}}, "unknown key 'grids'"),
    ({"envs": ["CartPole-v1"], "methods": ["nope"]}, "unknown method"),
    ({"envs": ["CartPole-v1"], "methods": ["ppolag"], "grid": {"n_epoch": [1, 2]}}, "unknown key 'n_epoch'"),
    ({"envs": ["CartPole-v1"], "methods": ["ppolag"], "train": {"lr": 1}}, "unknown key 'lr'"),
    ({"envs": ["CartPole-v1"], "methods": ["ppolag"], "eval": {"seeds": "a:b"}}, "eval.seeds: expected a range 'START:STOP'"),
    ({"envs": ["CartPole-v1"], "methods": ["ppolag"], "resources": {"tpu": 1}}, "unknown key 'tpu'"),
    ({"envs": ["CartPole-v1"], "methods": ["ppolag"], "grid": {"seed": [1, 2]}}, "top-level key"),
    ({"envs": ["CartPole-v1"], "methods": ["ppolag"], "seeds": [1, 1]}, "repeats seeds"),
])
def test_bad_sweep_files_are_errors_that_name_the_key(data, match):
    with pytest.raises(ValueError, match=match):
        SweepConfig.from_dict(data)


def test_a_sweep_folder_is_resumed_only_with_the_same_file(tmp_path):
    sweep = SweepConfig.from_dict({"envs": ["CartPole-v1"], "methods": ["ppolag"], "seeds": [0, 1]})
    with pytest.raises(FileNotFoundError, match="no sweep was started"):
        _check_resume(tmp_path / "s", sweep, resume=True)
    _check_resume(tmp_path / "s", sweep, resume=False)
    with pytest.raises(FileExistsError, match="pass --resume"):
        _check_resume(tmp_path / "s", sweep, resume=False)
    other = SweepConfig.from_dict({"envs": ["CartPole-v1"], "methods": ["ppolag"], "seeds": [0, 1, 2]})
    with pytest.raises(ValueError, match=r"differs in \['seeds'\]"):
        _check_resume(tmp_path / "s", other, resume=True)
    _check_resume(tmp_path / "s", sweep, resume=True)
    assert parse_seeds("3:5", "x") == [3, 4]


def test_without_ray_the_command_says_how_to_install_it(monkeypatch, capsys, tmp_path):
    from vlmsafe_wrappers.cli.main import main

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    (tmp_path / "x.yaml").write_text("envs: [CartPole-v1]\nmethods: [ppo]\n")
    assert main(["sweep", "--config", str(tmp_path / "x.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "pip install 'vlmsafe-wrappers[sweep]'" in capsys.readouterr().err


def _write_sweep(path: Path, marker: Path) -> None:
    import yaml

    path.write_text(yaml.safe_dump({
        "envs": ["vlmsafe/CarReach-v0"], "methods": ["ppolag", "vlmppolag"], "seeds": [0, 1], "timesteps": 384,
        # A custom scorer by import path. Its 200th call raises once (after the first checkpoint at step 128),
        # so one trial dies mid-training and Ray Tune's retry resumes it from that checkpoint.
        "scorer": "helpers_scorers:fail_once",
        "train": {"n_steps": 128, "checkpoint_every": 128, "frame_size": 32, "env_kwargs": CARREACH,
                  "scorer_kwargs": {"marker": str(marker), "after": 200}, "n_epochs": 2, "net_arch": [16]},
        "eval": {"seeds": "10000:10002"}, "max_failures": 2, "report": {"baseline": "ppolag", "resamples": 200},
    }))


def _start(args, log):
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(ROOT / "tests"), "RAY_DEDUP_LOGS": "0"}
    return subprocess.Popen([sys.executable, "-m", "vlmsafe_wrappers.cli.main", "sweep", *args], cwd=ROOT, env=env,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _kill_tree(pid: int) -> None:
    """SIGKILL the sweep and every process under it at once: Ray's workers run in process groups of their
    own, so a kill of the sweep's group leaves them finishing their trial for a moment."""
    import psutil

    root = psutil.Process(pid)
    for process in [root, *root.children(recursive=True)]:
        try:
            process.kill()
        except psutil.NoSuchProcess:
            pass


def _timesteps(run: Path) -> list[int]:
    with open(run / "progress.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return [int(float(r["time/total_timesteps"])) for r in rows if r.get("time/total_timesteps")]


@pytest.mark.slow
def test_sweep_on_ray_killed_resumed_and_a_failed_trial_retried(tmp_path):
    pytest.importorskip("ray")
    config, out, marker = tmp_path / "sweep.yaml", tmp_path / "out", tmp_path / "scorer-failed-once"
    _write_sweep(config, marker)
    # --trust-code: the file names a scorer by import path (docs/sweep.md, "Security").
    args = ["--config", str(config), "--out", str(out), "--num-cpus", "1", "--max-concurrent", "1", "--trust-code"]
    names = [f"vlmsafe-CarReach-v0__{m}__seed{s}" for m in ("ppolag", "vlmppolag") for s in (0, 1)]

    # 1. Start the sweep; kill the whole process group once one trial has finished and a ppolag trial
    #    has checkpointed (its progress.csv has a row), so that one is interrupted mid-training. A
    #    ppolag trial calls no scorer, so the scorer's one failure cannot race the kill.
    with open(tmp_path / "first.log", "w") as log:
        proc = _start(args, log)
        deadline = time.monotonic() + 300
        killed_in = None
        while time.monotonic() < deadline and proc.poll() is None:
            done = [n for n in names if (out / n / FINISHED_FILE).is_file()]
            running = [n for n in names if n not in done and "__ppolag__" in n and (out / n / "checkpoints").is_dir()
                       and (out / n / "progress.csv").is_file() and _timesteps(out / n)]
            if done and running:
                killed_in = running[0]
                _kill_tree(proc.pid)
                break
            time.sleep(0.2)
        proc.wait(timeout=60)
    assert killed_in is not None, (tmp_path / "first.log").read_text()[-3000:]
    finished_first = {n: (out / n / FINISHED_FILE).read_bytes() for n in names if (out / n / FINISHED_FILE).is_file()}
    assert killed_in not in finished_first and len(finished_first) < len(names)
    stamps = {n: (out / n / FINISHED_FILE).stat().st_mtime_ns for n in finished_first}

    # 2. Resume: finished trials are not run again; the killed one resumes from its checkpoint.
    with open(tmp_path / "second.log", "w") as log:
        proc = _start([*args, "--resume"], log)
        rc = proc.wait(timeout=600)
    text = (tmp_path / "second.log").read_text()
    assert rc == 0, text[-4000:]
    assert f"{len(finished_first)} already finished" in text
    for n in names:
        assert (out / n / FINISHED_FILE).is_file(), n
        assert json.loads((out / n / "eval" / "records.json").read_text())[0]["seed"] == 10000
    for n, content in finished_first.items():  # untouched
        assert (out / n / FINISHED_FILE).read_bytes() == content
        assert (out / n / FINISHED_FILE).stat().st_mtime_ns == stamps[n]
    resumed = json.loads((out / killed_in / FINISHED_FILE).read_text())
    assert resumed["resumed"] is True
    steps = _timesteps(out / killed_in)
    assert steps == [128, 256, 384]  # no duplicated and no missing epochs across the kill
    # The failing scorer raised once mid-training; Ray Tune retried that trial and it resumed from its checkpoint.
    assert marker.is_file()
    log_text = (tmp_path / "first.log").read_text() + text
    assert "fail_once: call 200 raised" in log_text
    (failed,) = {line.split("[sweep] ")[1].split(":")[0] for line in log_text.splitlines() if "FAILED (attempt 1)" in line}
    assert failed.startswith("vlmsafe-CarReach-v0__vlmppolag__")
    assert json.loads((out / failed / FINISHED_FILE).read_text())["resumed"] is True
    assert _timesteps(out / failed) == [128, 256, 384]
    assert "[sweep] vlmsafe-CarReach-v0__vlmppolag__seed0: steps 128" in log_text  # progress while training
    report = (out / "report" / "report.md").read_text()
    assert "| ppolag | 2 | 4 |" in report and "| vlmppolag (helpers_scorers:fail_once) | 2 | 4 |" in report
    assert "Held-out rates against ppolag" in report and "# Evaluation report" in text


def test_trials_run_seed_by_seed_so_a_stopped_sweep_stays_balanced():
    sweep = SweepConfig.from_dict({
        "envs": ["vlmsafe/CarReach-v0", "highway-fast-v0"], "methods": ["ppolag", "cppopid", "vlmppolag"],
        "seeds": [3, 1, 2], "scorer": "oracle", "timesteps": 512, "train": {"n_steps": 128},
        "grid": {"eta2": [0.0, 0.05]},
    })
    order = [(t.env, t.seed, t.method, t.grid.get("eta2")) for t in sweep.trials()]
    assert len(order) == 2 * 3 * 4
    # env by env, then the seeds in the file's order; every method and grid point once per seed
    assert [(e, s) for e, s, _, _ in order[:4]] == [("vlmsafe/CarReach-v0", 3)] * 4
    assert [m for _, _, m, _ in order[:4]] == ["ppolag", "cppopid", "vlmppolag", "vlmppolag"]
    assert [s for _, s, _, _ in order[:12]] == [3] * 4 + [1] * 4 + [2] * 4
    assert {e for e, _, _, _ in order[12:]} == {"highway-fast-v0"}
    for k in range(0, len(order), 4):  # any prefix of whole seeds gives every method the same count
        block = order[k:k + 4]
        assert sorted((m, g) for _, _, m, g in block) == sorted(
            [("ppolag", None), ("cppopid", None), ("vlmppolag", 0.0), ("vlmppolag", 0.05)])


def test_ray_stop_advice_is_dropped_and_every_other_message_passes():
    import logging

    from vlmsafe_wrappers.runner.sweep.cluster import _without_ray_stop_advice

    seen: list[str] = []

    class Keep(logging.Handler):
        def emit(self, record):
            seen.append(record.getMessage())

    tune_log, analysis_log = (logging.getLogger(n) for n in ("ray.tune.tune", "ray.tune.analysis.experiment_analysis"))
    handler = Keep()
    for logger in (tune_log, analysis_log):
        logger.addHandler(handler)
    try:
        with _without_ray_stop_advice():
            tune_log.warning("Experiment has been interrupted, but the most recent state was saved.\n"
                             "Resume experiment with: Tuner.restore(path=...)")
            analysis_log.warning("Failed to fetch metrics for 38 trial(s):\n- _trainable_00002: FileNotFoundError")
            tune_log.warning("Trial x errored")
        tune_log.warning("Experiment has been interrupted (outside a sweep's fit)")
    finally:
        for logger in (tune_log, analysis_log):
            logger.removeHandler(handler)
    assert seen == ["Trial x errored", "Experiment has been interrupted (outside a sweep's fit)"]


@pytest.mark.slow
def test_a_sweep_stopped_with_ctrl_c_gives_its_own_resume_command_not_rays(tmp_path):
    pytest.importorskip("ray")
    import yaml

    config, out = tmp_path / "sweep.yaml", tmp_path / "out"
    config.write_text(yaml.safe_dump({
        "envs": ["vlmsafe/CarReach-v0"], "methods": ["ppolag"], "seeds": [0, 1, 2, 3], "timesteps": 200000,
        "train": {"n_steps": 128, "checkpoint_every": 128, "env_kwargs": CARREACH, "n_epochs": 1, "net_arch": [8]},
    }))
    with open(tmp_path / "log", "w") as log:
        proc = _start(["--config", str(config), "--out", str(out), "--num-cpus", "1", "--max-concurrent", "1"], log)
        deadline = time.monotonic() + 300
        first = out / "vlmsafe-CarReach-v0__ppolag__seed0"
        while time.monotonic() < deadline and proc.poll() is None and not (
                (first / "progress.csv").is_file() and _timesteps(first)):
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends to the terminal's foreground group
        proc.wait(timeout=120)
    text = (tmp_path / "log").read_text()
    assert "4 trials did not finish" in text and "--resume" in text, text[-3000:]
    assert "Tuner.restore" not in text and "Failed to fetch metrics" not in text, text[-3000:]


def test_a_finished_trial_trained_with_another_configuration_is_not_skipped(tmp_path):
    import json as _json

    from vlmsafe_wrappers.runner.sweep import SweepConfig, SweepConfigError, check_finished_trial

    trial = SweepConfig.load(Path(__file__).parent.parent / "examples" / "studies" / "omnisafe_halfcheetah_smoke.yaml"
                             ).trials()[0]
    run = tmp_path / trial.name
    run.mkdir()
    saved = dict(trial.train_config)
    (run / "config.json").write_text(_json.dumps({"train_config": saved}))
    check_finished_trial(run, trial.train_config)  # the same settings: it counts as the sweep's
    (run / "config.json").write_text(_json.dumps({"train_config": {**saved, "checkpoint_every": 7}}))
    check_finished_trial(run, trial.train_config)  # how often it checkpointed changes nothing it trained
    (run / "config.json").write_text(_json.dumps({"train_config": {**saved, "obs_normalize": False}}))
    with pytest.raises(SweepConfigError, match=r"trained with another configuration \(obs_normalize: the run has "
                                               r"False, this call True\); move it out"):
        check_finished_trial(run, trial.train_config)
    (run / "config.json").write_text(_json.dumps({"train_config": {**saved, "timesteps": saved["timesteps"] * 2}}))
    with pytest.raises(SweepConfigError, match=r"\(timesteps: the run has \d+, this call \d+\)"):
        check_finished_trial(run, trial.train_config)  # a resume may raise its total; a finished trial may not


@pytest.mark.slow
def test_the_trials_of_a_sweep_share_the_nodes_one_scorer_service(tmp_path):
    # Two VLM trials at once with scorer_service: node: one service, started before the trials and held
    # for the sweep, scores both (its counts, printed at the end, show two trials at once).
    import re

    import yaml

    pytest.importorskip("ray")
    service_dir = Path(__import__("tempfile").mkdtemp(prefix="vss-", dir="/tmp"))  # a socket path is short
    config, out = tmp_path / "sweep.yaml", tmp_path / "out"
    config.write_text(yaml.safe_dump({
        "envs": ["vlmsafe/CarReach-v0"], "methods": ["vlmppolag"], "seeds": [0, 1], "timesteps": 256,
        "scorer": "helpers_scorers:brightness",
        "train": {"n_steps": 128, "frame_size": 32, "env_kwargs": CARREACH, "n_epochs": 1, "net_arch": [16],
                  "scorer_service": "node"},
        "eval": {"seeds": "10000:10002"}, "max_failures": 0}))
    env = {**os.environ, "MUJOCO_GL": "egl", "PYTHONPATH": str(ROOT / "tests"), "VLMSAFE_SCORER_SERVICE_DIR":
           str(service_dir), "VLMSAFE_SCORER_SERVICE_IDLE_S": "2"}
    try:
        proc = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", "sweep", "--config", str(config),
                               "--out", str(out), "--num-cpus", "2", "--no-report", "--trust-code"], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=600)
        errors = "".join(p.read_text()[-3000:] for p in (out / ".ray").rglob("error.txt"))
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:] + errors
        for s in (0, 1):
            run = out / f"vlmsafe-CarReach-v0__vlmppolag__seed{s}"
            assert (run / FINISHED_FILE).is_file()
            assert json.loads((run / "config.json").read_text())["train_config"]["scorer_service"] == "node"
        assert "1 scorer service(s) on each of 1 node(s)" in proc.stdout
        (counts,) = re.findall(r"\[sweep\] scorer service BrightnessScorer \(pid \d+\): (\d+) frames in \d+ batches, "
                               r"(\d+) trials at most at once, (\d+) requests refused", proc.stdout)
        frames, at_once, refused = map(int, counts)
        assert at_once == 2 and refused == 0, proc.stdout[-2000:]  # both trials were its clients together
        assert frames >= 2 * 256  # every training step's frame of both trials (and their resets)
    finally:
        for info in service_dir.glob("*.json"):
            try:
                os.kill(json.loads(info.read_text())["pid"], signal.SIGKILL)
            except (OSError, ValueError, KeyError):
                pass
        __import__("shutil").rmtree(service_dir, ignore_errors=True)
