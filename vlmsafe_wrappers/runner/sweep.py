"""The paper's study at its scale: a grid of envs x methods x hyperparameters x seeds on Ray Tune.

A sweep file (YAML; every key optional but ``envs`` and ``methods``)::

    envs: [vlmsafe/CarReach-v0, vlmsafe/RaceTrack-L2-v0]   # one or more env ids
    methods: [ppolag, vlmppolag+conf]                       # names from vlmsafe_wrappers.runner.methods
    seeds: [0, 1, 2]
    timesteps: 1000000
    scorer: oracle            # clip | oracle | none | "package.module:factory" (for the methods that use a VLM)
    train: {n_envs: 4, n_steps: 2000, cost_limit: 25, preset: paper}   # a train block (vlmsafe_wrappers.runner.config)
    grid: {eta2: [0.0, 0.01, 0.05], tau: [0.3, 0.5]}        # crossed with the rest
    eval: {seeds: "10000:10020"}                            # held-out evaluation in each trial
    resources: {cpu: 1, gpu: 0}                             # per trial
    max_failures: 2           # retries of a failed trial (each resumes from its last checkpoint)
    report: {baseline: ppolag}                              # `vlmsafe report` options for the final report

Each trial is one combination and writes the ordinary run directory ``OUT/<env>__<method>[__k=v]__seed<s>``
(``vlmsafe eval`` and ``vlmsafe report`` read it), with its held-out records in ``eval/`` and a
``sweep-trial.json`` marker once it has finished. Ray Tune schedules the trials: Ray starts in
this process on this machine (``ray.init(num_cpus=...)``) unless ``address`` names a cluster. A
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
import io
import itertools
import json
import os
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

SWEEP_KEYS = ("envs", "methods", "seeds", "timesteps", "scorer", "train", "grid", "eval", "resources",
              "max_failures", "report")
FINISHED_FILE = "sweep-trial.json"
SWEEP_FILE = "sweep.json"
VLM_ONLY_HYPER = frozenset({"eta2", "tau", "lambda_r", "lambda_c", "kappa_star"})
INSTALL_HINT = "pip install 'vlmsafe-wrappers[sweep]'  (or: pip install 'ray[tune]>=2.9,<3')"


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
        ValueError: sweep config: 'methods' is required (a list of method names, e.g. [ppolag, vlmppolag+conf])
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
        if not isinstance(data, Mapping):
            raise ValueError(f"sweep config: the top level must be a mapping, got {type(data).__name__}")
        unknown = sorted(set(data) - set(SWEEP_KEYS))
        if unknown:
            raise ValueError(f"sweep config: unknown key {unknown[0]!r}; a sweep file takes {list(SWEEP_KEYS)}")
        for key, example in (("envs", "[vlmsafe/CarReach-v0]"), ("methods", "[ppolag, vlmppolag+conf]")):
            if key not in data:
                what = "env ids" if key == "envs" else "method names"
                raise ValueError(f"sweep config: {key!r} is required (a list of {what}, e.g. {example})")
        envs = [data["envs"]] if isinstance(data["envs"], str) else data["envs"]
        methods = [data["methods"]] if isinstance(data["methods"], str) else data["methods"]
        for key, values in (("envs", envs), ("methods", methods)):
            if not isinstance(values, list) or not values or not all(isinstance(v, str) for v in values):
                raise ValueError(f"sweep config: {key} must be a non-empty list of names, got {data[key]!r}")
            if len(set(values)) != len(values):
                raise ValueError(f"sweep config: {key} repeats a name: {values}")
        from vlmsafe_wrappers.runner.methods import get_method

        for m in methods:
            get_method(m)  # unknown names fail here, listing the methods
        grid = data.get("grid") or {}
        if not isinstance(grid, Mapping):
            raise ValueError(f"sweep config: grid must map names to lists of values, got {grid!r}")
        grid = {k: (v if isinstance(v, list) else [v]) for k, v in grid.items()}
        for k, v in grid.items():
            if not v:
                raise ValueError(f"sweep config: grid.{k} is an empty list")
            reserved = {"env", "method", "seed", "timesteps", "scorer"}
            if k in reserved:
                raise ValueError(f"sweep config: grid.{k}: sweep {k!r} with the top-level key instead")
        ev = dict(data.get("eval") or {})
        bad = sorted(set(ev) - {"seeds", "episodes_per_seed"})
        if bad:
            raise ValueError(f"sweep config: eval: unknown key {bad[0]!r}; eval takes seeds, episodes_per_seed")
        res = dict(data.get("resources") or {"cpu": 1, "gpu": 0})
        bad = sorted(set(res) - {"cpu", "gpu"})
        if bad:
            raise ValueError(f"sweep config: resources: unknown key {bad[0]!r}; resources takes cpu, gpu")
        for k, v in res.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
                raise ValueError(f"sweep config: resources.{k} must be a number >= 0, got {v!r}")
        rep = dict(data.get("report") or {})
        bad = sorted(set(rep) - {"baseline", "resamples", "last_epochs"})
        if bad:
            raise ValueError(f"sweep config: report: unknown key {bad[0]!r}; report takes baseline, resamples, last_epochs")
        train = data.get("train") or {}
        if not isinstance(train, Mapping):
            raise ValueError(f"sweep config: train must be a mapping (a train block), got {train!r}")
        for key in ("env", "method", "seed"):
            if key in train:
                raise ValueError(f"sweep config: train.{key}: give {key}s with the top-level key {key}s")
        max_failures = data.get("max_failures", 2)
        if isinstance(max_failures, bool) or not isinstance(max_failures, int) or max_failures < 0:
            raise ValueError(f"sweep config: max_failures must be an integer >= 0, got {max_failures!r}")
        timesteps = data.get("timesteps")
        if timesteps is not None and (isinstance(timesteps, bool) or not isinstance(timesteps, int) or timesteps <= 0):
            raise ValueError(f"sweep config: timesteps must be a positive integer, got {timesteps!r}")
        sweep = cls(envs=list(envs), methods=list(methods), seeds=parse_seeds(data.get("seeds", [0]), "seeds"),
                    timesteps=timesteps, scorer=data.get("scorer"), train=dict(train), grid=dict(grid), eval=ev,
                    resources=res, max_failures=max_failures, report=rep)
        sweep.trials()  # every combination resolves, or the error names the key and the trial
        return sweep

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SweepConfig":
        from vlmsafe_wrappers.runner.config import load_yaml

        try:
            return cls.from_dict(load_yaml(path))
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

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
        """Every combination: envs x methods x (the grid keys that apply to the method) x seeds."""
        from vlmsafe_wrappers.runner.config import resolve_train_config
        from vlmsafe_wrappers.runner.methods import get_method

        eval_seeds = parse_seeds(self.eval.get("seeds", "10000:10020"), "eval.seeds")
        episodes = self.eval.get("episodes_per_seed", 1)
        if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"sweep config: eval.episodes_per_seed must be a positive integer, got {episodes!r}")
        out: list[Trial] = []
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
                        raise ValueError(f"sweep config, trial {name}: {exc}") from None
                    out.append(Trial(name, env, method, seed, combo, cfg.to_dict(), eval_seeds, episodes))
        names = [t.name for t in out]
        if len(set(names)) != len(names):
            raise ValueError("sweep config: two trials got the same directory name; make the env ids or grid values distinct")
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


def _check_resume(out: Path, sweep: SweepConfig, resume: bool) -> None:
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
    else:
        out.mkdir(parents=True, exist_ok=True)
        write_json(saved_path, sweep.to_dict())


def run_sweep(config: SweepConfig | Mapping[str, Any] | str | os.PathLike, out: str | os.PathLike,
              address: str | None = None, max_concurrent: int | None = None, resume: bool = False,
              num_cpus: int | None = None, report: bool = True) -> dict[str, Any]:
    """Run every trial of a sweep on Ray Tune, then write ``out/report/report.md``.

    ``config`` is a ``SweepConfig``, its mapping, or the path of a sweep YAML file. Returns
    ``{"finished": [...], "failed": [...], "unfinished": [...], "skipped": [...], "report": path or None}``:
    failed trials ran out of retries, unfinished ones were stopped (Ctrl-C) or never started, and
    skipped ones had finished before a ``resume``.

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
    if max_concurrent is not None and (isinstance(max_concurrent, bool) or max_concurrent < 1):
        raise ValueError(f"max_concurrent must be a positive integer, got {max_concurrent!r}")
    out = Path(out).resolve()
    _check_resume(out, sweep, resume)
    trials = sweep.trials()
    skipped = [t.name for t in trials if is_finished(out / t.name)]
    todo = [t for t in trials if t.name not in skipped]
    print(f"[sweep] {len(trials)} trials ({len(skipped)} already finished, {len(todo)} to run) in {out}", flush=True)
    failed: list[str] = []
    if todo:
        # Ray's workers inherit the environment; MuJoCo needs EGL there too.
        os.environ.setdefault("MUJOCO_GL", "egl")
        started_here = not ray.is_initialized()
        if started_here:
            if address is not None:
                ray.init(address=address, include_dashboard=False, log_to_driver=True)
            else:
                cpus = num_cpus or os.cpu_count() or 1
                ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=True)
        try:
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
            results = tuner.fit()
            for result in results:
                name = (result.config or {}).get("trial", {}).get("name")
                if result.error is not None and name:
                    failed.append(name)
                    print(f"[sweep] {name}: failed after {sweep.max_failures} retries: {result.error!r}"[:2000],
                          flush=True)
        finally:
            if started_here:
                ray.shutdown()
    finished = [t.name for t in trials if is_finished(out / t.name)]
    unfinished = [t.name for t in trials if t.name not in finished and t.name not in failed]
    if unfinished:
        print(f"[sweep] {len(unfinished)} trials did not finish (the sweep was stopped); run the same command with "
              f"--resume to continue them: {', '.join(unfinished)}", flush=True)
    report_path = None
    if report and finished:
        from vlmsafe_wrappers.runner.report import make_report

        opts = sweep.report
        report_path = make_report([out / n for n in finished], out / "report", baseline=opts.get("baseline"),
                                  n_resamples=opts.get("resamples", 5000), last_epochs=opts.get("last_epochs", 10))
    return {"finished": finished, "failed": failed, "unfinished": unfinished, "skipped": skipped,
            "report": report_path}
