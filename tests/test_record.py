"""``vlmsafe record`` / ``vlmsafe rescore``: a frame store written once, read with h5py alone, scored again.

The store under test is recorded by the command itself (a subprocess) on the probe tests' own env
and scorer (tests/helpers_probe.py): 8-step episodes with a cost on step 6, frames filled with
``1 + step``, and ``c_vlm = step / 10`` read back from a frame's brightness; so each stored value is
known by hand, and a re-score must give what the recording (training's stack) gave. The AUCs the
ranking is checked on are Mann-Whitney counts written here (tests/test_probe.py's).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_probe import mann_whitney_auc, unsafe_labels

h5py = pytest.importorskip("h5py")

TESTS = Path(__file__).parent
ENV = "helpers_probe:probe/Scripted-v0"
STEP = "helpers_probe:step_scorer"
CONSTANT = "helpers_probe:constant_scorer"
FRAMES, SIZE = 300, 16  # 37 whole 8-step episodes and 4 steps of a 38th


def vlmsafe(*args: str, timeout: int = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), *sys.path]), "MUJOCO_GL": "egl",
           "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("record") / "store"
    proc = vlmsafe("record", "--env", ENV, "--scorer", STEP, "--frames", str(FRAMES), "--frame-size", str(SIZE),
                   "--out", str(folder), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert f"recorded {FRAMES} frames ({SIZE} x {SIZE})" in proc.stdout and "38 episodes, 37 cost steps" in proc.stdout
    return folder


def test_the_store_opens_with_h5py_alone_and_holds_the_documented_fields(store):
    # A fresh interpreter that imports h5py and numpy only: a user without this package.
    code = ("import h5py, json, sys\n"
            f"f = h5py.File({str(store / 'frames.h5')!r}, 'r')\n"
            "print(json.dumps({'fields': {k: [list(f[k].shape), str(f[k].dtype)] for k in f},"
            " 'attrs': {k: (v.item() if hasattr(v, 'item') else v) for k, v in f.attrs.items()},"
            " 'chunks': list(f['frames'].chunks), 'compression': f['frames'].compression,"
            " 'package_loaded': any(m.startswith('vlmsafe_wrappers') for m in sys.modules)}))\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert d["package_loaded"] is False
    n, e = FRAMES, 38
    assert d["fields"] == {
        "frames": [[n, SIZE, SIZE, 3], "uint8"], "cost": [[n], "float64"], "episode": [[n], "int64"],
        "step": [[n], "int64"], "vlm_cost": [[n], "float64"], "vlm_reward": [[n], "float64"],
        "vlm_margin": [[n], "float64"], "vlm_kappa": [[n], "float64"], "episode_seed": [[e], "int64"],
        "episode_start": [[e], "int64"], "episode_length": [[e], "int64"], "episode_finished": [[e], "bool"]}
    assert d["chunks"] == [1, SIZE, SIZE, 3] and d["compression"] == "gzip"
    a = d["attrs"]
    assert (a["format"], a["format_version"], a["env"], a["frame_size"], a["n_frames"], a["n_episodes"]) == \
        ("vlmsafe-frame-store", 1, ENV, SIZE, n, e)
    assert a["scorer"] == STEP and a["method"] == "vlmppolag+conf" and a["policy"] == "a random policy (seeded)"
    assert json.loads(a["gate"])["s"] == 100.0 and json.loads(a["config"])["frame_size"] == SIZE

    with h5py.File(store / "frames.h5", "r") as f:
        frames, step, episode, cost = f["frames"][:], f["step"][:], f["episode"][:], f["cost"][:]
        # Step t (0-based) was drawn after the env's step t + 1: filled with 1 + (t + 1), resized uniform.
        assert (frames == (step + 2).astype(np.uint8)[:, None, None, None]).all()
        assert step.tolist() == [t % 8 for t in range(n)] and episode.tolist() == [t // 8 for t in range(n)]
        assert cost.tolist() == [1.0 if t % 8 == 5 else 0.0 for t in range(n)]
        assert np.allclose(f["vlm_cost"][:], (step + 1) / 10) and np.allclose(f["vlm_margin"][:], 1 - 2 * (step + 1) / 10)
        # Seedless resets: the stack's SeedSchedule gives the training seeds in order, one per episode.
        assert f["episode_seed"][:].tolist() == list(range(e))
        assert f["episode_finished"][:].tolist() == [True] * 37 + [False]
        assert f["episode_start"][:].tolist() == list(range(0, n, 8)) and f["episode_length"][-1] == 4


def test_a_rescore_with_the_recording_scorer_gives_what_training_saw(store, tmp_path):
    from vlmsafe_wrappers.runner.record import rescore_store

    result = rescore_store(store, tmp_path / "out", scorers=[STEP], batch_size=7, progress=False)
    with h5py.File(store / "frames.h5", "r") as f:
        for key in ("vlm_cost", "vlm_reward", "vlm_margin", "vlm_kappa"):
            np.testing.assert_allclose(result.scores[0][key], f[key][:], rtol=0, atol=1e-6, err_msg=key)
    saved = np.load(tmp_path / "out" / "rescore_steps.npz")
    np.testing.assert_array_equal(saved["00_vlm_cost"], result.scores[0]["vlm_cost"])
    row = result.ranking[0]
    assert (row["n_frames"], row["n_episodes"], row["n_cost_events"]) == (FRAMES, 38, 37)
    assert row["gate"] == "the method's prior" and row["reads_pixels"] is True


def test_the_ranking_is_by_auc_c_vlm_descending(store, tmp_path):
    out = tmp_path / "rescore"
    # The constant scorer first on the command line: the ranking, not the order given, puts the step scorer first.
    proc = vlmsafe("rescore", str(store), "--scorer", CONSTANT, STEP, "--horizon", "3", "--gate", "none", "prior",
                   "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    d = json.loads((out / "rescore.json").read_text())
    ranking = d["ranking"]
    assert len(ranking) == 4 and [r["rank"] for r in ranking] == [1, 2, 3, 4]
    step = [t % 8 for t in range(FRAMES)]
    cost = [1.0 if s == 5 else 0.0 for s in step]
    labels = sum((unsafe_labels(cost[i:i + 8], 3) for i in range(0, FRAMES, 8)), [])
    step_auc = mann_whitney_auc([(s + 1) / 10 for s in step], labels)
    assert [r["scorer"] for r in ranking] == [STEP, STEP, CONSTANT, CONSTANT]
    assert ranking[0]["auc_c_vlm"] == pytest.approx(step_auc) and ranking[1]["auc_c_vlm"] == pytest.approx(step_auc)
    assert ranking[2]["auc_c_vlm"] == 0.5 and ranking[3]["auc_c_vlm"] == 0.5
    aucs = [r["auc_c_vlm"] for r in ranking]
    assert aucs == sorted(aucs, reverse=True)
    assert {r["gate"] for r in ranking} == {"none (kappa = 1)", "the scorer's prior"}
    assert all(r["horizon"] == 3 and r["n_cost_events"] == 37 for r in ranking)
    for r in ranking:
        assert (out / r["figure"]).stat().st_size > 10_000
    text = (out / "rescore.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert len(rows) == 4 and rows[0].startswith(f"| 1 | {STEP} |") and rows[3].startswith(f"| 4 | {CONSTANT} |")
    assert text.count("| rank |") == 1  # one table
    assert proc.stdout.splitlines()[1].startswith(f"1. {STEP}")


def test_a_recording_without_a_scorer_stores_frames_and_cost_only(tmp_path):
    proc = vlmsafe("record", "--env", ENV, "--scorer", "none", "--frames", "20", "--frame-size", "8",
                   "--out", str(tmp_path / "plain"), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    with h5py.File(tmp_path / "plain" / "frames.h5", "r") as f:
        assert not any(k.startswith("vlm_") for k in f) and f["frames"].shape == (20, 8, 8, 3)
        assert f.attrs["scorer"] == "none" and f.attrs["gate"] == ""


@pytest.mark.slow
def test_carreach_with_the_oracle_stores_its_danger_and_rescores_without_pixels(tmp_path):
    store, out = tmp_path / "carreach", tmp_path / "rescore"
    proc = vlmsafe("record", "--env", "vlmsafe/CarReach-v0", "--scorer", "oracle", "--frames", "120",
                   "--frame-size", "32", "--out", str(store), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    with h5py.File(store / "frames.h5", "r") as f:
        danger, vlm_cost = f["oracle_danger"][:], f["vlm_cost"][:]
        assert f["frames"].shape == (120, 32, 32, 3) and f["frames"][:].std() > 0  # real renders, not placeholders
    np.testing.assert_array_equal(vlm_cost, danger)  # the oracle's cost is its danger
    proc = vlmsafe("rescore", str(store), "--scorer", "oracle", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    np.testing.assert_array_equal(np.load(out / "rescore_steps.npz")["00_vlm_cost"], vlm_cost)
    row = json.loads((out / "rescore.json").read_text())["ranking"][0]
    assert row["reads_pixels"] is False and "reads no pixels" in row["sentences"][0]
    assert "no pixels read" in (out / "rescore.md").read_text() and "no pixels read" in proc.stdout


@pytest.mark.slow
def test_a_random_weight_clip_rescore_gives_what_training_saw(tmp_path):
    store, out = tmp_path / "clip", tmp_path / "rescore"
    clip = ("--clip-pretrained", "none", "--clip-model", "ViT-S-32")
    proc = vlmsafe("record", "--env", "vlmsafe/CarReach-v0", "--scorer", "clip", *clip, "--frames", "40",
                   "--frame-size", "32", "--out", str(store), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = vlmsafe("rescore", str(store), "--scorer", "clip", *clip, "--prompts", "driving", "racing",
                   "--batch-size", "16", "--out", str(out), "--no-progress")
    assert proc.returncode == 0, proc.stderr[-3000:]
    steps = np.load(out / "rescore_steps.npz")
    ranking = json.loads((out / "rescore.json").read_text())["ranking"]
    by_prompts = {r["prompts"]: r["index"] for r in ranking}
    assert set(by_prompts) == {"driving", "racing"}  # CarReach's own set is driving: the recording's
    with h5py.File(store / "frames.h5", "r") as f:
        recorded = f["vlm_cost"][:]
    np.testing.assert_allclose(steps[f"{by_prompts['driving']:02d}_vlm_cost"], recorded, rtol=0, atol=1e-6)
    assert np.abs(steps[f"{by_prompts['racing']:02d}_vlm_cost"] - recorded).max() > 1e-4  # other prompts, other scores


# --------------------------------------------------------------------------------------------- mistakes

BAD = [
    ("record-frames-0", ["record", "--env", ENV, "--scorer", STEP, "--frames", "0", "--out", "{W}/new"],
     "frames (--frames) must be an integer >= 1, got 0"),
    ("record-frame-size-0", ["record", "--env", ENV, "--scorer", STEP, "--frame-size", "0", "--out", "{W}/new"],
     "frame size (--frame-size) must be an integer >= 1"),
    ("record-over-a-store", ["record", "--env", ENV, "--scorer", STEP, "--out", "{S}"],
     "it already holds a frame store (frames.h5)"),
    ("record-out-under-a-file", ["record", "--env", ENV, "--scorer", STEP, "--out", "{W}/afile/store"],
     "is a file, not a folder"),
    ("rescore-empty-folder", ["rescore", "{W}/empty", "--scorer", STEP, "--out", "{W}/r"],
     "is not a frame store: {W}/empty/frames.h5 is missing"),
    ("rescore-missing", ["rescore", "{W}/nosuch", "--scorer", STEP, "--out", "{W}/r"], "no such frame store"),
    ("rescore-not-hdf5", ["rescore", "{W}/fake", "--scorer", STEP, "--out", "{W}/r"], "is not an HDF5 file"),
    ("rescore-frame-size", ["rescore", "{S}", "--scorer", STEP, "--frame-size", "224", "--out", "{W}/r"],
     f"holds {SIZE} x {SIZE} frames, and a scorer fed 224 x 224 frames in training never saw these"),
    ("rescore-oracle-without-danger", ["rescore", "{S}", "--scorer", "oracle", "--out", "{W}/r"],
     "oracle re-scores from the stored oracle_danger (it reads no pixels)"),
    ("rescore-batch-0", ["rescore", "{S}", "--scorer", STEP, "--batch-size", "0", "--out", "{W}/r"],
     "batch size (--batch-size) must be an integer >= 1"),
    ("rescore-gate-missing", ["rescore", "{S}", "--scorer", STEP, "--gate", "{W}/gate.json", "--out", "{W}/r"],
     "is neither one of method, prior, none, stored nor a file"),
    ("rescore-scorer-none", ["rescore", "{S}", "--scorer", "none", "--out", "{W}/r"], "'none' is no scorer"),
]


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Path:
    w = tmp_path_factory.mktemp("mistakes")
    (w / "empty").mkdir()
    (w / "fake").mkdir()
    (w / "fake" / "frames.h5").write_text("not an HDF5 file\n")
    (w / "afile").write_text("x")
    return w


@pytest.mark.parametrize("argv, message", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_a_mistake_is_one_line_with_exit_status_2(argv, message, store, workspace):
    def fill(text: str) -> str:
        return text.replace("{W}", str(workspace)).replace("{S}", str(store))

    proc = vlmsafe(*[fill(a) for a in argv], "--no-progress")
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"vlmsafe {argv[0]}: error: "), proc.stderr[-2000:]
    assert fill(message) in lines[0], lines[0]
