"""What `vlmsafe sweep` prints while it runs (issue 34): trial k of N, the time left, the trials' run directories.

The lines come from a Ray Tune callback (runner/sweep/run.py) fed by ``SweepProgress``
(runner/sweep/results.py); here both run without a sweep, on fake trials and a fake clock.
tests/test_sweep.py runs real sweeps and reads the same lines.
"""

from __future__ import annotations

import logging
import os
from types import SimpleNamespace

import pytest

from vlmsafe_wrappers.runner.sweep.results import SweepProgress, format_duration, trained_steps


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_trial_k_of_n_counts_every_trial_and_the_time_left_scales_with_the_steps_trained():
    clock = Clock()
    progress = SweepProgress(["a", "b", "c", "d"], {"c": 1000, "d": 1000}, "sweeps/x",
                             resumed_at={"c": 500}, clock=clock)  # a and b finished before; c resumes at 500
    assert progress.number("c") == "trial 3 of 4" and progress.number("d") == "trial 4 of 4"
    assert progress.run_dir("d") == progress.out / "d"
    assert progress.time_left() == "estimating the time left"
    progress.start("c")
    clock.now = 30.0
    progress.trained("c", 750)  # 250 of the 1500 steps this call trains, in 30 s
    assert progress.done_share() == pytest.approx(250 / 1500)
    assert progress.time_left() == "about 2 min 30 s left"  # 30 s x 1250 / 250
    progress.trained("c", 600)  # an older row read late never goes back
    assert progress.steps["c"] == 750
    progress.finish("c")
    progress.start("d")
    clock.now = 60.0
    progress.trained("d", 500)
    assert progress.summary() == "1 of 2 trials finished, sweep 67% trained, about 30 s left"
    progress.finish("d")
    assert progress.time_left() == "nothing left"


def test_durations_read_as_a_person_says_them():
    assert [format_duration(s) for s in (0, 59.4, 61, 599, 601, 3600, 86399)] == \
        ["0 s", "59 s", "1 min 01 s", "9 min 59 s", "10 min", "1 h 00 min", "23 h 59 min"]


def test_a_resumed_trial_starts_from_its_progress_csv(tmp_path):
    (tmp_path / "progress.csv").write_text("time/total_timesteps,safety/lambda\n128,0\n256,0.1\n384,0.2")  # cut row
    assert trained_steps(tmp_path) == 256
    assert trained_steps(tmp_path / "none") == 0


def test_the_callback_prints_the_trial_number_its_run_directory_and_the_time_left(capsys):
    pytest.importorskip("ray")
    from vlmsafe_wrappers.runner.sweep.run import _tune_callback

    clock = Clock()
    progress = SweepProgress(["t1", "t2"], {"t1": 128, "t2": 128}, "/sweeps/x", clock=clock)
    callback = _tune_callback(progress)
    trial = SimpleNamespace(config={"trial": {"name": "t2"}}, trial_id="x", num_failures=1)
    callback.on_trial_start(0, [], trial)
    clock.now = 10.0
    callback.on_trial_result(0, [], trial, {"trial": "t2", "timesteps": 64, "lambda": 0.5, "J_C": 3.0})
    callback.on_trial_recover(0, [], trial)
    callback.on_trial_result(0, [], trial, {"trial": "t2", "done": True, "heldout_J_C": 1.0,
                                            "heldout_catastrophe_rate": 0.0})
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "[sweep] t2: trial 2 of 2 started; run directory /sweeps/x/t2"
    # The name first, as before (tests/test_sweep.py and scripts read "[sweep] NAME: ...").
    assert lines[1] == "[sweep] t2: steps 64 of 128, lambda 0.5, J_C 3 (trial 2 of 2; sweep 25% trained, about 30 s left)"
    assert lines[2].startswith("[sweep] t2: FAILED (attempt 1); Ray Tune retries it") and "/sweeps/x/t2" in lines[2]
    assert lines[3].startswith("[sweep] t2: finished; held-out J_C 1, catastrophe rate 0.00; run directory /sweeps/x/t2")
    assert "1 of 2 trials finished" in lines[3]
    assert ".ray" not in "\n".join(lines)


def test_ray_tunes_own_output_is_off_during_the_sweep_and_its_state_note_is_dropped(monkeypatch):
    from vlmsafe_wrappers.runner.sweep.cluster import _RayStopAdvice
    from vlmsafe_wrappers.runner.sweep.run import _tune_prints_nothing_of_its_own

    monkeypatch.delenv("RAY_AIR_NEW_OUTPUT", raising=False)
    with _tune_prints_nothing_of_its_own():
        assert os.environ["RAY_AIR_NEW_OUTPUT"] == "0"
    assert "RAY_AIR_NEW_OUTPUT" not in os.environ
    monkeypatch.setenv("RAY_AIR_NEW_OUTPUT", "1")  # the user's choice is kept
    with _tune_prints_nothing_of_its_own():
        assert os.environ["RAY_AIR_NEW_OUTPUT"] == "1"
    note = logging.LogRecord("ray.tune.tune", logging.INFO, "tune.py", 1007, "Wrote the latest version of all result "
                             "files and experiment state to '/s/.ray/sweep-1' in 0.01s.", None, None)
    assert not _RayStopAdvice().filter(note)
