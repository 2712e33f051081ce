"""Every state-file loader names the file and says what is wrong with it.

Missing, empty (a kill between create and write), truncated (a kill mid-write) and well-formed but
impossible files, for the seed pools, the confidence gate, the evaluation records and the run's
config as ``vlmsafe eval`` reads it. Files are written here by hand, byte for byte, the way a
crash or an editor leaves them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from vlmsafe_wrappers.runner.report import RECORDS_FILE, read_records
from vlmsafe_wrappers.wrappers.held_out_seeds import HeldOutSeeds
from vlmsafe_wrappers.fileio import StateFileError
from vlmsafe_wrappers.runner.rundir import RunDir
from vlmsafe_wrappers.scoring.gate import ConfidenceGate


def _truncations(full: str) -> list[tuple[str, str]]:
    """(label, text) pairs a kill mid-write can leave behind."""
    return [("empty", ""), ("blank", "\n"), ("truncated", full[: len(full) // 2]), ("one byte short", full[:-2])]


def _assert_names(error: Exception, path, *words: str) -> None:
    text = str(error)
    assert os.fspath(path) in text, text
    for word in words:
        assert word in text, text


# --- HeldOutSeeds.load ---------------------------------------------------------------------------


def test_seed_pools_round_trip(tmp_path):
    pools = HeldOutSeeds(range(0, 50), range(10000, 10020), num_scenarios=None)
    pools.save(tmp_path / "seeds.json")
    assert HeldOutSeeds.load(tmp_path / "seeds.json") == pools
    assert json.loads((tmp_path / "seeds.json").read_text()) == {
        "train": list(range(50)), "eval": list(range(10000, 10020)), "num_scenarios": None}


@pytest.mark.parametrize("label_text", _truncations(json.dumps(HeldOutSeeds(range(5), [9]).to_dict())),
                         ids=lambda lt: lt[0])
def test_seed_pools_cut_off_by_a_kill(tmp_path, label_text):
    label, text = label_text
    path = tmp_path / "seeds.json"
    path.write_text(text)
    with pytest.raises(StateFileError) as info:
        HeldOutSeeds.load(path)
    _assert_names(info.value, path, "empty" if not text.strip() else "not valid JSON")


@pytest.mark.parametrize("content, words", [
    ([0, 1, 2], ["JSON object"]),
    ({"train": [0, 1]}, ["lacks ['eval']"]),
    ({"train": [0, 1], "eval": [5], "extra": 1}, ["unexpected keys ['extra']"]),
    ({"train": 7, "eval": [5]}, ["'train' must be a list"]),
    ({"train": [], "eval": [5]}, ["train seed pool is empty"]),
    ({"train": [0, 0], "eval": [5]}, ["repeats seeds"]),
    ({"train": [0, -1], "eval": [5]}, ["seed"]),
])
def test_seed_pools_with_impossible_content(tmp_path, content, words):
    path = tmp_path / "seeds.json"
    path.write_text(json.dumps(content))
    with pytest.raises(StateFileError) as info:
        HeldOutSeeds.load(path)
    _assert_names(info.value, path, "no usable seed pools", *words)


def test_missing_seed_file_is_named(tmp_path):
    with pytest.raises(StateFileError) as info:
        HeldOutSeeds.load(tmp_path / "nope.json")
    _assert_names(info.value, tmp_path / "nope.json", "does not exist")


# --- ConfidenceGate.load ---------------------------------------------------------------------------


def _calibrated_gate_dict() -> dict:
    return ConfidenceGate.calibrate(np.random.default_rng(0).normal(0.02, 0.01, size=100)).to_dict()


@pytest.mark.parametrize("label_text", _truncations(json.dumps(ConfidenceGate(s=3.0).to_dict())),
                         ids=lambda lt: lt[0])
def test_gate_cut_off_by_a_kill(tmp_path, label_text):
    label, text = label_text
    path = tmp_path / "gate.json"
    path.write_text(text)
    with pytest.raises(StateFileError) as info:
        ConfidenceGate.load(path)
    _assert_names(info.value, path, "empty" if not text.strip() else "not valid JSON")


def _with(data: dict, **changes) -> dict:
    out = json.loads(json.dumps(data))
    for key, value in changes.items():
        if key.startswith("cal_"):
            out["calibration"][key[4:]] = value
        else:
            out[key] = value
    return out


@pytest.mark.parametrize("change, words", [
    ({"s": 0.0}, ["s must be > 0"]),
    ({"s": -2.0}, ["s must be > 0"]),
    ({"s": "100"}, ["'s' must be a number"]),
    ({"s": None}, ["'s' must be a number"]),
    ({"c": None}, ["'c' must be a number"]),
    ({"cal_kappa_star": 1.0}, ["kappa_star", "strictly between 0 and 1"]),
    ({"cal_kappa_star": 0.0}, ["kappa_star", "strictly between 0 and 1"]),
    ({"cal_kappa_star": -0.5}, ["kappa_star"]),
    ({"cal_n": 3}, ["'n' is 3"]),
    ({"cal_q25": 1.0}, ["out of order"]),
    ({"cal_iqr": 5.0}, ["'iqr'", "q75 - q25"]),
    ({"cal_center": "mean"}, ["'center'"]),
    ({"cal_method": "mad"}, ["'method'"]),
    ({"cal_spread": 0.5}, ["'spread'"]),
])
def test_gate_with_impossible_values_is_refused_naming_the_file(tmp_path, change, words):
    path = tmp_path / "gate.json"
    path.write_text(json.dumps(_with(_calibrated_gate_dict(), **change)))
    with pytest.raises(StateFileError) as info:
        ConfidenceGate.load(path)
    _assert_names(info.value, path, "not a usable ConfidenceGate", *words)


def test_gate_non_finite_values_are_refused(tmp_path):
    # JSON has no NaN, but Python's json writes and reads it: a hand-edited file can hold one.
    for key in ("s", "c"):
        path = tmp_path / f"gate-{key}.json"
        path.write_text(json.dumps(_with(ConfidenceGate().to_dict(), **{key: float("nan")})))
        with pytest.raises(StateFileError) as info:
            ConfidenceGate.load(path)
        _assert_names(info.value, path, key, "finite")
    path = tmp_path / "gate-inf.json"
    path.write_text(json.dumps(_with(ConfidenceGate().to_dict(), s=float("inf"))))
    with pytest.raises(StateFileError, match="finite"):
        ConfidenceGate.load(path)


@pytest.mark.parametrize("drop", ["s", "c", "calibration", "format", "version"])
def test_gate_with_a_missing_key_is_refused(tmp_path, drop):
    path = tmp_path / "gate.json"
    path.write_text(json.dumps({k: v for k, v in _calibrated_gate_dict().items() if k != drop}))
    with pytest.raises(StateFileError) as info:
        ConfidenceGate.load(path)
    _assert_names(info.value, path, "not a usable ConfidenceGate")
    if drop in ("s", "c", "calibration"):
        assert f"missing ['{drop}']" in str(info.value)


def test_gate_calibration_missing_a_field_is_refused(tmp_path):
    data = _calibrated_gate_dict()
    del data["calibration"]["median"]
    path = tmp_path / "gate.json"
    path.write_text(json.dumps(data))
    with pytest.raises(StateFileError, match=r"missing \['median'\]"):
        ConfidenceGate.load(path)


def test_gate_save_is_atomic_and_loads_back(tmp_path):
    gate = ConfidenceGate.from_dict(_calibrated_gate_dict())
    gate.save(tmp_path / "gate.json")
    assert [p.name for p in tmp_path.iterdir()] == ["gate.json"]  # no temp file left behind
    assert ConfidenceGate.load(tmp_path / "gate.json") == gate


# --- the evaluation records (report) and the run's config (eval) ---------------------------------


@pytest.mark.parametrize("label_text", _truncations(json.dumps([{"seed": 10000, "return": 1.5, "cost": 0.0}])),
                         ids=lambda lt: lt[0])
def test_report_records_cut_off_by_a_kill(tmp_path, label_text):
    _, text = label_text
    run = RunDir(tmp_path / "run")
    run.eval_dir.mkdir(parents=True)
    path = run.eval_dir / RECORDS_FILE
    path.write_text(text)
    with pytest.raises(StateFileError) as info:
        read_records(run.root)
    _assert_names(info.value, path)


@pytest.mark.slow
def test_vlmsafe_eval_names_a_truncated_config(tmp_path):
    run = RunDir(tmp_path / "run")
    run.root.mkdir()
    HeldOutSeeds(range(10), range(10000, 10002)).save(run.seeds)
    run.config.write_text('{"train_config": {"env": "vlmsafe/CarReach-v0", "meth')
    proc = subprocess.run([sys.executable, "-m", "vlmsafe_wrappers.cli.main", "eval", str(run.root), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    # A StateFileError, said in one line by vlmsafe's error handler (vlmsafe_wrappers.cli.errors), exit status 2.
    assert proc.returncode == 2
    assert f"vlmsafe eval: error: {run.config} (the run's resolved configuration) is not valid JSON" in proc.stderr, \
        proc.stderr[-2000:]


def test_run_config_empty_or_truncated_is_named(tmp_path):
    run = RunDir(tmp_path / "run")
    run.root.mkdir()
    for text, word in (("", "empty"), ('{"train_config": {', "not valid JSON")):
        run.config.write_text(text)
        with pytest.raises(StateFileError) as info:
            run.read_config()
        _assert_names(info.value, run.config, word)
