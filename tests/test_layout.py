"""The package's layout: each room imports only rooms below it, and no module imports itself back.

A room is a top-level module or subpackage of ``vlmsafe_wrappers``. Imports are read from the source
(every ``import`` statement, also those inside functions), so a lazy import that runs upward fails
here as surely as one at the top of a file.
"""

from __future__ import annotations

import ast
import json
import shutil
import subprocess
import sys
import warnings
import zipfile
from pathlib import Path

import pytest

import vlmsafe_wrappers

PACKAGE = Path(vlmsafe_wrappers.__file__).parent
DATA = Path(__file__).parent / "data" / "runs_before_layout"

#: Rooms from the bottom up; a room may import its own modules and any room of a lower rank.
LAYERS: list[set[str]] = [
    {"_compat", "_llvm_guard", "_optional", "_version", "validation", "fileio", "worker_faults"},  # plumbing, no toolkit concepts
    {"lagrange"},    # the multiplier rules, pure Python
    {"scoring"},     # frames -> VLM reward, cost, margin; the confidence gate
    {"wrappers"},    # the Gymnasium wrappers, with the held-out seed pools
    {"envs"},        # the vlmsafe/* environments and their privileged oracles
    {"stack"},       # make_env / wrap: envs and wrappers composed
    {"algos"},       # the SB3 algorithm subclasses
    {"sb3"},         # the callback and vec-env glue for users' own SB3 scripts
    {"evaluation"},  # held-out episodes, statistics, diagnostics, figures
    {"runner"},      # the toolkit's experiment runner: configs, training, run dirs, report, sweeps
    {"cli"},         # the vlmsafe command
    {"__main__"},    # `python -m vlmsafe_wrappers`: the vlmsafe command
]
RANK = {room: i for i, rooms in enumerate(LAYERS) for room in rooms}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The toolkit modules ``name`` imports anywhere in its source (relative imports resolved)."""
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".") if is_package else name.split(".")[:-1]
                base = ".".join(anchor[: len(anchor) - node.level + 1] + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{a.name}" for a in node.names)  # "from pkg import module"
    return {m for m in found if m in MODULES and m != name}


def _room(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None  # None: the package facade itself


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def test_every_room_has_a_layer():
    rooms = {_room(m) for m in MODULES} - {None}
    assert rooms == set(RANK), f"rooms without a layer: {sorted(rooms - set(RANK))}; layers without a room: " \
                               f"{sorted(set(RANK) - rooms)}"


def test_no_room_imports_a_room_above_it():
    upward = []
    for importer, imported in GRAPH.items():
        src = _room(importer)
        if src is None:
            continue  # vlmsafe_wrappers/__init__.py: the public facade re-exports from every room
        for target in imported:
            dst = _room(target)
            if dst is None:
                upward.append(f"{importer} imports the facade vlmsafe_wrappers (import the module itself)")
            elif dst != src and RANK[dst] >= RANK[src] and not (RANK[dst] == RANK[src] == 0):
                upward.append(f"{importer} ({src}, layer {RANK[src]}) imports {target} ({dst}, layer {RANK[dst]})")
    assert not upward, "imports that run upward:\n" + "\n".join(sorted(upward))


def test_no_import_cycles_between_modules():
    # Package __init__ files re-export their own modules, so "pkg -> pkg.mod -> pkg" is how Python
    # packages work; a cycle through two plain modules is a real one.
    graph = {m: {t for t in ts if not t.startswith(m + ".")} for m, ts in GRAPH.items()}
    cycles, state = [], {}

    def visit(node: str, stack: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                cycle = stack[stack.index(nxt):] + [nxt]
                if not any(c.endswith(".__init__") for c in cycle) and not _through_own_package(cycle):
                    cycles.append(" -> ".join(cycle))
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = "done"

    for module in sorted(graph):
        if module not in state:
            visit(module, [module])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def _through_own_package(cycle: list[str]) -> bool:
    return any(b.startswith(a + ".") or a.startswith(b + ".") for a, b in zip(cycle, cycle[1:]))


def test_the_layer_check_sees_an_upward_lazy_import(tmp_path):
    # The check reads function-level imports too: a scorer importing the runner lazily is caught.
    fake = tmp_path / "vlmsafe_wrappers" / "scoring" / "bad.py"
    fake.parent.mkdir(parents=True)
    fake.write_text("def f():\n    from vlmsafe_wrappers.runner.training import train\n")
    assert "vlmsafe_wrappers.runner.training" in _imports("vlmsafe_wrappers.scoring.bad", fake)
    assert RANK["runner"] > RANK["scoring"]


def test_the_light_import_stays_light():
    code = ("import sys, vlmsafe_wrappers as vw; heavy = [m for m in ('torch', 'open_clip', 'stable_baselines3', "
            "'transformers', 'ray') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# --------------------------------------------------------------------------- files from before the move


def test_every_old_module_path_imports_as_the_module_it_became():
    import importlib

    from vlmsafe_wrappers._compat import MOVED_MODULES

    for old, new in MOVED_MODULES.items():
        assert old not in MODULES, f"{old} exists again: drop it from MOVED_MODULES"
        sys.modules.pop(old, None)
        with pytest.warns(DeprecationWarning, match=f"{old} moved to {new}"):
            module = importlib.import_module(old)
        assert module is importlib.import_module(new)


def _pickled_modules(model_zip: Path) -> set[str]:
    import base64
    import re

    data = json.loads(zipfile.ZipFile(model_zip).read("data"))
    found = set()
    for value in data.values():
        if isinstance(value, dict) and ":serialized:" in value:
            raw = base64.b64decode(value[":serialized:"])
            found.update(m.decode() for m in re.findall(rb"vlmsafe_wrappers[\w.]*", raw))
    return found


@pytest.mark.slow
@pytest.mark.parametrize("run", ["ppolag_run", "cpo_run"])
def test_a_run_saved_before_the_move_loads_and_resumes(tmp_path, run):
    """The fixture runs were written by commit 0562662 (tests/data/runs_before_layout/README.md)."""
    from tests.helpers_train import progress_rows

    from vlmsafe_wrappers.runner.training import load_policy

    out = tmp_path / run
    shutil.copytree(DATA / run, out)
    old_paths = _pickled_modules(out / "model.zip")
    assert old_paths & {"vlmsafe_wrappers.sb3.policies", "vlmsafe_wrappers.sb3.cost_buffer", "vlmsafe_wrappers.sb3.cpo"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        model = load_policy(out)
    assert type(model).__name__ == {"ppolag_run": "PPOLag", "cpo_run": "CPO"}[run]
    assert type(model).__module__.startswith("vlmsafe_wrappers.algos.")
    assert type(model.rollout_buffer).__module__ == "vlmsafe_wrappers.algos.cost_buffer"
    if run == "ppolag_run":
        assert type(model.policy).__module__ == "vlmsafe_wrappers.algos.policies"
    # and the run goes on from its step-128 checkpoint with the saved options (256 steps in all)
    saved = json.loads((out / "config.json").read_text())["train_config"]
    args = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--out", str(out), "--resume",
            "--timesteps", "256", "--no-progress"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300,
                          env={**__import__("os").environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    steps = [int(float(r["time/total_timesteps"])) for r in progress_rows(out)]
    assert steps == [64, 128, 192, 256]
    resumed = json.loads((out / "config.json").read_text())["train_config"]
    # 0.2's paper preset steps lambda with Adam: the 0.1 run keeps its sgd, now written out.
    pinned = {"lambda_optimizer": "sgd"} if saved["preset"] == "paper" and run == "ppolag_run" else {}
    # Algorithm arguments added since are written out at their defaults (PPOLag's kl_stop: SB3's stop; a
    # constant actor rate; the cost critic's n_epochs passes: as it ran).
    added = {k: v for k, v in resumed["algo_kwargs"].items() if k not in saved["algo_kwargs"]}
    assert added == ({"kl_stop": "sb3", "actor_lr_decay": "constant", "cost_critic_passes": "all"}
                     if run == "ppolag_run" else {})
    # The paper preset now runs on OmniSafe's internals; what this run trained is paper-sb3's, and it says so.
    preset = "paper-sb3" if saved["preset"] == "paper" else saved["preset"]
    assert {k: resumed[k] for k in saved} == {**saved, "timesteps": 256, "preset": preset,  # fields 0.2 added may be new
                                              "hyper": {**saved["hyper"], **pinned},
                                              "algo_kwargs": {**saved["algo_kwargs"], **added}}
    assert (out / "checkpoints" / "step-000000000256" / "manifest.json").is_file()


@pytest.mark.slow
@pytest.mark.parametrize("run, method", [("cppopid_run", "cppopid"), ("vlg_run", "vlg-scaled")])
def test_a_run_of_a_method_whose_meaning_changed_resumes_as_0_1_ran_it(tmp_path, run, method):
    """cppopid's sum_norm and vlg's gain changed in 0.2; a run saved by 0.1 resumes with 0.1's numbers."""
    from tests.helpers_train import progress_rows

    from vlmsafe_wrappers.runner.rundir import RunDir

    out = tmp_path / run
    shutil.copytree(DATA / run, out)
    config = RunDir(out).read_config()
    assert config["train_config"]["method"] == method and "before 0.2" in config["upgraded"]
    args = [sys.executable, "-m", "vlmsafe_wrappers.cli.main", "train", "--out", str(out), "--resume",
            "--timesteps", "256", "--no-progress"]
    proc = subprocess.run(args, capture_output=True, text=True, timeout=300,
                          env={**__import__("os").environ, "MUJOCO_GL": "egl", "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    expected = json.loads((DATA / "resumed_by_0.1.json").read_text())[run]
    rows = progress_rows(out)
    assert [int(float(r["time/total_timesteps"])) for r in rows] == expected["time/total_timesteps"]
    assert [float(r["safety/lambda"]) for r in rows] == pytest.approx(expected["safety/lambda"], rel=1e-9, abs=1e-12)
    assert len(set(expected["safety/lambda"])) > 2  # the multiplier moved, so the comparison can fail


def test_methods_saved_by_0_2_are_not_upgraded():
    from vlmsafe_wrappers.runner.methods import METHODS, upgrade_run_config

    for name, method in METHODS.items():
        config = {"method_config": method.to_dict(), "train_config": {"method": name, "hyper": {}}}
        assert upgrade_run_config(config) is config, name


def test_docs_and_code_point_only_at_files_that_exist():
    # design.md is the team's notes, not part of the repository: say the formula or link a page.
    root = PACKAGE.parent
    texts = {p: p.read_text(encoding="utf-8") for p in [root / "README.md", *sorted((root / "docs").glob("*.md")),
                                                          *sorted(PACKAGE.rglob("*.py"))]}
    assert not [str(p.relative_to(root)) for p, t in texts.items() if "design.md" in t]
    import re

    broken = []
    for path, text in texts.items():
        if path.suffix != ".md":
            continue
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
            if "://" not in target and not (path.parent / target).exists():
                broken.append(f"{path.relative_to(root)} -> {target}")
    assert not broken, broken
