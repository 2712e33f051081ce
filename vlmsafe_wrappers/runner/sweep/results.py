"""A trial's results: its finished marker, its progress rows while it trains, and its held-out evaluation."""

from __future__ import annotations

import csv
import io
import os
import threading
from pathlib import Path
from typing import Any, Mapping, Sequence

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
