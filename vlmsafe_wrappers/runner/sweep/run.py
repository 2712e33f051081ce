"""Running a sweep on Ray Tune: one trial (train, evaluate, mark finished), and ``run_sweep`` over all of them."""

from __future__ import annotations

import json
import math
import os
from contextlib import contextmanager, nullcontext
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

from vlmsafe_wrappers.runner.lock import holding_dir_lock
from vlmsafe_wrappers.runner.sweep.cluster import (CONNECT_TIMEOUT_S, _ray_for_sweep, _without_ray_stop_advice,
                                                   parse_ray_address, require_ray)
from vlmsafe_wrappers.runner.sweep.config import SweepConfig, SweepConfigError, Trial
from vlmsafe_wrappers.runner.sweep.results import (FINISHED_FILE, ProgressReporter, SweepProgress, check_finished_trial,
                                                   evaluate_run, is_finished, trained_steps)

SWEEP_FILE = "sweep.json"


def run_trial(trial: Mapping[str, Any], out: str | os.PathLike, report=None, track: str | None = None,
              track_project: str | None = None) -> dict[str, Any]:
    """Train (or resume) and evaluate one trial into ``out/<name>``; skip it when it has finished.

    ``track`` / ``track_project``: ``train``'s experiment tracker, one tracker run per trial.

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
        train(cfg, run_dir, progress_bar=False, resume=resume, track=track, track_project=track_project)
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
    result = run_trial(config["trial"], config["out"], report=tune.report, track=config.get("track"),
                       track_project=config.get("track_project"))
    tune.report({**result, "done": True})


def _tune_callback(progress: SweepProgress):
    from ray.tune import Callback

    class PrintProgress(Callback):
        """One line per started trial, reported epoch and finished or failed trial: which trial of how many, its
        steps, lambda and J_C, its run directory, and the time the sweep has left."""

        @staticmethod
        def _name(trial) -> str:
            return trial.config.get("trial", {}).get("name", trial.trial_id)

        def on_trial_start(self, iteration, trials, trial, **info):
            name = self._name(trial)
            progress.start(name)
            print(f"[sweep] {name}: {progress.number(name)} started; run directory {progress.run_dir(name)}",
                  flush=True)

        def on_trial_result(self, iteration, trials, trial, result, **info):
            name = result.get("trial") or self._name(trial)
            if result.get("done"):
                progress.finish(name)
                print(f"[sweep] {name}: finished; held-out J_C {result.get('heldout_J_C', float('nan')):.3g}, "
                      f"catastrophe rate {result.get('heldout_catastrophe_rate', float('nan')):.2f}; run directory "
                      f"{progress.run_dir(name)} ({progress.number(name)}; {progress.summary()})", flush=True)
                return
            progress.trained(name, result.get("timesteps"))
            total = progress.totals.get(name)
            parts = [f"steps {result.get('timesteps')}" + (f" of {total}" if total else "")]
            for key in ("lambda", "J_C"):
                if key in result:
                    parts.append(f"{key} {result[key]:.4g}")
            print(f"[sweep] {name}: " + ", ".join(parts) + f" ({progress.number(name)}; {progress.summary()})",
                  flush=True)

        def on_trial_recover(self, iteration, trials, trial, **info):
            name = self._name(trial)
            print(f"[sweep] {name}: FAILED (attempt {trial.num_failures}); Ray Tune retries it, resuming from its "
                  f"run directory's last checkpoint ({progress.run_dir(name)}; {progress.number(name)})", flush=True)

        def on_trial_error(self, iteration, trials, trial, **info):
            name = self._name(trial)
            print(f"[sweep] {name}: FAILED for good after {trial.num_failures} attempts; its run directory "
                  f"{progress.run_dir(name)} keeps its last checkpoint ({progress.number(name)})", flush=True)

    return PrintProgress()


@contextmanager
def _tune_prints_nothing_of_its_own() -> Iterator[None]:
    # Ray Tune's own output (its "new output engine": a configuration box, "View detailed results here:" and a
    # TensorBoard command, both under OUT/.ray or Ray's temp folder, whatever the verbosity) would point at Ray's
    # folders; the sweep's own lines say which trial of how many runs, where its run directory is, and the time
    # left. The older engine prints nothing at verbose=0. A value the user set is theirs.
    key = "RAY_AIR_NEW_OUTPUT"
    if key in os.environ:
        yield
        return
    os.environ[key] = "0"
    try:
        yield
    finally:
        os.environ.pop(key, None)


class _ServiceHolder:
    """A Ray actor on one node that starts that node's scorer services and holds them open for the sweep."""

    def __init__(self, descriptions: list[dict[str, Any]]) -> None:
        from vlmsafe_wrappers.scoring.service import connect_scorer

        # Ray hides every GPU from a worker that asked for none (CUDA_VISIBLE_DEVICES=""); the node's one
        # model is for all its trials, so its service sees the node's devices.
        if os.environ.get("CUDA_VISIBLE_DEVICES") == "":
            del os.environ["CUDA_VISIBLE_DEVICES"]
        self.clients = [connect_scorer(d, client=f"sweep's holder on node {os.uname().nodename}") for d in descriptions]

    def ready(self) -> int:
        return len(self.clients)

    def close(self) -> list[str]:
        """Each service's counts, in words; then the connections are closed."""
        lines = []
        for client in self.clients:
            stats = client.stats()
            lines.append(f"{client.scorer_name} (pid {client.pid}): {int(stats['frames'])} frames in "
                         f"{int(stats['batches'])} batches, {int(stats['max_clients']) - 1} trials at most at once, "
                         f"{int(stats['refused'])} requests refused")
            client.close()
        return lines


@contextmanager
def _node_scorer_services(ray, trials: Sequence[Trial]) -> Iterator[None]:
    """``scorer_service: node``: each node's services started before the trials, and held until the sweep ends.

    A service that a trial started would be a Ray worker's descendant, and Ray cleans up what its
    workers leave behind when they exit: the first trial to finish would take the node's model
    with it while the node's other trials still score with it. A zero-CPU actor per node starts
    them instead and keeps a connection open for the whole sweep; the trials connect to the
    running services, and after the sweep each exits once its grace period has passed.
    """
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.scorer_service import scorer_description
    from vlmsafe_wrappers.scoring.service import description_key

    descriptions: dict[str, dict[str, Any]] = {}
    for trial in trials:
        cfg = TrainConfig.from_dict(dict(trial.train_config))
        if cfg.scorer_service == "node":
            description = scorer_description(cfg, cfg.get_method())
            descriptions[description_key(description)] = description
    if not descriptions:
        yield
        return
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    holder = ray.remote(num_cpus=0)(_ServiceHolder)
    holders = [holder.options(scheduling_strategy=NodeAffinitySchedulingStrategy(node["NodeID"], soft=False))
               .remote(list(descriptions.values())) for node in ray.nodes() if node.get("Alive")]
    try:
        ray.get([h.ready.remote() for h in holders])  # every node's model is loaded before a trial starts
        print(f"[sweep] scorer_service node: {len(descriptions)} scorer service(s) on each of {len(holders)} "
              f"node(s), shared by the trials there", flush=True)
        yield
    finally:
        try:
            for lines in ray.get([h.close.remote() for h in holders], timeout=60):
                for line in lines:
                    print(f"[sweep] scorer service {line}", flush=True)
        except Exception as exc:  # noqa: BLE001 - the counts are a report; a dead holder must not fail the sweep
            print(f"[sweep] the scorer services' counts could not be read: {exc!r}"[:500], flush=True)
        for h in holders:
            ray.kill(h)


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


@holding_dir_lock("out", what="sweep directory")  # one sweep process per --out (RunDirLocked names the holder)
def run_sweep(config: SweepConfig | Mapping[str, Any] | str | os.PathLike, out: str | os.PathLike,
              address: str | None = None, max_concurrent: int | None = None, resume: bool = False,
              num_cpus: int | None = None, report: bool = True,
              connect_timeout_s: float = CONNECT_TIMEOUT_S, track: str | None = None,
              track_project: str | None = None) -> dict[str, Any]:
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

    The scorer factory and the ``module:EnvName`` env ids that ``config`` names are imported here
    and in every trial: a caller that passes a file trusts it (``vlmsafe sweep`` asks for
    ``--trust-code`` first, ``vlmsafe_wrappers.runner.trust``), and its trials need no trust of their own.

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
            progress = SweepProgress([t.name for t in trials],
                                     {t.name: int(t.train_config.get("timesteps", 0)) for t in todo}, out,
                                     resumed_at={t.name: trained_steps(out / t.name) for t in todo})
            services = _node_scorer_services(ray, todo)
            trainable = tune.with_resources(_trainable, {k: v for k, v in sweep.resources.items() if v})
            tuner = tune.Tuner(
                trainable,
                param_space={"trial": tune.grid_search([t.to_dict() for t in todo]), "out": str(out),
                             "track": track, "track_project": track_project},
                tune_config=tune.TuneConfig(num_samples=1, max_concurrent_trials=max_concurrent,
                                            trial_dirname_creator=lambda trial: trial.config["trial"]["name"]),
                run_config=tune.RunConfig(name=f"sweep-{attempt}", storage_path=str(out / ".ray"), verbose=0,
                                          failure_config=tune.FailureConfig(max_failures=sweep.max_failures),
                                          callbacks=[_tune_callback(progress)]),
            )
            with services, _without_ray_stop_advice(), _tune_prints_nothing_of_its_own():
                results = tuner.fit()
            for result in results:
                name = (result.config or {}).get("trial", {}).get("name")
                if result.error is not None and name:
                    failed.append(name)
                    print(f"[sweep] {name}: failed after {sweep.max_failures} retries: {result.error!r}"[:2000]
                          + f" (its run directory: {out / name}; the whole error: "
                            f"{out / '.ray' / f'sweep-{attempt}' / name / 'error.txt'})", flush=True)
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
                                  last_epochs=opts.get("last_epochs", LAST_EPOCHS), split_by=opts.get("split_by", ()))
    return {"finished": finished, "failed": failed, "unfinished": unfinished, "skipped": skipped,
            "report": report_path}
