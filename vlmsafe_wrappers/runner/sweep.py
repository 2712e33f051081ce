"""The paper's study at its scale: a grid of envs x methods x hyperparameters x seeds on Ray Tune.

A sweep file (YAML; every key optional but ``envs`` and ``methods``)::

    envs: [vlmsafe/CarReach-v0, vlmsafe/RaceTrack-L2-v0]   # one or more env ids
    methods: [ppolag, vlmppolag+conf]                       # names from vlmsafe_wrappers.runner.methods
    seeds: [0, 1, 2]
    timesteps: 1000000
    scorer: oracle            # clip | oracle | none | "package.module:factory" (for the methods that use a VLM)
    train: {n_envs: 4, steps_per_epoch: 2000, cost_limit: 25, preset: paper}   # a train block (vlmsafe_wrappers.runner.config)
    grid: {eta2: [0.0, 0.01, 0.05], tau: [0.3, 0.5]}        # crossed with the rest
    eval: {seeds: "10000:10020"}                            # held-out evaluation in each trial
    resources: {cpu: 1, gpu: 0}                             # per trial
    max_failures: 2           # retries of a failed trial (each resumes from its last checkpoint)
    report: {baseline: ppolag}                              # `vlmsafe report` options for the final report

Each trial is one combination and writes the ordinary run directory ``OUT/<env>__<method>[__k=v]__seed<s>``
(``vlmsafe eval`` and ``vlmsafe report`` read it), with its held-out records in ``eval/`` and a
``sweep-trial.json`` marker once it has finished. Ray Tune schedules the trials: the sweep starts a
Ray of its own on this machine (``ray.init(address="local", num_cpus=...)``, never attaching to
another one running there) unless ``address`` names a cluster. The whole file is checked, and
every trial resolved, before Ray starts (``SweepConfigError``); a cluster that cannot be reached,
or has no node that can run a trial, fails before Tune starts (``RayClusterError``). A
failed trial is retried up to ``max_failures`` times and resumes from its run directory's last
checkpoint; ``resume=True`` continues an interrupted sweep, skipping the finished trials.
``scorer`` (and ``train.scorer_kwargs``, the arguments of a custom scorer factory) apply to the
methods that use a VLM; the others run with ``scorer: none``.
A grid key that is a hyperparameter of only some methods varies only those; the VLM terms
(``eta2``, ``tau``, ``lambda_r``, ``lambda_c``, ``kappa_star``) never vary a method without a VLM.

Example:
    >>> from vlmsafe_wrappers.runner.sweep import SweepConfig
    >>> sweep = SweepConfig.from_dict({"envs": ["vlmsafe/CarReach-v0"], "methods": ["ppolag", "vlmppolag"],
    ...                                "seeds": [0, 1], "scorer": "oracle", "grid": {"eta2": [0.0, 0.01]}})
    >>> [t.name for t in sweep.trials()][:3]  # doctest: +SKIP
    ['vlmsafe-CarReach-v0__ppolag__seed0', 'vlmsafe-CarReach-v0__ppolag__seed1', 'vlmsafe-CarReach-v0__vlmppolag__eta2=0__seed0']
"""

from __future__ import annotations


import csv
import importlib
import io
import itertools
import json
import logging
import math
import os
import shutil
import socket
import tempfile
import threading
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from vlmsafe_wrappers.runner.lock import holding_dir_lock
from vlmsafe_wrappers.runner.scorers import is_custom_scorer

SWEEP_KEYS = ("envs", "methods", "seeds", "timesteps", "scorer", "train", "grid", "eval", "resources",
              "max_failures", "report")
FINISHED_FILE = "sweep-trial.json"
SWEEP_FILE = "sweep.json"
VLM_ONLY_HYPER = frozenset({"eta2", "tau", "lambda_r", "lambda_c", "kappa_star"})
INSTALL_HINT = "pip install 'vlmsafe-wrappers[sweep]'  (or: pip install 'ray[tune]>=2.9,<3')"
#: seconds ``run_sweep`` waits for a TCP connection to ``address`` before calling the cluster unreachable
CONNECT_TIMEOUT_S = 10.0


class SweepConfigError(ValueError):
    """A sweep file (or a ``run_sweep`` argument) that cannot run; the message names the key and the trial.

    Raised before Ray starts: every trial is resolved and checked when the file is read.

    Example:
        >>> SweepConfig.from_dict({"envs": ["CartPole-v1"], "methods": ["ppolag"], "grid": {"eta1": 0.1}})
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.SweepConfigError: sweep config: grid.eta1 must be a list of values to sweep, got 0.1; write grid: {eta1: [0.1]}, or set one value in the train block (train: {eta1: 0.1})
    """


class RayClusterError(RuntimeError):
    """Ray cannot run the sweep: the cluster at ``address`` is unreachable, or no node can run a trial.

    Example:
        >>> run_sweep({"envs": ["CartPole-v1"], "methods": ["ppo"]}, "sweeps/x", address="10.0.0.9:6379")  # doctest: +SKIP
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.RayClusterError: cannot reach the Ray cluster at 10.0.0.9:6379 ...
    """


def require_ray():
    """Import Ray Tune, or fail saying how to install it.

    Example:
        >>> tune = require_ray()  # doctest: +SKIP
    """
    try:
        import ray
        from ray import tune
    except ImportError as exc:
        raise ImportError(f"vlmsafe sweep runs its trials on Ray Tune, which is not installed: {INSTALL_HINT}") from exc
    return ray, tune


def parse_seeds(value: Any, what: str) -> list[int]:
    """Seeds given as a list, one integer, or ``"START:STOP"``.

    Example:
        >>> parse_seeds("10000:10003", "eval.seeds"), parse_seeds([0, 2], "seeds")
        ([10000, 10001, 10002], [0, 2])
    """
    if isinstance(value, str):
        start, sep, stop = value.partition(":")
        try:
            seeds = list(range(int(start), int(stop))) if sep else [int(value)]
        except ValueError:
            raise ValueError(f"{what}: expected START:STOP or a list of integers, got {value!r}") from None
    elif isinstance(value, int) and not isinstance(value, bool):
        seeds = [value]
    elif isinstance(value, (list, tuple)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value):
        seeds = list(value)
    else:
        raise ValueError(f"{what}: expected START:STOP or a list of integers, got {value!r}")
    if not seeds:
        raise ValueError(f"{what} is empty")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"{what} repeats seeds: {seeds}")
    return seeds


def _slug(value: Any) -> str:
    text = f"{value:g}" if isinstance(value, float) else str(value)
    return "".join(c if c.isalnum() or c in "-_.+=" else "-" for c in text)


def check_env_id(env_id: str) -> str:
    """Raise ``SweepConfigError`` unless ``env_id`` is a registered Gymnasium id; return it.

    It imports what registers ids the way training does (the ``vlmsafe/*`` ids, highway-env's, and the
    module of a ``module:EnvId`` id) and builds nothing.

    Example:
        >>> check_env_id("CartPole-v1")
        'CartPole-v1'
        >>> check_env_id("CartPol-v1")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.SweepConfigError: sweep config: envs: 'CartPol-v1' is not a registered Gymnasium environment (Environment `CartPol` doesn't exist. Did you mean: `CartPole`?); check the spelling, install the package that registers it, or give it as 'module:EnvId' so the module is imported first
    """
    import gymnasium as gym

    module, _, name = env_id.rpartition(":")
    if module:
        try:
            importlib.import_module(module)
        except ImportError as exc:
            raise SweepConfigError(f"sweep config: envs: {env_id!r}: cannot import module {module!r} ({exc}); is it "
                                   f"installed, or on PYTHONPATH?") from None
    if name.startswith("vlmsafe/"):
        import vlmsafe_wrappers.envs  # noqa: F401  (registers the vlmsafe/* ids)
    try:
        gym.spec(name)
        return env_id
    except gym.error.Error:
        pass
    try:
        import highway_env  # noqa: F401  (registers highway-env's ids, as make_env does on a miss)
    except ImportError:
        pass  # not installed: the id is reported as unknown just below
    try:
        gym.spec(name)
    except gym.error.Error as exc:
        raise SweepConfigError(f"sweep config: envs: {env_id!r} is not a registered Gymnasium environment ({exc}); "
                               f"check the spelling, install the package that registers it, or give it as "
                               f"'module:EnvId' so the module is imported first") from None
    return env_id


def check_scorer_factory(spec: str, kwargs: Mapping[str, Any]) -> None:
    """Raise ``SweepConfigError`` unless ``package.module:factory`` imports and accepts ``kwargs``.

    The factory is not called: it may load a large model, which each trial does for itself. Its
    signature is checked against ``train.scorer_kwargs``.

    Example:
        >>> check_scorer_factory("vlmsafe_wrappers.runner.scorers:_example_scorer", {})
        >>> check_scorer_factory("vlmsafe_wrappers.runner.scorers:nope", {})
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.SweepConfigError: sweep config: scorer 'vlmsafe_wrappers.runner.scorers:nope': module 'vlmsafe_wrappers.runner.scorers' has no attribute 'nope'
    """
    from vlmsafe_wrappers.runner import scorers

    try:
        scorers.check_scorer_factory(spec, kwargs)
    except ImportError as exc:
        raise SweepConfigError(f"sweep config: {exc}; install it or put it on PYTHONPATH (Ray's workers import it "
                               f"too)") from None
    except scorers.ScorerArgumentsMismatch as exc:
        raise SweepConfigError(f"sweep config: scorer {spec!r}: train.{exc}") from None
    except (ValueError, TypeError, AttributeError) as exc:
        raise SweepConfigError(f"sweep config: {exc}") from None


def _check_baseline(baseline: str, trials: Sequence[Trial]) -> None:
    # The report names variants as runner.report does (method, scorer, hyperparameters); the baseline
    # must pick one of them, or else the report would fail only after every trial had run.
    from vlmsafe_wrappers.runner.report import _resolve_baseline, _variant

    variants = {}
    for t in trials:
        cfg = t.train_config
        hyper = {k: v for k, v in (cfg.get("hyper") or {}).items() if k != "cost_limit"}
        scorer = cfg.get("scorer") or "none"
        variants[_variant(t.method, scorer, hyper, cfg.get("calibrate"), str(cfg.get("algo") or "ppo"),
                          cfg.get("preset"))] = None
    if _resolve_baseline(baseline, variants) is None:
        several = [v for v in variants if v.split(" ")[0] == baseline]
        why = (f"method {baseline!r} has {len(several)} variants in this sweep; name one of them" if several
               else "it is none of the sweep's methods or variants")
        raise SweepConfigError(f"sweep config: report.baseline {baseline!r}: {why}: {sorted(variants)}")


@dataclass(frozen=True)
class Trial:
    """One combination of a sweep: its run directory name and its resolved training configuration."""

    name: str
    env: str
    method: str
    seed: int
    grid: dict[str, Any]
    train_config: dict[str, Any]
    eval_seeds: list[int]
    episodes_per_seed: int

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "env": self.env, "method": self.method, "seed": self.seed, "grid": self.grid,
                "train_config": self.train_config, "eval_seeds": self.eval_seeds,
                "episodes_per_seed": self.episodes_per_seed}


@dataclass
class SweepConfig:
    """A sweep file, checked; ``trials()`` lists its combinations.

    Example:
        >>> SweepConfig.from_dict({"envs": ["vlmsafe/CarReach-v0"]})
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.SweepConfigError: sweep config: 'methods' is required (a list of method names, e.g. [ppolag, vlmppolag+conf])
    """

    envs: list[str]
    methods: list[str]
    seeds: list[int] = field(default_factory=lambda: [0])
    timesteps: int | None = None
    scorer: str | None = None
    train: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, list[Any]] = field(default_factory=dict)
    eval: dict[str, Any] = field(default_factory=dict)
    resources: dict[str, float] = field(default_factory=lambda: {"cpu": 1, "gpu": 0})
    max_failures: int = 2
    report: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SweepConfig":
        """Check a sweep file's mapping completely: every key, every trial's TrainConfig, the env ids, the
        scorer's import path and the report's baseline; raise ``SweepConfigError`` naming what is wrong.

        Nothing here starts Ray or builds an environment, so a bad file fails in about a second.
        """
        if not isinstance(data, Mapping):
            raise SweepConfigError(f"sweep config: the top level must be a mapping, got {type(data).__name__}")
        unknown = sorted(set(data) - set(SWEEP_KEYS))
        if unknown:
            raise SweepConfigError(f"sweep config: unknown key {unknown[0]!r}; a sweep file takes {list(SWEEP_KEYS)}")
        for key, example in (("envs", "[vlmsafe/CarReach-v0]"), ("methods", "[ppolag, vlmppolag+conf]")):
            if key not in data:
                what = "env ids" if key == "envs" else "method names"
                raise SweepConfigError(f"sweep config: {key!r} is required (a list of {what}, e.g. {example})")
        envs = [data["envs"]] if isinstance(data["envs"], str) else data["envs"]
        methods = [data["methods"]] if isinstance(data["methods"], str) else data["methods"]
        for key, values in (("envs", envs), ("methods", methods)):
            if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
                raise SweepConfigError(f"sweep config: {key} must be a non-empty list of names, got {data[key]!r}")
            if len(set(values)) != len(values):
                raise SweepConfigError(f"sweep config: {key} repeats a name: {values}")
        from vlmsafe_wrappers.runner.methods import get_method

        for m in methods:
            try:
                get_method(m)
            except ValueError as exc:
                raise SweepConfigError(f"sweep config: methods: {exc}") from None
        grid = data.get("grid") or {}
        if not isinstance(grid, Mapping):
            raise SweepConfigError(f"sweep config: grid must map names to lists of values, got {grid!r}")
        for k, v in grid.items():
            if not isinstance(k, str):
                raise SweepConfigError(f"sweep config: grid keys must be names, got {k!r}")
            if not isinstance(v, list):
                # A scalar would sweep one value; that is a train-block setting, and most likely a missing [ ].
                raise SweepConfigError(f"sweep config: grid.{k} must be a list of values to sweep, got {v!r}; write "
                                       f"grid: {{{k}: [{v}]}}, or set one value in the train block (train: {{{k}: {v}}})")
            if not v:
                raise SweepConfigError(f"sweep config: grid.{k} is an empty list")
            if any(a == b for i, a in enumerate(v) for b in v[i + 1:]):
                raise SweepConfigError(f"sweep config: grid.{k} repeats a value: {v}")
            reserved = {"env", "method", "seed", "timesteps", "scorer"}
            if k in reserved:
                raise SweepConfigError(f"sweep config: grid.{k}: sweep {k!r} with the top-level key instead")
        ev = dict(data.get("eval") or {})
        bad = sorted(set(ev) - {"seeds", "episodes_per_seed"})
        if bad:
            raise SweepConfigError(f"sweep config: eval: unknown key {bad[0]!r}; eval takes seeds, episodes_per_seed")
        given_res = data.get("resources") or {}
        if not isinstance(given_res, Mapping):
            raise SweepConfigError(f"sweep config: resources must be a mapping such as {{cpu: 1, gpu: 0}}, got {given_res!r}")
        bad = sorted(set(given_res) - {"cpu", "gpu"})
        if bad:
            raise SweepConfigError(f"sweep config: resources: unknown key {bad[0]!r}; resources takes cpu, gpu")
        res = {"cpu": 1, "gpu": 0, **given_res}  # the documented per-trial defaults
        for k, v in res.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise SweepConfigError(f"sweep config: resources.{k} must be a number >= 0, got {v!r}")
            if v > 1 and v != int(v):
                raise SweepConfigError(f"sweep config: resources.{k} = {v}: Ray takes a fraction of one {k.upper()} "
                                       f"(at most 1) or a whole number of them")
        if res["cpu"] == 0:
            # Ray would start every trial at once with no CPU to run on: each trial needs a share of one.
            raise SweepConfigError("sweep config: resources.cpu must be > 0 (each trial trains on a CPU; a fraction such "
                                   "as 0.5 runs two trials per CPU), got 0")
        rep = dict(data.get("report") or {})
        bad = sorted(set(rep) - {"baseline", "resamples", "last_epochs"})
        if bad:
            raise SweepConfigError(f"sweep config: report: unknown key {bad[0]!r}; report takes baseline, resamples, last_epochs")
        for key in ("resamples", "last_epochs"):
            v = rep.get(key, 1)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise SweepConfigError(f"sweep config: report.{key} must be a positive integer, got {v!r}")
        if "baseline" in rep and not isinstance(rep["baseline"], str):
            raise SweepConfigError(f"sweep config: report.baseline must be a method name (or a variant of the report), "
                                   f"got {rep['baseline']!r}")
        train = data.get("train") or {}
        if not isinstance(train, Mapping):
            raise SweepConfigError(f"sweep config: train must be a mapping (a train block), got {train!r}")
        for key in ("env", "method", "seed"):
            if key in train:
                raise SweepConfigError(f"sweep config: train.{key}: give {key}s with the top-level key {key}s")
        # The sweep sets these in every trial; a train-block value would be overridden without a word.
        if "scorer" in train:
            raise SweepConfigError("sweep config: train.scorer: give the scorer with the top-level key scorer")
        if "eval_seeds" in train:
            raise SweepConfigError("sweep config: train.eval_seeds: give held-out seeds with eval: {seeds: ...}")
        if "timesteps" in train and data.get("timesteps") is not None:
            raise SweepConfigError("sweep config: timesteps is given both at the top level and in train; give it once")
        both = sorted(set(grid) & set(train))
        if both:
            raise SweepConfigError(f"sweep config: {both[0]!r} is both in grid and in train; the grid's values would "
                                   f"replace the train block's, so give it once")
        max_failures = data.get("max_failures", 2)
        if isinstance(max_failures, bool) or not isinstance(max_failures, int) or max_failures < 0:
            raise SweepConfigError(f"sweep config: max_failures must be an integer >= 0, got {max_failures!r}")
        timesteps = data.get("timesteps")
        if timesteps is not None and (isinstance(timesteps, bool) or not isinstance(timesteps, int) or timesteps <= 0):
            raise SweepConfigError(f"sweep config: timesteps must be a positive integer, got {timesteps!r}")
        try:
            seeds = parse_seeds(data.get("seeds", [0]), "seeds")
        except ValueError as exc:
            raise SweepConfigError(f"sweep config: {exc}") from None
        sweep = cls(envs=list(envs), methods=list(methods), seeds=seeds,
                    timesteps=timesteps, scorer=data.get("scorer"), train=dict(train), grid=dict(grid), eval=ev,
                    resources=res, max_failures=max_failures, report=rep)
        sweep._check_grid_and_scorer_apply()
        trials = sweep.trials()  # every combination resolves, or the error names the key and the trial
        for env in sweep.envs:
            check_env_id(env)
        if is_custom_scorer(sweep.scorer):
            check_scorer_factory(sweep.scorer, sweep.train.get("scorer_kwargs") or {})
        if "baseline" in sweep.report:
            _check_baseline(sweep.report["baseline"], trials)
        return sweep

    def _check_grid_and_scorer_apply(self) -> None:
        from vlmsafe_wrappers.runner.methods import get_method

        for key in self.grid:
            if not any(key in self._grid_for(m) for m in self.methods):
                raise SweepConfigError(
                    f"sweep config: grid.{key} varies none of the methods {self.methods}: {key} is a VLM term, and "
                    f"none of them uses a VLM; drop it, or add a method that uses one (e.g. vlmppolag)")
        if not any(get_method(m).uses_vlm for m in self.methods):
            for key, value in (("scorer", self.scorer), ("train.scorer_kwargs", self.train.get("scorer_kwargs"))):
                if value and value != "none":
                    raise SweepConfigError(f"sweep config: {key} is for the methods that use a VLM, and none of "
                                           f"{self.methods} does; drop it")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SweepConfig":
        from vlmsafe_wrappers.runner.config import load_yaml

        try:
            return cls.from_dict(load_yaml(path))
        except ValueError as exc:  # SweepConfigError, and load_yaml's invalid YAML and duplicate keys
            message = str(exc)
            raise SweepConfigError(message if message.startswith(str(path)) else f"{path}: {message}") from None

    def to_dict(self) -> dict[str, Any]:
        return {"envs": self.envs, "methods": self.methods, "seeds": self.seeds, "timesteps": self.timesteps,
                "scorer": self.scorer, "train": self.train, "grid": self.grid, "eval": self.eval,
                "resources": self.resources, "max_failures": self.max_failures, "report": self.report}

    def _grid_for(self, method_name: str) -> list[str]:
        from vlmsafe_wrappers.runner.methods import get_method

        method = get_method(method_name)
        all_hyper = {k for m in self.methods for k in get_method(m).hyper}
        keys = []
        for key in self.grid:
            if key in method.hyper:
                if method.uses_vlm or key not in VLM_ONLY_HYPER:
                    keys.append(key)
            elif key not in all_hyper:
                keys.append(key)  # a train-block key: it varies every method
        return keys

    def trials(self) -> list[Trial]:
        """Every combination: envs x methods x (the grid keys that apply to the method) x seeds.

        Ordered env by env, and within an env seed by seed: every method and grid point gets seed 0
        before any gets seed 1. Ray starts trials in this order, so a sweep stopped part way (a
        session's end, a budget) leaves each method with the same number of seeds, not all seeds of
        the first methods and none of the last.
        """
        from vlmsafe_wrappers.runner.config import resolve_train_config
        from vlmsafe_wrappers.runner.methods import get_method

        try:
            eval_seeds = parse_seeds(self.eval.get("seeds", "10000:10020"), "eval.seeds")
        except ValueError as exc:
            raise SweepConfigError(f"sweep config: {exc}") from None
        episodes = self.eval.get("episodes_per_seed", 1)
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise SweepConfigError(f"sweep config: eval.episodes_per_seed must be a positive integer, got {episodes!r}")
        out: list[Trial] = []
        checked_pools: set[tuple[int, ...]] = set()
        for env, method in itertools.product(self.envs, self.methods):
            keys = self._grid_for(method)
            for values in itertools.product(*(self.grid[k] for k in keys)):
                combo = dict(zip(keys, values))
                for seed in self.seeds:
                    name = "__".join([_slug(env), _slug(method), *(f"{_slug(k)}={_slug(v)}" for k, v in combo.items()),
                                      f"seed{seed}"])
                    uses_vlm = get_method(method).uses_vlm
                    overrides: dict[str, Any] = {"env": env, "method": method, "seed": seed, "eval_seeds": eval_seeds,
                                                 "scorer": (self.scorer or "clip") if uses_vlm else "none", **combo}
                    if self.timesteps is not None:
                        overrides["timesteps"] = self.timesteps
                    train = dict(self.train)
                    if not uses_vlm:
                        train.pop("scorer_kwargs", None)  # like the scorer, its arguments are the VLM methods'
                    try:
                        cfg = resolve_train_config(train, overrides, where="sweep train block")
                    except ValueError as exc:
                        raise SweepConfigError(f"sweep config, trial {name}: {exc}") from None
                    if tuple(cfg.train_seeds) not in checked_pools:  # most trials share one pool: check it once
                        try:
                            cfg.seed_pools().check()
                        except ValueError as exc:
                            raise SweepConfigError(
                                f"sweep config, trial {name}: eval.seeds must be held out from the training reset "
                                f"seeds (train.train_seeds, by default 0..999): {exc}") from None
                        checked_pools.add(tuple(cfg.train_seeds))
                    out.append(Trial(name, env, method, seed, combo, cfg.to_dict(), eval_seeds, episodes))
        out.sort(key=lambda t: (self.envs.index(t.env), self.seeds.index(t.seed)))  # stable: methods keep their order
        names = [t.name for t in out]
        if len(set(names)) != len(names):
            raise SweepConfigError("sweep config: two trials got the same directory name; make the env ids or grid values distinct")
        return out


# --------------------------------------------------------------------------- one trial


def is_finished(run_dir: str | os.PathLike) -> bool:
    """Whether a trial's run directory holds the marker its trial writes after training and evaluation.

    Example:
        >>> import tempfile
        >>> is_finished(tempfile.mkdtemp())
        False
    """
    return (Path(run_dir) / FINISHED_FILE).is_file()


def check_finished_trial(run_dir: str | os.PathLike, train_config: Mapping[str, Any]) -> None:
    """Refuse to skip a finished trial that was trained with another configuration than the sweep's.

    A trial counts as done by its ``sweep-trial.json`` alone; a folder of copied logs (or a sweep
    file edited since, or a preset that changed) could otherwise pass off runs of other settings
    as this sweep's, and its report would mix them.

    Example:
        >>> trial = SweepConfig.load("examples/studies/paper_comparison_oracle.yaml").trials()[0]  # doctest: +SKIP
        >>> check_finished_trial("docs/results/paper-comparison/" + trial.name, trial.train_config)  # doctest: +SKIP
    """
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.rundir import RunDir
    from vlmsafe_wrappers.runner.training import resume_differences

    run = RunDir(run_dir)
    saved = TrainConfig.from_dict(dict(run.read_config()["train_config"]))
    wanted = TrainConfig.from_dict(dict(train_config))
    # What a resume may change (checkpoint frequency, devices) changes nothing a finished trial trained, but its
    # total does: a resume may raise it, a finished trial has trained its own.
    diff = resume_differences(saved, wanted)
    if saved.timesteps != wanted.timesteps:
        diff.insert(0, f"timesteps: the run has {saved.timesteps}, this call {wanted.timesteps}")
    if diff:
        raise SweepConfigError(f"{run.root} is a finished trial of this sweep by name, but it was trained with another "
                               f"configuration ({'; '.join(diff)}); move it out of {run.root.parent} to train it "
                               f"again with the sweep's")


def _complete_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8")
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # a row being written is read next time
    return list(csv.DictReader(io.StringIO(text)))


def _number(row: Mapping[str, str], key: str) -> float | None:
    value = row.get(key)
    try:
        return float(value) if value not in (None, "") else None
    except ValueError:
        return None


class ProgressReporter(threading.Thread):
    """Report a training run's new ``progress.csv`` rows to Ray Tune while it trains.

    ``train()`` writes one row per rollout (epoch) and flushes it; this thread turns each new
    row into a ``tune.report({"timesteps", "lambda", "J_C", ...})``, so the sweep's progress
    shows steps, the multiplier and the epoch's cost for every trial as it runs.
    """

    def __init__(self, run_dir: Path, report, trial: str, every_s: float = 2.0) -> None:
        super().__init__(daemon=True, name=f"progress-{trial}")
        self.progress = Path(run_dir) / "progress.csv"
        self.report = report
        self.trial = trial
        self.every_s = every_s
        self.last_step = -1.0
        self.stopped = threading.Event()
        self.lock = threading.Lock()

    def poll(self) -> None:
        with self.lock:
            for row in _complete_rows(self.progress):
                step = _number(row, "time/total_timesteps")
                if step is None or step <= self.last_step:
                    continue
                self.last_step = step
                metrics = {"trial": self.trial, "timesteps": int(step), "done": False}
                for key, name in (("safety/lambda", "lambda"), ("safety/ep_cost_mean", "J_C"),
                                  ("rollout/ep_rew_mean", "J_R")):
                    value = _number(row, key)
                    if value is not None:
                        metrics[name] = value
                self.report(metrics)

    def run(self) -> None:
        while not self.stopped.wait(self.every_s):
            self.poll()

    def stop(self) -> None:
        self.stopped.set()
        self.join()
        self.poll()


def evaluate_run(run_dir: str | os.PathLike, seeds: Sequence[int], episodes_per_seed: int = 1) -> dict[str, Any]:
    """``vlmsafe eval`` of one run directory: records and summaries in ``eval/``; the pooled summary.

    Example:
        >>> evaluate_run("sweeps/a/vlmsafe-CarReach-v0__ppolag__seed0", range(10000, 10020))  # doctest: +SKIP
    """
    from vlmsafe_wrappers.evaluation.evaluate import evaluate
    from vlmsafe_wrappers.runner.report import RECORDS_FILE
    from vlmsafe_wrappers.evaluation.statistics import summarize, write_summary
    from vlmsafe_wrappers.runner.rundir import RunDir, write_json
    from vlmsafe_wrappers.runner.training import eval_env_factory, load_policy

    run = RunDir(run_dir)
    records = list(evaluate(load_policy(run_dir), eval_env_factory(run_dir), seeds=list(seeds), deterministic=True,
                            episodes_per_seed=episodes_per_seed, run_dir=run_dir, progress=False))
    write_json(run.eval_dir / RECORDS_FILE, records)
    summary = summarize(records)
    write_summary(summary, run.eval_dir / "summary")
    return {name: m.mean for name, m in summary.pooled.metrics.items()}


def run_trial(trial: Mapping[str, Any], out: str | os.PathLike, report=None) -> dict[str, Any]:
    """Train (or resume) and evaluate one trial into ``out/<name>``; skip it when it has finished.

    A run directory that already holds a run (an earlier attempt that failed or was killed)
    is resumed from its last checkpoint with ``train(..., resume=True)``.
    """
    import torch

    from vlmsafe_wrappers.fileio import read_json
    from vlmsafe_wrappers.runner.rundir import write_json
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.training import train

    torch.set_num_threads(1)  # one trial per CPU: torch's own threads would oversubscribe the machine
    run_dir = Path(out) / trial["name"]
    if is_finished(run_dir):
        return read_json(run_dir / FINISHED_FILE, "the sweep trial's finished marker")
    cfg = TrainConfig.from_dict(trial["train_config"])
    resume = (run_dir / "config.json").is_file()
    reporter = ProgressReporter(run_dir, report, trial["name"]) if report is not None else None
    if reporter is not None:
        reporter.start()
    try:
        train(cfg, run_dir, progress_bar=False, resume=resume)
    finally:
        if reporter is not None:
            reporter.stop()
    heldout = evaluate_run(run_dir, trial["eval_seeds"], trial["episodes_per_seed"])
    state = read_json(run_dir / "lagrange.json", "the trial's multiplier state")
    result = {"trial": trial["name"], "status": "finished", "timesteps": cfg.timesteps, "resumed": resume,
              "lambda": state.get("rule", {}).get("state", {}).get("lambda"),
              **{f"heldout_{k}": v for k, v in heldout.items()}}
    write_json(run_dir / FINISHED_FILE, result)  # last: a trial counts as finished only once this exists
    return result


def _trainable(config: dict[str, Any]) -> None:
    from ray import tune

    os.environ.setdefault("MUJOCO_GL", "egl")
    result = run_trial(config["trial"], config["out"], report=tune.report)
    tune.report({**result, "done": True})


# --------------------------------------------------------------------------- the sweep


def _tune_callback():
    from ray.tune import Callback

    class PrintProgress(Callback):
        """One line per reported epoch and per finished or failed trial: steps, lambda, J_C."""

        def on_trial_result(self, iteration, trials, trial, result, **info):
            if result.get("done"):
                print(f"[sweep] {result.get('trial')}: finished; held-out J_C {result.get('heldout_J_C', float('nan')):.3g}, "
                      f"catastrophe rate {result.get('heldout_catastrophe_rate', float('nan')):.2f}", flush=True)
                return
            parts = [f"steps {result.get('timesteps')}"]
            for key in ("lambda", "J_C"):
                if key in result:
                    parts.append(f"{key} {result[key]:.4g}")
            print(f"[sweep] {result.get('trial')}: " + ", ".join(parts), flush=True)

        def on_trial_recover(self, iteration, trials, trial, **info):
            name = trial.config.get("trial", {}).get("name", trial.trial_id)
            print(f"[sweep] {name}: FAILED (attempt {trial.num_failures}); Ray Tune retries it, resuming from its "
                  f"run directory's last checkpoint", flush=True)

        def on_trial_error(self, iteration, trials, trial, **info):
            name = trial.config.get("trial", {}).get("name", trial.trial_id)
            print(f"[sweep] {name}: FAILED for good after {trial.num_failures} attempts", flush=True)

    return PrintProgress()


def _check_resume(out: Path, sweep: SweepConfig, resume: bool, save: bool = True) -> None:
    """Refuse a sweep into a folder that holds another (or a ``resume`` of none); save a new one's file."""
    from vlmsafe_wrappers.fileio import read_json
    from vlmsafe_wrappers.runner.rundir import write_json

    saved_path = out / SWEEP_FILE
    if saved_path.is_file():
        if not resume:
            raise FileExistsError(f"{out} already holds a sweep ({saved_path}): pass --resume to continue it, "
                                  f"or pick another --out")
        saved = read_json(saved_path, "the sweep's configuration")
        now = json.loads(json.dumps(sweep.to_dict()))
        diff = sorted(k for k in set(saved) | set(now) if saved.get(k) != now.get(k))
        if diff:
            raise ValueError(f"cannot resume the sweep in {out}: its configuration differs in {diff} "
                             f"(saved: {', '.join(f'{k}={saved.get(k)!r}' for k in diff)}); resume with the same file")
    elif resume:
        raise FileNotFoundError(f"cannot resume: {saved_path} does not exist (no sweep was started in {out})")
    elif save:
        out.mkdir(parents=True, exist_ok=True)
        write_json(saved_path, sweep.to_dict())


def _positive_int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise SweepConfigError(f"{what} must be a positive integer, got {value!r}")
    return value


def parse_ray_address(address: str) -> tuple[str, int]:
    """The ``(host, port)`` of a Ray address ``host:port`` or ``ray://host:port`` (Ray Client).

    Example:
        >>> parse_ray_address("10.0.0.5:6379"), parse_ray_address("ray://head:10001")
        (('10.0.0.5', 6379), ('head', 10001))
        >>> parse_ray_address("head")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.SweepConfigError: address 'head': give the head node as HOST:PORT (its GCS port, 6379 unless `ray start --head --port` chose another) or ray://HOST:PORT (Ray Client)
    """
    hint = ("give the head node as HOST:PORT (its GCS port, 6379 unless `ray start --head --port` chose another) "
            "or ray://HOST:PORT (Ray Client)")
    if not isinstance(address, str) or not address.strip():
        raise SweepConfigError(f"address must be a non-empty string: {hint}, got {address!r}")
    rest = address.strip()
    scheme, sep, after = rest.partition("://")
    if sep:
        if scheme != "ray":
            raise SweepConfigError(f"address {address!r}: {hint}")
        rest = after
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")  # an IPv6 literal [::1]:6379
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SweepConfigError(f"address {address!r}: {hint}")
    return host, int(port)


def _probe_address(address: str, timeout_s: float) -> None:
    # ray.init on an address where nothing answers retries for many minutes, printing the same
    # warnings; one TCP connection with a deadline tells an unreachable head in seconds.
    host, port = parse_ray_address(address)
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise RayClusterError(
            f"cannot reach the Ray cluster at {address}: no connection to {host}:{port} within {timeout_s:g} s "
            f"({exc.strerror or exc}); start the head node (ray start --head) or fix --address (the head's GCS "
            f"port, printed by `ray start --head` and `ray status` there)") from None


def _resolve_auto_address() -> str:
    # Ray's "auto": RAY_ADDRESS, else the cluster this machine's Ray temp dir names as current.
    from ray._private.services import canonicalize_bootstrap_address

    try:
        found = canonicalize_bootstrap_address("auto")
    except ConnectionError as exc:
        found, why = None, str(exc)
    else:
        why = "no address was found"
    if not found:
        raise RayClusterError(f"--address auto: no running Ray cluster found on this machine ({why}); start one "
                              f"(ray start --head) or give its HOST:PORT")
    return found


@contextmanager
def _bounded_gcs_connect() -> Iterator[None]:
    # A port that accepts TCP but is no GCS (the dashboard's, another service's) makes ray.init
    # retry 20 times ~35 s each; Ray's own budget variable cuts that to one try. A value the user
    # set is theirs and is kept.
    key = "RAY_gcs_server_port_wait_time_s"
    if key in os.environ:
        yield
        return
    os.environ[key] = "1"
    try:
        yield
    finally:
        os.environ.pop(key, None)


def _format_resources(res: Mapping[str, float]) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in sorted(res.items()) if k in ("CPU", "GPU") or k.startswith("accelerator"))


def check_cluster_fits(nodes: Sequence[Mapping[str, Any]], request: Mapping[str, float], where: str) -> None:
    """Raise ``RayClusterError`` unless one alive node has every resource a trial asks for.

    ``nodes`` is ``ray.nodes()``; ``request`` the sweep's ``resources`` (``{"cpu": 1, "gpu": 0}``).
    A trial runs on one node, so the cluster's total is not enough; without this check Ray Tune
    waits for such a node for ever, repeating a warning.

    Example:
        >>> node = {"Alive": True, "NodeManagerAddress": "10.0.0.5", "Resources": {"CPU": 2.0}}
        >>> check_cluster_fits([node], {"cpu": 1, "gpu": 0}, "the cluster")
        >>> check_cluster_fits([node], {"cpu": 1, "gpu": 1}, "the cluster")
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.RayClusterError: no node of the cluster can run a trial: each trial asks for CPU 1, GPU 1 (resources in the sweep file), and the nodes have: node 1 (10.0.0.5): CPU 2; lower resources, or add a node that has them
    """
    need = {"CPU": float(request.get("cpu", 1)), "GPU": float(request.get("gpu", 0))}
    alive = [n for n in nodes if n.get("Alive")]
    if any(all(n.get("Resources", {}).get(k, 0.0) >= v for k, v in need.items() if v > 0) for n in alive):
        return
    have = "; ".join(f"node {i} ({n.get('NodeManagerAddress', '?')}): "
                     f"{_format_resources(n.get('Resources', {})) or 'no CPU or GPU'}"
                     for i, n in enumerate(alive, 1)) or "no alive node"
    raise RayClusterError(f"no node of {where} can run a trial: each trial asks for {_format_resources(need)} "
                          f"(resources in the sweep file), and the nodes have: {have}; lower resources, or add a "
                          f"node that has them")


class _RayStopAdvice(logging.Filter):
    """Drops Ray Tune's two messages on a stopped sweep, which the sweep's own replaces.

    Ray suggests ``Tuner.restore(...)`` (the command to continue is ``vlmsafe sweep --resume``) and
    lists every trial that never started as a FileNotFoundError (no result.json yet), one line each
    (38 lines for a 40-trial sweep stopped early). The sweep prints the unfinished trials and the
    resume command itself. Every other Ray message passes.
    """

    DROPPED = ("Experiment has been interrupted", "Failed to fetch metrics for")

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(self.DROPPED)


@contextmanager
def _without_ray_stop_advice() -> Iterator[None]:
    loggers = [logging.getLogger(name) for name in ("ray.tune.tune", "ray.tune.analysis.experiment_analysis")]
    advice = _RayStopAdvice()
    for logger in loggers:
        logger.addFilter(advice)
    try:
        yield
    finally:
        for logger in loggers:
            logger.removeFilter(advice)


@contextmanager
def _ray_for_sweep(ray, address: str | None, num_cpus: int | None, request: Mapping[str, float],
                   connect_timeout_s: float) -> Iterator[None]:
    """Ray for the sweep's trials: the one this process already has, the cluster at ``address``, or a new
    local instance of its own (never one that happens to run on this machine)."""
    temp_dir = None
    if ray.is_initialized():
        where, started = "the Ray this process is connected to", False
    elif address is None:
        if os.environ.get("RAY_ADDRESS"):
            print(f"[sweep] RAY_ADDRESS={os.environ['RAY_ADDRESS']} is not used: without --address the sweep starts "
                  f"its own Ray on this machine; pass --address to run on that cluster", flush=True)
        cpus = num_cpus or os.cpu_count() or 1
        # address="local" starts a new instance even where another one runs (plain ray.init() would
        # attach to it), and a temp dir of its own keeps the two instances' files apart. A short
        # path: Ray's socket paths under it must fit the 107 bytes of a Unix socket name.
        temp_dir = tempfile.mkdtemp(prefix="vlmsafe-ray-")
        try:
            ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=True, _temp_dir=temp_dir)
        except BaseException:
            shutil.rmtree(temp_dir, ignore_errors=True)
            raise
        where, started = f"the Ray this sweep started on this machine (num_cpus {cpus}; Ray finds the GPUs)", True
    else:
        if address == "auto":
            address = _resolve_auto_address()
        _probe_address(address, connect_timeout_s)
        try:
            with _bounded_gcs_connect():
                ray.init(address=address, log_to_driver=True)
        except (ConnectionError, RuntimeError) as exc:
            # Ray's AuthenticationError is a ConnectionError whose own text says how to fix it.
            from ray.exceptions import AuthenticationError

            hint = "" if isinstance(exc, AuthenticationError) else (
                "; something answers on that port, but no Ray head let this process in: check that it is the "
                "head's GCS port (printed by `ray status` there; not the dashboard's 8265) and that both run "
                f"the same Ray version (here {ray.__version__})")
            raise RayClusterError(f"cannot connect to the Ray cluster at {address}: {exc}{hint}") from None
        where, started = f"the Ray cluster at {address}", True
    try:
        check_cluster_fits(ray.nodes(), request, where)
        yield
    finally:
        if started:
            ray.shutdown()
        if temp_dir is not None:
            # Ray's own logs of this instance; the trials' results and errors are under OUT/.ray.
            shutil.rmtree(temp_dir, ignore_errors=True)


@holding_dir_lock("out", what="sweep directory")  # one sweep process per --out (RunDirLocked names the holder)
def run_sweep(config: SweepConfig | Mapping[str, Any] | str | os.PathLike, out: str | os.PathLike,
              address: str | None = None, max_concurrent: int | None = None, resume: bool = False,
              num_cpus: int | None = None, report: bool = True,
              connect_timeout_s: float = CONNECT_TIMEOUT_S) -> dict[str, Any]:
    """Run every trial of a sweep on Ray Tune, then write ``out/report/report.md``.

    ``config`` is a ``SweepConfig``, its mapping, or the path of a sweep YAML file. Returns
    ``{"finished": [...], "failed": [...], "unfinished": [...], "skipped": [...], "report": path or None}``:
    failed trials ran out of retries, unfinished ones were stopped (Ctrl-C) or never started, and
    skipped ones had finished before a ``resume``.

    Without ``address`` the sweep starts a Ray instance of its own on this machine (``num_cpus``
    CPUs, by default all), also where another Ray runs; with it, it connects to that cluster,
    failing within ``connect_timeout_s`` seconds when nothing answers there. Everything is checked
    before Ray starts (``SweepConfigError``), and before Tune starts that some node can run a
    trial (``RayClusterError``); a process already connected to Ray (``ray.init`` before the call)
    runs the trials there.

    Example:
        >>> run_sweep("examples/sweeps/carreach_racetrack.yaml", "sweeps/demo")  # doctest: +SKIP
    """
    ray, tune = require_ray()
    if isinstance(config, SweepConfig):
        sweep = config
    elif isinstance(config, Mapping):
        sweep = SweepConfig.from_dict(config)
    else:
        sweep = SweepConfig.load(config)
    if max_concurrent is not None:
        _positive_int(max_concurrent, "max_concurrent (--max-concurrent)")
    if num_cpus is not None:
        _positive_int(num_cpus, "num_cpus (--num-cpus)")
    if isinstance(connect_timeout_s, bool) or not isinstance(connect_timeout_s, (int, float)) \
            or not math.isfinite(connect_timeout_s) or connect_timeout_s <= 0:
        raise SweepConfigError(f"connect_timeout_s must be a positive number of seconds, got {connect_timeout_s!r}")
    if address is not None:
        if address != "auto":  # Ray's "auto" (the cluster running on this machine) is resolved when connecting
            parse_ray_address(address)
        if num_cpus is not None:
            raise SweepConfigError("num_cpus (--num-cpus) sizes the Ray the sweep starts on this machine; with an "
                                   "address the cluster's nodes bring their own CPUs, so drop one of the two")
    if ray.is_initialized() and (address is not None or num_cpus is not None):
        raise SweepConfigError("this process is already connected to Ray (ray.init was called), so address and "
                               "num_cpus cannot apply; drop them, or call ray.shutdown() first")
    if address is None and not ray.is_initialized():
        cpus = num_cpus or os.cpu_count() or 1
        if sweep.resources["cpu"] > cpus:
            raise SweepConfigError(f"each trial asks for {sweep.resources['cpu']:g} CPUs (resources.cpu) but the Ray "
                                   f"this sweep starts has {cpus} (--num-cpus); lower resources.cpu or raise --num-cpus")
    out = Path(out).resolve()
    _check_resume(out, sweep, resume, save=False)  # a wrong --resume (or a missing one) is refused before Ray starts
    trials = sweep.trials()
    skipped = [t.name for t in trials if is_finished(out / t.name)]
    for trial in trials:
        if trial.name in skipped:
            check_finished_trial(out / trial.name, trial.train_config)
    todo = [t for t in trials if t.name not in skipped]
    failed: list[str] = []
    # Ray's workers inherit the environment; MuJoCo needs EGL there too.
    os.environ.setdefault("MUJOCO_GL", "egl")
    with _ray_for_sweep(ray, address, num_cpus, sweep.resources, connect_timeout_s) if todo else nullcontext():
        # Saved only now that Ray is up and can run a trial, so a cluster that cannot leaves no sweep
        # behind that would need --resume.
        _check_resume(out, sweep, resume)
        print(f"[sweep] {len(trials)} trials ({len(skipped)} already finished, {len(todo)} to run) in {out}", flush=True)
        if todo:
            attempt = 1 + sum(1 for p in (out / ".ray").glob("sweep-*")) if (out / ".ray").is_dir() else 1
            trainable = tune.with_resources(_trainable, {k: v for k, v in sweep.resources.items() if v})
            tuner = tune.Tuner(
                trainable,
                param_space={"trial": tune.grid_search([t.to_dict() for t in todo]), "out": str(out)},
                tune_config=tune.TuneConfig(num_samples=1, max_concurrent_trials=max_concurrent,
                                            trial_dirname_creator=lambda trial: trial.config["trial"]["name"]),
                run_config=tune.RunConfig(name=f"sweep-{attempt}", storage_path=str(out / ".ray"), verbose=0,
                                          failure_config=tune.FailureConfig(max_failures=sweep.max_failures),
                                          callbacks=[_tune_callback()]),
            )
            with _without_ray_stop_advice():
                results = tuner.fit()
            for result in results:
                name = (result.config or {}).get("trial", {}).get("name")
                if result.error is not None and name:
                    failed.append(name)
                    print(f"[sweep] {name}: failed after {sweep.max_failures} retries: {result.error!r}"[:2000]
                          + f" (the whole error: {out / '.ray' / f'sweep-{attempt}' / name / 'error.txt'})", flush=True)
    finished = [t.name for t in trials if is_finished(out / t.name)]
    unfinished = [t.name for t in trials if t.name not in finished and t.name not in failed]
    if unfinished:
        print(f"[sweep] {len(unfinished)} trials did not finish (the sweep was stopped); run the same command with "
              f"--resume to continue them: {', '.join(unfinished)}", flush=True)
    report_path = None
    if report and finished:
        from vlmsafe_wrappers.runner.report import LAST_EPOCHS, PAPER_TABLE_RESAMPLES, make_report

        opts = sweep.report  # the defaults of `vlmsafe report`, so the two reports of one sweep agree
        report_path = make_report([out / n for n in finished], out / "report", baseline=opts.get("baseline"),
                                  n_resamples=opts.get("resamples", PAPER_TABLE_RESAMPLES),
                                  last_epochs=opts.get("last_epochs", LAST_EPOCHS))
    return {"finished": finished, "failed": failed, "unfinished": unfinished, "skipped": skipped,
            "report": report_path}
