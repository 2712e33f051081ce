"""A trial's results: its finished marker, its progress rows while it trains, and its held-out evaluation."""

from __future__ import annotations

import csv
import io
import os
import threading
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from vlmsafe_wrappers.runner.sweep.config import SweepConfigError

FINISHED_FILE = "sweep-trial.json"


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


def trained_steps(run_dir: str | os.PathLike) -> int:
    """The steps a run directory's ``progress.csv`` has reached (0 without one): where a resumed trial starts.

    Example:
        >>> trained_steps("no/such/run")
        0
    """
    rows = _complete_rows(Path(run_dir) / "progress.csv")
    steps = [_number(row, "time/total_timesteps") for row in rows]
    return int(max((s for s in steps if s is not None), default=0))


def format_duration(seconds: float) -> str:
    """``"45 s"``, ``"3 min 20 s"``, ``"2 h 05 min"``: a time left, in the words of a progress line.

    Example:
        >>> format_duration(44.6), format_duration(200), format_duration(7500)
        ('45 s', '3 min 20 s', '2 h 05 min')
    """
    seconds = max(0, round(seconds))
    if seconds < 60:
        return f"{seconds} s"
    if seconds < 3600:
        return f"{seconds // 60} min {seconds % 60:02d} s" if seconds < 600 else f"{round(seconds / 60)} min"
    return f"{seconds // 3600} h {(seconds % 3600) // 60:02d} min"


class SweepProgress:
    """Where a sweep stands, for its progress lines: trial k of N, the share done, the time left.

    ``names`` are all the sweep's trials in order (trial k is the k-th, also across ``--resume``);
    ``todo`` maps the ones this call runs to their total timesteps; ``out`` is the sweep folder,
    whose ``<name>`` subfolders are the trials' run directories. The time left is the time so far
    (from the first trial's start) scaled by the steps still to train over the steps trained,
    summed over this call's trials; a resumed trial counts from the step it resumed at.

    Example:
        >>> clock = iter([0.0, 60.0]).__next__
        >>> p = SweepProgress(["a", "b"], {"a": 100, "b": 100}, "sweeps/x", clock=clock)
        >>> p.start("a"); p.trained("a", 50)
        >>> p.number("b"), p.done_share(), p.time_left()
        ('trial 2 of 2', 0.25, 'about 3 min 00 s left')
    """

    def __init__(self, names: Sequence[str], todo: Mapping[str, int], out: str | os.PathLike,
                 resumed_at: Mapping[str, int] | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.names = list(names)
        self.index = {name: i for i, name in enumerate(self.names, 1)}
        self.totals = {name: int(steps) for name, steps in todo.items()}
        self.base = {name: min(int((resumed_at or {}).get(name, 0)), steps) for name, steps in self.totals.items()}
        self.steps = dict(self.base)
        self.finished: set[str] = set()
        self.out = Path(out)
        self.clock = clock
        self.started_at: float | None = None

    def number(self, name: str) -> str:
        return f"trial {self.index.get(name, '?')} of {len(self.names)}"

    def run_dir(self, name: str) -> Path:
        return self.out / name

    def start(self, name: str) -> None:
        if self.started_at is None:
            self.started_at = self.clock()

    def trained(self, name: str, steps: Any) -> None:
        if name in self.totals and isinstance(steps, (int, float)):
            self.steps[name] = max(self.steps[name], min(int(steps), self.totals[name]))

    def finish(self, name: str) -> None:
        if name in self.totals:
            self.finished.add(name)
            self.steps[name] = self.totals[name]

    def done_share(self) -> float:
        todo = sum(self.totals[n] - self.base[n] for n in self.totals)
        if todo <= 0:
            return 1.0
        return sum(self.steps[n] - self.base[n] for n in self.totals) / todo

    def time_left(self) -> str:
        share = self.done_share()
        if self.started_at is None or share <= 0.0:
            return "estimating the time left"
        if len(self.finished) == len(self.totals):
            return "nothing left"
        left = (self.clock() - self.started_at) * (1.0 - share) / share
        return f"about {format_duration(left)} left" if share < 1.0 else "evaluating the last trials"

    def summary(self) -> str:
        """``"sweep 40% done, about 3 min left"`` (with ``k of n finished`` once a trial has)."""
        done = f"{len(self.finished)} of {len(self.totals)} trials finished, " if self.finished else ""
        return f"{done}sweep {100 * self.done_share():.0f}% trained, {self.time_left()}"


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
