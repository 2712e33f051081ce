"""Checking a sweep file: ``SweepConfig`` reads it, resolves every trial and refuses what cannot run.

Nothing here starts Ray or builds an environment, so a bad file fails in about a second.
"""

from __future__ import annotations

import importlib
import itertools
import math
import os
from dataclasses import dataclass, field
from typing import Any, Mapping, Sequence

from vlmsafe_wrappers.runner.scorers import is_custom_scorer

SWEEP_KEYS = ("envs", "methods", "seeds", "timesteps", "scorer", "train", "grid", "eval", "resources",
              "max_failures", "report")
VLM_ONLY_HYPER = frozenset({"eta2", "tau", "lambda_r", "lambda_c", "kappa_star"})

#: a grid key ``scorer_kwargs.NAME`` varies one of the scorer's settings (the surrogate VLM's ``auc``, ...)
SCORER_GRID_PREFIX = "scorer_kwargs."

#: scorer settings only a confidence gate reads: they vary only the gated methods
GATE_ONLY_SCORER_KWARGS = frozenset({"margin_informativeness"})


class SweepConfigError(ValueError):
    """A sweep file (or a ``run_sweep`` argument) that cannot run; the message names the key and the trial.

    Raised before Ray starts: every trial is resolved and checked when the file is read.

    Example:
        >>> SweepConfig.from_dict({"envs": ["CartPole-v1"], "methods": ["ppolag"], "grid": {"eta1": 0.1}})
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.sweep.SweepConfigError: sweep config: grid.eta1 must be a list of values to sweep, got 0.1; write grid: {eta1: [0.1]}, or set one value in the train block (train: {eta1: 0.1})
    """


def parse_seeds(value: Any, what: str) -> list[int]:
    """Seeds given as a list, one integer, or ``"START:STOP"``.

    Example:
        >>> parse_seeds("10000:10003", "eval.seeds"), parse_seeds([0, 2], "seeds")
        ([10000, 10001, 10002], [0, 2])
    """
    if isinstance(value, str):
        from vlmsafe_wrappers.validation import parse_seed_range

        seeds = parse_seed_range(value, what)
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


def _check_baseline(baseline: str, trials: Sequence[Trial], split_by: Sequence[str] = ()) -> None:
    # The report names variants as runner.report does (method, scorer, hyperparameters); the baseline
    # must pick one of them in every split of report.split_by, or else the report would fail (or
    # compare nothing there) only after every trial had run.
    from vlmsafe_wrappers.runner.report import _resolve_baseline, _variant, split_values

    splits: dict[str, dict[str, None]] = {}
    for t in trials:
        cfg = t.train_config
        hyper = {k: v for k, v in (cfg.get("hyper") or {}).items() if k != "cost_limit"}
        scorer = cfg.get("scorer") or "none"
        kwargs = cfg.get("scorer_kwargs") or {}
        where = ", ".join(f"{key} = {value}" for key, value in split_values(kwargs, split_by).items())
        splits.setdefault(where, {})[_variant(t.method, scorer, hyper, cfg.get("calibrate"),
                                              str(cfg.get("algo") or "ppo"), cfg.get("preset"), kwargs)] = None
    for where, variants in splits.items():
        if _resolve_baseline(baseline, variants) is None:
            several = [v for v in variants if v.split(" ")[0] == baseline]
            why = (f"method {baseline!r} has {len(several)} variants in this sweep; name one of them" if several
                   else "it is none of the sweep's methods or variants")
            if split_by:
                why += f" where {where}" + (" (report.split_by)" if several else "")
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
            if k.startswith(SCORER_GRID_PREFIX) and not k[len(SCORER_GRID_PREFIX):].isidentifier():
                raise SweepConfigError(f"sweep config: grid.{k}: name one setting of the scorer after "
                                       f"{SCORER_GRID_PREFIX!r}, e.g. grid: {{scorer_kwargs.auc: [0.65, 0.8]}}")
            if k.startswith(SCORER_GRID_PREFIX) and k[len(SCORER_GRID_PREFIX):] in ((data.get("train") or {}).get(
                    "scorer_kwargs") or {}):
                raise SweepConfigError(f"sweep config: {k} is both in grid and in train.scorer_kwargs; the grid's "
                                       f"values would replace the train block's, so give it once")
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
        bad = sorted(set(rep) - {"baseline", "resamples", "last_epochs", "split_by"})
        if bad:
            raise SweepConfigError(f"sweep config: report: unknown key {bad[0]!r}; report takes baseline, resamples, "
                                   "last_epochs, split_by")
        if "split_by" in rep:
            from vlmsafe_wrappers.runner.report import check_split_by

            try:
                rep["split_by"] = check_split_by(rep["split_by"])
            except ValueError as err:
                raise SweepConfigError(f"sweep config: report.{err}") from None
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
            _check_baseline(sweep.report["baseline"], trials, sweep.report.get("split_by", ()))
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
            if self.train.get("scorer_service") == "node":
                raise SweepConfigError(f"sweep config: train.scorer_service is for the methods that use a VLM, and "
                                       f"none of {self.methods} does; drop it")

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
            if key.startswith(SCORER_GRID_PREFIX):
                # The scorer's settings vary the methods that use a VLM; the margin's only those a gate reads it in.
                if method.uses_vlm and (key[len(SCORER_GRID_PREFIX):] not in GATE_ONLY_SCORER_KWARGS or method.gate):
                    keys.append(key)
                continue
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
                    name = "__".join([_slug(env), _slug(method),
                                      *(f"{_slug(k.removeprefix(SCORER_GRID_PREFIX))}={_slug(v)}" for k, v in combo.items()),
                                      f"seed{seed}"])
                    uses_vlm = get_method(method).uses_vlm
                    plain = {k: v for k, v in combo.items() if not k.startswith(SCORER_GRID_PREFIX)}
                    overrides: dict[str, Any] = {"env": env, "method": method, "seed": seed, "eval_seeds": eval_seeds,
                                                 "scorer": (self.scorer or "clip") if uses_vlm else "none", **plain}
                    if self.timesteps is not None:
                        overrides["timesteps"] = self.timesteps
                    train = dict(self.train)
                    scorer_grid = {k[len(SCORER_GRID_PREFIX):]: v for k, v in combo.items()
                                   if k.startswith(SCORER_GRID_PREFIX)}
                    if scorer_grid:
                        train["scorer_kwargs"] = {**(train.get("scorer_kwargs") or {}), **scorer_grid}
                    if not get_method(method).gate:
                        train.pop("calibrate_from", None)  # the gated methods' calibration buffer
                    if not uses_vlm:
                        train.pop("scorer_kwargs", None)  # like the scorer, its arguments are the VLM methods'
                        train.pop("scorer_service", None)  # and so is where the scorer runs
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

