"""A run directory, a --config file or a sweep file that names code is imported only when trusted (issue 34).

Each scorer module here leaves a mark when it is imported (``<module>.imported`` beside it), as
any code in a module could run a command: a refusal must leave no mark, and ``--trust-code`` (or
the same path given as ``--scorer``) must import it. The commands run as a user runs them, in
subprocesses (``python -m vlmsafe_wrappers``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vlmsafe_wrappers.runner.trust import CodePath, UntrustedCode, check_trusted, code_paths, sweep_code_paths

TESTS = Path(__file__).resolve().parent
CARREACH = "vlmsafe/CarReach-v0"
SMALL = ["--frame-size", "16", "--env-kwargs", '{"width": 32, "height": 32}', "--n-epochs", "1", "--net-arch", "8"]

#: a scorer factory whose module writes a file beside itself when imported: code ran
SCORER_MODULE = '''"""A constant scorer (c_vlm = value) whose import leaves a mark, as any module's code could."""
from pathlib import Path

import numpy as np

from vlmsafe_wrappers.scoring.base import Scores, validate_frames

Path(__file__).with_suffix(".imported").write_text("imported")


class Constant:
    def __init__(self, value):
        self.value = value

    def score(self, frames):
        c = np.full(len(validate_frames(frames)), float(self.value))
        return Scores(reward=1.0 - c, cost=c, margin=1.0 - 2.0 * c)


def make(value=0.4):
    return Constant(value)
'''


def write_scorer_module(folder: Path, name: str) -> Path:
    """``folder/name.py`` (``name:make``); returns the mark its import leaves."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.py").write_text(SCORER_MODULE)
    return folder / f"{name}.imported"


def vlmsafe(*args: str, modules: Path | list[Path], timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m vlmsafe_wrappers ARGS`` with the scorer modules' folders (and tests/) on PYTHONPATH."""
    folders = [str(m) for m in (modules if isinstance(modules, list) else [modules])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([*folders, str(TESTS), *sys.path]), "MUJOCO_GL": "egl",
           "OMP_NUM_THREADS": "1", "PYTHONDONTWRITEBYTECODE": "1"}
    env.pop("VLMSAFE_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "vlmsafe_wrappers", *args], capture_output=True, text=True,
                          timeout=timeout, env=env)


def train_args(out: Path, method: str, *extra: str, timesteps: int = 100) -> list[str]:
    return ["train", "--env", CARREACH, "--method", method, "--timesteps", str(timesteps), "--n-steps", "100",
            "--out", str(out), "--no-progress", *SMALL, *extra]


def one_line_refusal(proc: subprocess.CompletedProcess, command: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stdout[-2000:], proc.stderr[-3000:])
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.startswith(f"vlmsafe {command}: error: ")]
    assert len(lines) == 1 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    return lines[0]


def ok(proc: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert proc.returncode == 0, (proc.returncode, proc.stdout[-3000:], proc.stderr[-3000:])
    return proc


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """Two tiny CarReach runs: vlmppolag with the scorer ``trained_scorer:make`` (value 0.3), and ppolag (no VLM)."""
    root = tmp_path_factory.mktemp("trust")
    modules = root / "modules"
    mark = write_scorer_module(modules, "trained_scorer")
    custom, plain = root / "custom", root / "novlm"
    ok(vlmsafe(*train_args(custom, "vlmppolag", "--scorer", "trained_scorer:make", "--scorer-kwargs",
                           '{"value": 0.3}'), modules=modules))
    ok(vlmsafe(*train_args(plain, "ppolag"), modules=modules))
    mark.unlink()  # training imported it, as the command line said
    return {"custom": custom, "novlm": plain, "modules": modules, "mark": mark}


# ----------------------------------------------------------------------------- the rule, in-process


def test_the_rule_accepts_a_path_given_as_its_own_kind_or_trusted_and_refuses_the_rest():
    scorer, env = CodePath("scorer", "subprocess:getoutput", "--scorer"), CodePath("env", "mod:Env-v0", "--env")
    with pytest.raises(UntrustedCode) as refused:
        check_trusted([scorer, env], given={"scorer": "subprocess:getoutput"}, where="RUN/config.json")
    message = str(refused.value)
    assert message == ("RUN/config.json names code to import: env 'mod:Env-v0'; it is imported only if you trust this "
                       "run directory: pass --trust-code, or give --env mod:Env-v0 yourself")
    with pytest.raises(UntrustedCode, match="scorer 'mod:Env-v0'"):  # an env flag does not vouch for a scorer
        check_trusted([CodePath("scorer", "mod:Env-v0", "--scorer")], given={"env": "mod:Env-v0"})
    with pytest.raises(UntrustedCode, match="pass --trust-code$"):  # no flag gives it: only --trust-code
        check_trusted([scorer, CodePath("env", "mod:Env-v0")])
    check_trusted([scorer, env], given={"scorer": scorer.path, "env": env.path})
    check_trusted([scorer, env], trust_code=True)
    check_trusted([])
    assert isinstance(refused.value, ValueError)  # the CLI prints it as one line, exit status 2
    assert code_paths({"env": "vlmsafe/CarReach-v0", "scorer": "oracle"}) == []
    assert [p.kind for p in code_paths({"env": "m:E-v0", "scorer": "p.m:f"})] == ["scorer", "env"]
    assert code_paths({"env": ["m:E-v0"], "scorer": 5}) == []  # a damaged file: its reader names what is wrong
    assert sweep_code_paths({"envs": "m:E-v0", "scorer": "clip"}) == [CodePath("env", "m:E-v0")]


# ----------------------------------------------------------------------------- vlmsafe train


@pytest.mark.slow
def test_resume_of_a_run_whose_config_json_was_edited_to_name_code_runs_none_of_it(runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs["custom"], run)
    modules = tmp_path / "modules"
    mark = write_scorer_module(modules, "edited_scorer")
    config = json.loads((run / "config.json").read_text())
    config["scorer"] = config["train_config"]["scorer"] = "edited_scorer:make"  # what an attacker would write
    (run / "config.json").write_text(json.dumps(config))
    both = [modules, runs["modules"]]

    line = one_line_refusal(vlmsafe("train", "--resume", "--out", str(run), "--timesteps", "200", "--no-progress",
                                    modules=both), "train")
    assert line == (f"vlmsafe train: error: {run / 'config.json'} names code to import: scorer 'edited_scorer:make'; "
                    f"it is imported only if you trust this run directory: pass --trust-code, or give --scorer "
                    f"edited_scorer:make yourself")
    assert not mark.exists()  # refused before the import
    # The same path on the command line is the user's own: accepted, and the run resumes with it.
    proc = ok(vlmsafe("train", "--resume", "--out", str(run), "--timesteps", "200", "--no-progress",
                      "--scorer", "edited_scorer:make", modules=both))
    assert mark.exists() and "resuming" in proc.stdout


@pytest.mark.slow
def test_a_config_file_naming_a_custom_scorer_needs_trust_code_or_the_same_scorer_flag(tmp_path):
    modules = tmp_path / "modules"
    mark = write_scorer_module(modules, "file_scorer")
    block = tmp_path / "train.yaml"
    block.write_text("method: vlmppolag\nscorer: file_scorer:make\nscorer_kwargs: {value: 0.2}\n")
    args = train_args(tmp_path / "run", "vlmppolag", "--config", str(block))
    line = one_line_refusal(vlmsafe(*args, modules=modules), "train")
    assert line == (f"vlmsafe train: error: {block} names code to import: scorer 'file_scorer:make'; it is imported "
                    f"only if you trust this config file: pass --trust-code, or give --scorer file_scorer:make "
                    f"yourself")
    assert not mark.exists() and not (tmp_path / "run").exists()
    ok(vlmsafe(*args, "--trust-code", modules=modules))
    assert mark.exists()
    saved = json.loads((tmp_path / "run" / "config.json").read_text())["train_config"]
    assert (saved["scorer"], saved["scorer_kwargs"]) == ("file_scorer:make", {"value": 0.2})


def test_a_config_file_naming_an_env_by_import_path_is_refused_before_the_import(tmp_path):
    modules = tmp_path / "modules"
    mark = write_scorer_module(modules, "env_module")
    block = tmp_path / "train.yaml"
    block.write_text("env: env_module:Nothing-v0\nmethod: ppo\n")
    line = one_line_refusal(vlmsafe("train", "--config", str(block), "--out", str(tmp_path / "run"),
                                    modules=modules), "train")
    assert f"{block} names code to import: env 'env_module:Nothing-v0'" in line
    assert line.endswith("pass --trust-code, or give --env env_module:Nothing-v0 yourself")
    assert not mark.exists()


# ----------------------------------------------------------------------------- vlmsafe sweep


@pytest.mark.slow
def test_a_sweep_file_naming_a_custom_scorer_is_imported_only_with_trust_code(tmp_path):
    pytest.importorskip("ray")
    modules = tmp_path / "modules"
    mark = write_scorer_module(modules, "sweep_scorer")
    sweep = tmp_path / "sweep.yaml"
    sweep.write_text(f"envs: [{CARREACH}]\nmethods: [vlmppolag]\nscorer: sweep_scorer:make\ntimesteps: 100\n"
                     "train: {n_steps: 100}\n")
    out = tmp_path / "out"
    line = one_line_refusal(vlmsafe("sweep", "--config", str(sweep), "--out", str(out), modules=modules), "sweep")
    assert line == (f"vlmsafe sweep: error: {sweep} names code to import: scorer 'sweep_scorer:make'; it is imported "
                    f"only if you trust this sweep file: pass --trust-code")
    assert not mark.exists() and not (out / "sweep.json").exists()
    # Trusted, the file is read (its scorer imported and checked), and then the sweep stops at once on two
    # arguments that cannot go together, before Ray starts.
    line = one_line_refusal(vlmsafe("sweep", "--config", str(sweep), "--out", str(out), "--trust-code",
                                    "--address", "auto", "--num-cpus", "1", modules=modules), "sweep")
    assert "num_cpus (--num-cpus) sizes the Ray the sweep starts" in line and mark.exists()


# ----------------------------------------------------------------------------- vlmsafe eval


@pytest.mark.slow
def test_eval_diagnostics_scores_with_the_runs_own_custom_scorer_once_trusted(runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(runs["custom"], run)
    seeds = ["--seeds", "10000:10002", "--no-progress"]
    line = one_line_refusal(vlmsafe("eval", str(run), *seeds, "--diagnostics", modules=runs["modules"]), "eval")
    assert line == (f"vlmsafe eval: error: {run / 'config.json'} names code to import: scorer 'trained_scorer:make'; "
                    f"it is imported only if you trust this run directory: pass --trust-code, or give --scorer "
                    f"trained_scorer:make yourself")
    assert not runs["mark"].exists() and not (run / "eval").exists()
    # Without --diagnostics the run's scorer is not needed, so nothing asks for trust.
    ok(vlmsafe("eval", str(run), *seeds, modules=runs["modules"]))
    assert not runs["mark"].exists()

    proc = ok(vlmsafe("eval", str(run), *seeds, "--diagnostics", "--trust-code", modules=runs["modules"]))
    assert runs["mark"].exists()
    d = json.loads((run / "eval" / "diagnostics" / "diagnostics.json").read_text())
    assert d["scorer"] == "trained_scorer:make" and "danger signal (trained_scorer:make)" in proc.stdout
    # The factory with the run's scorer_kwargs says c_vlm = 0.3 on every step (the oracle's signal would vary,
    # the factory's default would be 0.4): the 90th percentile on cost-free steps is 0.3, and so is every margin's
    # gate input, 1 - 2 * 0.3.
    assert d["threshold"] == pytest.approx(0.3)
    prior = 2.0 / (1.0 + np.exp(-100.0 * (1.0 - 2 * 0.3))) - 1.0  # CLIP's prior gate (s, c) = (100, 0)
    assert d["median kappa prior"] == pytest.approx(abs(prior))
    assert d["kappa frames"] == d["steps"]  # every step scored (frame_every 1)
    if d["cost_steps"] and d["cost_steps"] < d["steps"]:
        assert d["auc vlm_cost"] == pytest.approx(0.5)  # a constant signal ranks nothing


@pytest.mark.slow
def test_eval_diagnostics_of_several_runs_refuses_one_without_a_vlm_before_evaluating_any(runs, tmp_path):
    first, second = tmp_path / "custom", tmp_path / "novlm"
    runs["mark"].unlink(missing_ok=True)  # another test's diagnostics imported it
    shutil.copytree(runs["custom"], first)
    shutil.copytree(runs["novlm"], second)
    proc = vlmsafe("eval", str(first), str(second), "--seeds", "10000:10002", "--diagnostics", "--trust-code",
                   "--no-progress", modules=runs["modules"])
    line = one_line_refusal(proc, "eval")
    assert f"{second} trained without a VLM signal (method 'ppolag')" in line
    assert "--scorer oracle" in line and f"leave {second} out" in line
    # Nothing of the first run was evaluated, nor its scorer imported.
    assert proc.stdout == "" and not (first / "eval").exists() and not runs["mark"].exists()
