"""Resume continues the run: exactly at a rollout boundary, no seed replayed, other configs refused.

Real env (CarReach, pybullet) and SB3's real PPO; episodes are truncated at 25 steps and each of
the 2 envs runs 25 steps per rollout, so every episode ends exactly at a rollout boundary, where
a resumed run must be the uninterrupted run number for number.
"""

import csv
import dataclasses
import io
import json
import signal

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("pybullet")

import helpers_checkpoint  # noqa: E402,F401  (registers the signalling env)
from helpers_checkpoint import ENV_ID, SIGNAL_AT_ENV  # noqa: E402
from vlmsafe_wrappers.runner.checkpoint import CheckpointStore, TrainingInterrupted  # noqa: E402
from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402
from vlmsafe_wrappers.runner.training import resume_differences, train

# Wall-clock columns cannot repeat; every other column must.
CLOCK = {"time/fps", "time/time_elapsed"}


def _config(**overrides) -> TrainConfig:
    # lambda_init 10 with J_C ~ 0 < d: lambda falls 0.875 per update, so it changes every rollout (and so does the
    # penalized reward (r - lambda c) / (1 + lambda) PPO learns from).
    values = dict(env=ENV_ID, method="ppolag", timesteps=200, steps_per_epoch=50, n_envs=2, seed=3,
                  env_kwargs={"max_episode_steps": 25}, hyper={"lambda_init": 10.0}, checkpoint_every=50)
    values.update(overrides)
    return TrainConfig(**values)


#: The runs the SIGTERM test stops and resumes: by name, their TrainConfig fields over ``_config``'s.
#: ppolag-rnd: VecRNDCost's network is state too; obs-normalize: VecObsNormalize's running statistics.
VARIANTS = {"ppolag": {"method": "ppolag"}, "ppolag-rnd": {"method": "ppolag-rnd"},
            # OmniSafe's additions (the omnisafe preset): normalization statistics and a J_C window across epochs.
            "ppolag-obs-normalize-cost-window": {"method": "ppolag", "obs_normalize": True, "cost_window": 3}}


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if v != "" and k not in CLOCK} for row in csv.DictReader(f)]


def _policy_params(run):
    from vlmsafe_wrappers.runner.training import load_policy

    return load_policy(run).policy.state_dict()


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    """The uninterrupted run of ``_config(method=...)``, trained once per method for the module."""
    runs = {}

    def get(variant):
        if variant not in runs:
            runs[variant] = train(_config(**VARIANTS[variant]), tmp_path_factory.mktemp(variant) / "whole",
                                  progress_bar=False).root
        return runs[variant]

    return get


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a_run_stopped_by_sigterm_and_resumed_reproduces_the_uninterrupted_run(tmp_path, monkeypatch, variant,
                                                                               uninterrupted):
    cfg = _config(**VARIANTS[variant])
    whole = uninterrupted(variant)

    # Env 0 sends SIGTERM at its 60th step, inside the 3rd rollout (env steps 51..75): training stops at once and
    # writes the state of that rollout's start, step 100; the partial rollout is dropped.
    monkeypatch.setenv(SIGNAL_AT_ENV, "60")
    monkeypatch.setattr(helpers_checkpoint, "_sent", False)
    with pytest.raises(TrainingInterrupted) as stopped:
        train(cfg, tmp_path / "parts", progress_bar=False)
    assert stopped.value.exit_code == 128 + signal.SIGTERM and stopped.value.step == 100
    parts = tmp_path / "parts"
    assert [c.step for c in CheckpointStore(parts / "checkpoints").complete()] == [100, 50]
    assert [int(r["time/total_timesteps"]) for r in _rows(parts / "progress.csv")] == [50, 100]
    assert [int(r["timesteps"]) for r in _rows(parts / "episodes.csv")] == [50, 50, 100, 100]
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handlers of before are back
    monkeypatch.delenv(SIGNAL_AT_ENV)

    train(cfg, parts, progress_bar=False, resume=True)
    expected, got = _rows(whole / "progress.csv"), _rows(parts / "progress.csv")
    assert len(expected) == 4
    assert got == expected  # lambda, costs, SB3's train/* and rollout/* values, iterations: all of them
    assert _rows(parts / "episodes.csv") == _rows(whole / "episodes.csv")
    lam = [json.loads((run / "lagrange.json").read_text())["rule"]["state"]["lambda"] for run in (whole, parts)]
    # Independently: lambda_k = max(0, lambda_{k-1} + eta1 (J_C - 25) + eta2 (mean c_vlm - tau)) with the logged
    # J_C and mean c_vlm (ppolag-rnd's novelty; eta2 = 0 for ppolag).
    hyper = cfg.get_method().hyper
    expected_lambda = 10.0
    episodes = _rows(whole / "episodes.csv")
    for row in expected:
        jc = float(row["safety/ep_cost_mean"])
        if cfg.cost_window:  # the mean over the last cost_window episodes finished by this update, from episodes.csv
            ended = [float(e["cost"]) for e in episodes if int(e["timesteps"]) <= int(row["time/total_timesteps"])]
            jc = float(np.mean(ended[-cfg.cost_window:]))
            assert float(row["safety/ep_cost_window"]) == pytest.approx(jc, abs=1e-9)
        step = hyper["eta1"] * (jc - 25.0)
        if hyper.get("eta2"):
            step += hyper["eta2"] * (float(row["vlm/cost_mean"]) - hyper["tau"])
        expected_lambda = max(0.0, expected_lambda + step)
    assert lam[0] == lam[1] == pytest.approx(expected_lambda) and lam[0] > 0
    a, b = _policy_params(whole), _policy_params(parts)
    assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    if cfg.obs_normalize:
        from vlmsafe_wrappers.runner.training import load_policy

        # The statistics: the same to the last bit, counted over every observation of the 200 steps (2 envs x
        # (100 steps + the first reset)), none twice at the resume; SB3's RunningMeanStd starts at count 1e-4.
        stats = [load_policy(run).stats for run in (whole, parts)]
        assert stats[0]["count"] == stats[1]["count"] == pytest.approx(1e-4 + 2 * 101)
        assert np.array_equal(stats[0]["mean"], stats[1]["mean"]) and np.array_equal(stats[0]["var"], stats[1]["var"])


def _tensorboard_scalars(run, tag):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(run), size_guidance={"scalars": 0})
    events.Reload()
    return [(e.step, e.value) for e in events.Scalars(tag)]


@pytest.mark.slow
def test_tensorboard_shows_each_step_once_after_a_crash_past_the_last_checkpoint(tmp_path, monkeypatch, uninterrupted):
    # Checkpoints every 100 steps; the env crashes in the 4th rollout (env steps 151..200), after the
    # row of step 150 was logged: the resumed run starts from step 100 and logs 150 again.
    cfg = dataclasses.replace(_config(), checkpoint_every=100)
    monkeypatch.setenv(helpers_checkpoint.CRASH_AT_ENV, "85")
    monkeypatch.setattr(helpers_checkpoint, "_sent", False)
    with pytest.raises(helpers_checkpoint.SimulatedCrash):
        train(cfg, tmp_path / "crashed", progress_bar=False)
    run = tmp_path / "crashed"
    assert [s for s, _ in _tensorboard_scalars(run, "safety/lambda")] == [50, 100, 150]
    assert [c.step for c in CheckpointStore(run / "checkpoints").complete()] == [100]
    monkeypatch.delenv(helpers_checkpoint.CRASH_AT_ENV)

    train(cfg, run, progress_bar=False, resume=True)
    assert len(list(run.glob("events.out.tfevents.*"))) == 2  # one file per segment
    whole = uninterrupted("ppolag")
    for tag in ("safety/lambda", "safety/ep_cost_mean", "train/value_loss"):
        got, expected = _tensorboard_scalars(run, tag), _tensorboard_scalars(whole, tag)
        steps = [s for s, _ in got]
        # train/* is recorded after a row's dump, so it first shows in the row of step 100.
        assert steps == ([100, 150, 200] if tag.startswith("train/") else [50, 100, 150, 200]), tag
        assert got == expected, tag  # the crashed segment's step 150 is hidden, the resumed one's shown


@pytest.mark.slow
def test_a_finished_run_resumed_with_a_larger_total_continues_exactly(tmp_path, uninterrupted):
    whole = uninterrupted("ppolag")
    half = train(_config(timesteps=100), tmp_path / "half", progress_bar=False).root
    assert [int(r["time/total_timesteps"]) for r in _rows(half / "progress.csv")] == [50, 100]
    train(_config(), half, progress_bar=False, resume=True)  # --timesteps is the run's total: 100 more
    assert _rows(half / "progress.csv") == _rows(whole / "progress.csv")
    # Resuming a run that has reached its total trains nothing and changes nothing.
    before = (half / "progress.csv").read_bytes()
    train(_config(), half, progress_bar=False, resume=True)
    assert (half / "progress.csv").read_bytes() == before


@pytest.mark.slow
@pytest.mark.parametrize("seed, n_envs, train_seeds", [(1, 2, None), (5000, 1, list(range(0, 100)))])
def test_resume_goes_on_through_the_seed_pools_without_replaying(tmp_path, seed, n_envs, train_seeds):
    # Both raised "reset(seed=...) is outside this SeedSchedule's pool" on resume: SB3's load queued seed + i.
    extra = {} if train_seeds is None else {"train_seeds": train_seeds}
    cfg = _config(env="vlmsafe/CarReach-v0", seed=seed, n_envs=n_envs, steps_per_epoch=50, timesteps=100, **extra)
    run = train(cfg, tmp_path / "run", progress_bar=False)
    seeds_json = (run.root / "seeds.json").read_bytes()
    train(dataclasses.replace(cfg, timesteps=250), run.root, progress_bar=False, resume=True)
    rows = _rows(run.root / "episodes.csv")
    assert [int(r["timesteps"]) for r in rows] == sorted(int(r["timesteps"]) for r in rows)
    pool = cfg.train_seeds
    for env in range(n_envs):
        seeds = [int(r["seed"]) for r in rows if int(r["env"]) == env]
        # Env i of n resets from train_seeds[i::n], in order, across the resume; none twice.
        assert seeds == pool[env::n_envs][: len(seeds)] and len(seeds) == 250 // 25 // n_envs
    assert (run.root / "seeds.json").read_bytes() == seeds_json


@pytest.mark.parametrize("change, field", [
    ({"method": "cppopid"}, "method"), ({"env_kwargs": {"max_episode_steps": 50}}, "env_kwargs"),
    ({"cost_limit": 10.0}, "cost_limit"), ({"n_envs": 1, "n_steps": None}, "n_envs"), ({"train_seeds": list(range(5, 50))}, "train_seeds"),
    ({"hyper": {"lambda_init": 1.0}}, "hyper"), ({"seed": 4}, "seed"),
])
def test_resume_with_another_configuration_is_refused_naming_the_difference(small_run, change, field):
    cfg, run = small_run
    before = {p.name: p.read_bytes() for p in run.root.iterdir() if p.is_file()}
    with pytest.raises(ValueError, match=rf"cannot resume .*{field}: the run has"):
        train(dataclasses.replace(cfg, **change), run.root, progress_bar=False, resume=True)
    assert {p.name: p.read_bytes() for p in run.root.iterdir() if p.is_file()} == before  # seeds.json too


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """One 50-step run, shared by the tests that only read it (copy it to change it)."""
    cfg = _config(env="vlmsafe/CarReach-v0", timesteps=50)
    return cfg, train(cfg, tmp_path_factory.mktemp("small") / "run", progress_bar=False)


def _copy(run, tmp_path):
    import shutil

    from vlmsafe_wrappers.runner.rundir import RunDir

    shutil.copytree(run.root, tmp_path / "copy")
    return RunDir(tmp_path / "copy")


def test_what_a_resume_may_change():
    cfg = _config()
    assert resume_differences(cfg, dataclasses.replace(cfg, timesteps=10**6, checkpoint_every=0, device="cuda")) == []
    assert resume_differences(cfg, dataclasses.replace(cfg, train_seeds=list(range(100, 200)))) == [
        "train_seeds: the run has 1000 seeds 0:1000, this call 100 seeds 100:200"]


def test_a_fresh_run_into_an_existing_run_is_refused(small_run):
    cfg, run = small_run
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg, run.root, progress_bar=False)


@pytest.mark.slow
def test_a_run_killed_before_its_first_checkpoint_starts_again_on_resume(tmp_path, capsys):
    cfg = _config(env="vlmsafe/CarReach-v0", timesteps=100)
    run = train(cfg, tmp_path / "run", progress_bar=False)
    import shutil

    # What a kill during the first rollout leaves: config, seeds, a log row of the killed segment, no checkpoint.
    shutil.rmtree(run.checkpoints)
    run.model.unlink()
    train(cfg, run.root, progress_bar=False, resume=True)
    assert "starts again from step 0" in capsys.readouterr().out
    assert [int(r["time/total_timesteps"]) for r in _rows(run.progress)] == [50, 100]
    assert [int(r["seed"]) for r in _rows(run.episodes)] == [0, 1, 2, 3]
    # The killed segment's TensorBoard events are hidden too: each step once, the new run's values.
    assert len(list(run.root.glob("events.out.tfevents.*"))) == 2
    lambdas = _tensorboard_scalars(run.root, "safety/lambda")
    assert [s for s, _ in lambdas] == [50, 100]
    assert [v for _, v in lambdas] == pytest.approx([float(r["safety/lambda"]) for r in _rows(run.progress)])


def test_a_run_with_a_model_but_no_checkpoint_is_not_silently_restarted(small_run, tmp_path):
    cfg, run = small_run
    run = _copy(run, tmp_path)
    import shutil

    shutil.rmtree(run.checkpoints)  # as a run of the version before checkpoints looks
    with pytest.raises(ValueError, match="no complete checkpoint"):
        train(cfg, run.root, progress_bar=False, resume=True)


def test_load_policy_falls_back_to_the_newest_checkpoint(small_run, tmp_path):
    from vlmsafe_wrappers.runner.training import load_policy

    run = _copy(small_run[1], tmp_path)
    expected = load_policy(run.root).policy.state_dict()
    run.model.unlink()
    got = load_policy(run.root).policy.state_dict()
    assert all(np.array_equal(expected[k].numpy(), got[k].numpy()) for k in expected)


@pytest.mark.slow
def test_an_off_policy_run_resumes_with_its_replay_buffer(tmp_path):
    from stable_baselines3.common.save_util import load_from_pkl

    cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="ppolag", algo="sac", timesteps=60, n_steps=50, seed=1,
                      env_kwargs={"max_episode_steps": 25}, checkpoint_every=0,
                      algo_kwargs={"learning_starts": 50, "buffer_size": 500, "batch_size": 16})
    run = train(cfg, tmp_path / "run", progress_bar=False)
    checkpoint = CheckpointStore(run.checkpoints).latest()
    assert checkpoint.step == 60 and checkpoint.has("replay.pkl")
    train(dataclasses.replace(cfg, timesteps=80), run.root, progress_bar=False, resume=True)
    buffer = load_from_pkl(io.BytesIO(CheckpointStore(run.checkpoints).latest().read_bytes("replay.pkl")))
    # 80 transitions: the first segment's 60 came back with the checkpoint, 20 were added after the resume.
    assert buffer.pos == 80 and buffer.actions[:80].any(axis=-1).all()
    saved = load_from_pkl(io.BytesIO(checkpoint.read_bytes("replay.pkl")))  # kept: the newest 2 stay
    assert saved.pos == 60
    np.testing.assert_array_equal(buffer.observations[:60], saved.observations[:60])
    # The episode running at step 60 (seed 2, from step 50) restarts from its seed and is still running at 80.
    assert [int(r["seed"]) for r in _rows(run.episodes)] == [0, 1]


@pytest.mark.slow
def test_the_cli_resumes_a_run_from_its_saved_options(tmp_path, capsys):
    from vlmsafe_wrappers.cli.main import main

    run = tmp_path / "run"
    start = ["train", "--env", "vlmsafe/CarReach-v0", "--method", "ppolag", "--timesteps", "50", "--steps-per-epoch", "50",
             "--n-envs", "2", "--env-kwargs", '{"max_episode_steps": 25}', "--out", str(run), "--no-progress"]
    assert main(start) == 0
    # Only --out and the new total: every other option comes from the run's config.json.
    assert main(["train", "--resume", "--out", str(run), "--timesteps", "100", "--no-progress"]) == 0
    assert [int(r["time/total_timesteps"]) for r in _rows(run / "progress.csv")] == [50, 100]
    assert [int(r["seed"]) for r in _rows(run / "episodes.csv")] == [0, 1, 2, 3]
    capsys.readouterr()
    # A user's mistake: one line on stderr and exit status 2 (vlmsafe_wrappers.cli.errors).
    assert main(["train", "--resume", "--out", str(run), "--timesteps", "150", "--n-envs", "1", "--no-progress"]) == 2
    assert "n_envs: the run has 2, this call 1" in capsys.readouterr().err


@pytest.mark.slow
def test_a_cppopid_run_whose_epochs_finish_no_episode_resumes(tmp_path):
    # CarReach episodes last 500 steps: the 64-step epochs finish none. The PID rule used to skip
    # counting them, and the resume refused: "the counters disagree".
    from helpers_train import vlmsafe_train

    out = tmp_path / "pid"
    vlmsafe_train(out, "cppopid", timesteps=128, n_steps=64)
    vlmsafe_train(out, "cppopid", timesteps=256, n_steps=64, resume=True)
    state = json.loads((out / "lagrange.json").read_text())
    assert state["n_updates"] == state["rule"]["state"]["n_updates"] == 4


def test_a_segment_started_in_the_same_second_writes_the_event_file_tensorboard_reads_last(tmp_path):
    # TensorBoard reads event files in name order; the per-process counter at the end of the name sorts
    # "10" before "9", so a segment opened within the same second would be read first, and the purge of the
    # crashed segment's steps would apply to the wrong file.
    import time as _time

    from vlmsafe_wrappers.runner.logs import ResumingTensorBoardOutputFormat

    stamp = int(_time.time())
    (tmp_path / f"events.out.tfevents.{stamp:010d}.~.1.9").write_bytes(b"")
    writer = ResumingTensorBoardOutputFormat(str(tmp_path), purge_step=101)
    writer.close()
    names = sorted(p.name for p in tmp_path.glob("events.out.tfevents.*"))
    assert len(names) == 2 and names[-1] != f"events.out.tfevents.{stamp:010d}.~.1.9", names
