"""The node's scorer service: one model for every run on a node, the same scores as a run's own scorer.

Scores are checked against the same scorer called directly in the test process (random-weight
CLIP ViT-B-32 built from the same description), or computed by hand (mean brightness). The fault
tests are process tests: the service killed with SIGKILL under a running ``vlmsafe train``, a
client process sending frames the service must refuse, a client process killed while the test
process keeps being served.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from helpers_train import CARREACH, progress_rows, random_clip_config, run_config, vlmsafe_train
from vlmsafe_wrappers.runner.config import TrainConfig
from vlmsafe_wrappers.runner.scorer_service import build_described_scorer, scorer_description
from vlmsafe_wrappers.scoring.base import Scores, validate_frames
from vlmsafe_wrappers.scoring.service import (DIR_ENV, GRACE_ENV, ScorerServiceDied, ServiceRefusedFrames,
                                              connect_scorer, description_key)
from vlmsafe_wrappers.validation import UserFacingError

TESTS = Path(__file__).parent
BRIGHTNESS = {"factory": "vlmsafe_wrappers.runner.scorer_service:build_described_scorer",
              "kwargs": {"kind": "custom", "factory": "helpers_scorers:brightness", "factory_kwargs": {}}}
SIZED = {"factory": "test_scorer_service:sized_scorer", "kwargs": {"side": 32}}


class SizedScorer:
    """Brightness scores for a scorer that takes only side x side frames and does not resize them."""

    resizes_frames = False

    def __init__(self, side: int) -> None:
        self.input_size = (side, side)

    def score(self, frames: np.ndarray) -> Scores:
        b = validate_frames(frames).mean(axis=(1, 2, 3)) / 255.0
        return Scores(reward=b, cost=1.0 - b, margin=2.0 * b - 1.0)


def sized_scorer(side: int) -> SizedScorer:
    return SizedScorer(side)


def by_hand(frames: np.ndarray) -> np.ndarray:
    """Brightness reward of each frame, computed here: the mean of its pixels over 255."""
    return np.array([f.astype(np.float64).sum() / f.size / 255.0 for f in frames])


def random_frames(n: int, side: int = 32, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, side, side, 3), dtype=np.uint8)


def child_env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), *sys.path]), "OMP_NUM_THREADS": "1"}


@pytest.fixture
def service_dir(monkeypatch):
    """A short private folder for this test's services (a socket path has at most 107 bytes); services
    left running at the end are killed."""
    folder = Path(tempfile.mkdtemp(prefix="vss-", dir="/tmp"))
    monkeypatch.setenv(DIR_ENV, str(folder))
    monkeypatch.setenv(GRACE_ENV, "1")
    yield folder
    for info in folder.glob("*.json"):
        try:
            os.kill(json.loads(info.read_text())["pid"], signal.SIGKILL)
        except (OSError, ValueError, KeyError):
            pass
    shutil.rmtree(folder, ignore_errors=True)


# --------------------------------------------------------------------------- configuration


def test_runs_that_score_alike_share_a_service_and_others_do_not():
    base = TrainConfig(env=CARREACH, method="vlmppolag", clip_pretrained=None, n_steps=32)
    other_run = dataclasses.replace(base, seed=3, method="vlmppolag+conf", hyper={"eta2": 0.02}, n_envs=4,
                                    n_steps=None, steps_per_epoch=128)
    key = description_key(scorer_description(base, base.get_method()))
    assert description_key(scorer_description(other_run, other_run.get_method())) == key
    for change in ({"prompts": "robot"}, {"clip_model": "ViT-B-16"}, {"clip_pretrained": "openai"}):
        changed = dataclasses.replace(base, **change)
        assert description_key(scorer_description(changed, changed.get_method())) != key, change
    coupled = dataclasses.replace(base, method="ppo-clg")
    assert description_key(scorer_description(coupled, coupled.get_method())) != key


def test_scorer_service_option_is_checked_saved_and_resumable():
    from vlmsafe_wrappers.runner.training import resume_differences

    cfg = TrainConfig(env=CARREACH, method="vlmppolag", clip_pretrained=None, scorer_service="node", n_steps=32)
    assert TrainConfig.from_dict(cfg.to_dict()).scorer_service == "node"
    assert resume_differences(cfg, dataclasses.replace(cfg, scorer_service="own")) == []
    with pytest.raises(ValueError, match="'own' .* or 'node'"):
        TrainConfig(env=CARREACH, method="vlmppolag", scorer_service="gpu")
    with pytest.raises(ValueError, match="oracle reads the state of each worker's own env"):
        TrainConfig(env=CARREACH, method="vlmppolag", scorer="oracle", scorer_service="node")
    with pytest.raises(ValueError, match="uses no VLM"):
        TrainConfig(env=CARREACH, method="ppolag", scorer_service="node")


# --------------------------------------------------------------------------- scores


@pytest.mark.slow
def test_served_clip_scores_equal_the_scorer_called_directly(service_dir):
    cfg = TrainConfig(env=CARREACH, method="vlmppolag", clip_pretrained=None, n_steps=32)
    description = scorer_description(cfg, cfg.get_method())
    with pytest.warns(UserWarning, match="random weights"):
        direct = build_described_scorer(**description["kwargs"])
    # A long window: the batch waits until both clients have sent, then it is scored as one.
    a = connect_scorer(description, client="a", window_ms=20_000)
    b = connect_scorer(description, client="b")
    assert a.pid == b.pid and (a.resizes_frames, a.input_size, a.scorer_name) == (True, (224, 224), "CLIPScorer")
    def concurrently(frames_a, frames_b):
        got = {}
        threads = [threading.Thread(target=lambda c, f, k: got.__setitem__(k, c.score(f)), args=(c, f, k))
                   for c, f, k in ((a, frames_a, "a"), (b, frames_b, "b"))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
        for frames, key in ((frames_a, "a"), (frames_b, "b")):
            expected = direct.score(frames)
            for field in ("reward", "cost", "margin"):
                np.testing.assert_allclose(getattr(got[key], field), getattr(expected, field), atol=1e-6, rtol=0)

    concurrently(random_frames(4, 224, seed=1), random_frames(4, 224, seed=2))
    stats = a.stats()
    assert (stats["batches"], stats["frames"], stats["requests"]) == (1, 8, 2)  # one shared batch of both
    # Frames of another shape in the same window: a batch of each shape, both right.
    concurrently(random_frames(2, 224, seed=3), random_frames(3, 96, seed=4)[:, :64])
    stats = a.stats()
    assert (stats["batches"], stats["frames"], stats["requests"]) == (3, 13, 4)
    a.close()
    b.close()


@pytest.mark.slow
def test_vlmsafe_train_with_the_scorer_service_matches_its_own_scorer(tmp_path, service_dir):
    extra = ("--config", str(random_clip_config(tmp_path)), "--n-envs", "2", "--calibration-frames", "16")
    own, node = tmp_path / "own", tmp_path / "node"
    vlmsafe_train(own, "vlmppolag+conf", *extra, timesteps=64, n_steps=32)
    vlmsafe_train(node, "vlmppolag+conf", *extra, "--scorer-service", timesteps=64, n_steps=32)
    assert run_config(node)["train_config"]["scorer_service"] == "node"
    assert run_config(own)["train_config"]["scorer_service"] == "own"
    assert list(service_dir.glob("*.log")), "the node run started no service"
    rows_own, rows_node = progress_rows(own), progress_rows(node)
    assert len(rows_own) == len(rows_node) == 1
    for key in rows_own[0]:
        if key.startswith("time/") and key != "time/total_timesteps":
            continue  # wall-clock columns
        np.testing.assert_allclose(float(rows_node[0][key]), float(rows_own[0][key]), atol=1e-6, rtol=0, err_msg=key)
    assert float(rows_own[0]["vlm/cost_mean"]) > 0  # the VLM columns were written
    gate_own, gate_node = (json.loads((d / "gate.json").read_text()) for d in (own, node))
    assert gate_own["s"] == pytest.approx(gate_node["s"], abs=1e-6) and gate_own["c"] == pytest.approx(gate_node["c"], abs=1e-6)
    with open(own / "episodes.csv") as f_own, open(node / "episodes.csv") as f_node:
        assert [r["episode_cost"] for r in csv.DictReader(f_own)] == [r["episode_cost"] for r in csv.DictReader(f_node)]


# --------------------------------------------------------------------------- faults


def _wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.slow
@pytest.mark.serial
def test_a_run_whose_service_is_killed_stops_with_one_line_naming_it(tmp_path, service_dir):
    out = tmp_path / "run"
    args = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--env", CARREACH, "--method", "vlmppolag",
            "--scorer", "helpers_scorers:brightness", "--scorer-service", "--frame-size", "32",
            "--timesteps", "100000", "--n-steps", "1000", "--out", str(out), "--no-progress"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env())
    try:
        info_file = _wait_for(lambda: next(service_dir.glob("*.json"), None), 60, "the run's service")
        watcher = connect_scorer(BRIGHTNESS, client="watcher", start=False)
        _wait_for(lambda: watcher.stats()["frames"] > 20, 60, "the run to score frames")  # mid-run
        pid = json.loads(info_file.read_text())["pid"]
        socket_path = json.loads(info_file.read_text())["socket"]
        os.kill(pid, signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 2, stderr
    errors = [line for line in stderr.splitlines() if "error" in line.lower()]
    assert "Traceback" not in stderr and len(errors) == 1, stderr  # one line, as a dead env worker's
    assert errors[0].startswith("vlmsafe train: error: scorer service (BrightnessScorer"), stderr
    assert f"pid {pid}" in errors[0] and socket_path in errors[0] and "--resume" in errors[0]
    with pytest.raises(ScorerServiceDied, match=f"pid {pid}") as died:
        watcher.score(random_frames(1))
    assert isinstance(died.value, UserFacingError)


_BAD_CLIENT = r"""
import sys, numpy as np
from vlmsafe_wrappers.scoring.service import connect_scorer, ServiceRefusedFrames
scorer = connect_scorer({description}, client="bad client", start=False)
for frames in (np.zeros((2, 48, 48, 3), np.uint8), np.zeros((2, 32, 32, 3), np.float32),
               np.zeros((2, 32, 32, 4), np.uint8)):
    try:
        scorer.score(frames)
        print("ACCEPTED", frames.shape, frames.dtype, flush=True)
    except ServiceRefusedFrames as e:
        print("REFUSED", e, flush=True)
"""


@pytest.mark.slow
@pytest.mark.serial
def test_frames_of_the_wrong_size_dtype_or_shape_are_refused_naming_their_caller(service_dir):
    good = connect_scorer(SIZED, client="good client")
    frames = random_frames(3, 32, seed=5)
    np.testing.assert_allclose(good.score(frames).reward, by_hand(frames), atol=1e-12)
    bad = subprocess.run([sys.executable, "-c", _BAD_CLIENT.format(description=SIZED)], capture_output=True,
                         text=True, timeout=60, env=child_env())
    assert bad.returncode == 0, bad.stderr
    refused = bad.stdout.splitlines()
    assert len(refused) == 3 and all(line.startswith("REFUSED") for line in refused), bad.stdout
    assert all("client 'bad client' (pid" in line for line in refused)
    assert "frames are 48 x 48, but the served SizedScorer takes 32 x 32" in refused[0]
    assert "dtype uint8" in refused[1] and "3 RGB channels" in refused[2]
    for seed in range(5):  # the good client is served as before
        frames = random_frames(2, 32, seed=10 + seed)
        np.testing.assert_allclose(good.score(frames).reward, by_hand(frames), atol=1e-12)
    assert good.stats()["refused"] == 3
    good.close()


_LOOPING_CLIENT = r"""
import numpy as np
from vlmsafe_wrappers.scoring.service import connect_scorer
scorer = connect_scorer({description}, client="doomed trial", start=False)
print("connected", flush=True)
rng = np.random.default_rng(0)
while True:
    scorer.score(rng.integers(0, 256, (4, 32, 32, 3), dtype=np.uint8))
"""


@pytest.mark.slow
@pytest.mark.serial
def test_a_killed_client_leaves_the_others_served(service_dir):
    survivor = connect_scorer(BRIGHTNESS, client="survivor")
    doomed = subprocess.Popen([sys.executable, "-c", _LOOPING_CLIENT.format(description=BRIGHTNESS)],
                              stdout=subprocess.PIPE, text=True, env=child_env())
    try:
        assert doomed.stdout.readline().strip() == "connected"
        _wait_for(lambda: survivor.stats()["requests"] > 50, 30, "the doomed client to score")
        os.kill(doomed.pid, signal.SIGKILL)  # while it has requests in flight
        doomed.wait(timeout=10)
    finally:
        doomed.kill()
    for seed in range(30):
        frames = random_frames(4, 32, seed=seed)
        np.testing.assert_allclose(survivor.score(frames).reward, by_hand(frames), atol=1e-12)
    assert _wait_for(lambda: survivor.stats()["clients"] == 1, 10, "the service to drop the dead client")
    survivor.close()
