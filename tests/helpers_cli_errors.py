"""Helpers of tests/test_cli_errors.py: a scorer factory with a bug, and a fork server for `vlmsafe` command lines.

``vlmsafe train`` imports torch and SB3 (several seconds) before it can say that ``--seed -1`` is
wrong. Run as a script, this module imports them once and then runs each command line in a
forked child process, exactly as ``python -m vlmsafe_wrappers.cli.main ARGS`` runs it: the module
executed as ``__main__``, an uncaught exception printed by ``sys.excepthook`` with exit status 1,
``SystemExit`` giving the status. Each child is a real process with its own stdout, stderr and
exit status, read back by the parent::

    python tests/helpers_cli_errors.py CASES.json RESULTS.json

CASES.json holds ``[{"argv": [...], "env": {...}}, ...]``; RESULTS.json gets
``[{"rc": int, "stdout": str, "stderr": str}, ...]`` in the same order.
"""

from __future__ import annotations

import json
import os
import runpy
import signal
import sys
import tempfile
import time

import gymnasium as gym
import numpy as np

#: seconds one forked command may run before it is killed (a case must fail fast; none comes close)
CASE_TIMEOUT_S = 240


def scorer_with_a_bug(**kwargs):
    """A custom scorer factory (``--scorer helpers_cli_errors:scorer_with_a_bug``) whose code has a bug."""
    return 1 / 0


class _AllDanger:
    """A scorer class (what a factory should return an instance of)."""

    def score(self, frames):
        import numpy as np

        from vlmsafe_wrappers.scoring.base import Scores

        n = len(frames)
        return Scores(reward=np.zeros(n), cost=np.ones(n), margin=-np.ones(n))


def scorer_returning_a_class(**kwargs):
    """A custom scorer factory (``--scorer helpers_cli_errors:scorer_returning_a_class``) that forgot the ``()``."""
    return _AllDanger


class HangingEnv(gym.Env):
    """An env whose step number ``hang_at`` (or reset number ``hang_at``, with ``hang_in="reset"``) never returns.

    ``--env helpers_cli_errors:HangingEnv-v0`` (this module on PYTHONPATH). Episodes last 4 steps;
    every step costs 0.1 (``info["cost"]``).
    """

    observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, hang_at: int = 10, hang_in: str = "step") -> None:
        self.hang_at, self.hang_in = hang_at, hang_in
        self.steps = self.resets = self.t = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.resets += 1
        if self.hang_in == "reset" and self.resets == self.hang_at:
            time.sleep(10**6)
        self.t = 0
        return np.zeros(2, np.float32), {}

    def step(self, action):
        self.steps += 1
        if self.hang_in == "step" and self.steps == self.hang_at:
            time.sleep(10**6)
        self.t += 1
        return np.zeros(2, np.float32), 1.0, False, self.t >= 4, {"cost": 0.1}


if "HangingEnv-v0" not in gym.registry:  # run as the fork server and imported by a child: registered once
    gym.register("HangingEnv-v0", entry_point=HangingEnv)


def _child(argv: list[str], env: dict[str, str], out: int, err: int) -> None:
    os.dup2(out, 1)
    os.dup2(err, 2)
    os.environ.update(env)
    for folder in reversed(env.get("PYTHONPATH", "").split(os.pathsep)):
        if folder:
            sys.path.insert(0, folder)
    signal.alarm(CASE_TIMEOUT_S)
    sys.argv = ["vlmsafe", *argv]
    code = 0
    try:
        runpy.run_module("vlmsafe_wrappers.cli.main", run_name="__main__", alter_sys=True)
    except SystemExit as stop:
        if stop.code is None:
            code = 0
        elif isinstance(stop.code, int):
            code = stop.code
        else:
            print(stop.code, file=sys.stderr)
            code = 1
    except BaseException:  # what the interpreter does with an uncaught exception
        sys.excepthook(*sys.exc_info())
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def run_cases(cases: list[dict]) -> list[dict]:
    """Fork one child per case (after the imports every case shares); their exit status and output."""
    results = []
    for case in cases:
        with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
            sys.stdout.flush()
            sys.stderr.flush()
            pid = os.fork()
            if pid == 0:
                try:
                    _child(case["argv"], case.get("env", {}), out.fileno(), err.fileno())
                finally:
                    os._exit(70)  # _child never returns; this only runs if it failed to start
            _, status = os.waitpid(pid, 0)
            out.seek(0)
            err.seek(0)
            results.append({"rc": os.waitstatus_to_exitcode(status),
                            "stdout": out.read().decode("utf-8", "replace"),
                            "stderr": err.read().decode("utf-8", "replace")})
    return results


def main() -> None:
    cases_path, results_path = sys.argv[1:3]
    with open(cases_path, encoding="utf-8") as f:
        cases = json.load(f)
    # What `vlmsafe train`, `eval` and `sweep` import before their first check; once, for every child.
    # Not vlmsafe_wrappers.cli.main itself: each child runs it as __main__, as `python -m` does.
    import ray  # noqa: F401
    import stable_baselines3  # noqa: F401
    import vlmsafe_wrappers.cli.calibrate  # noqa: F401
    import vlmsafe_wrappers.cli.demo  # noqa: F401
    import vlmsafe_wrappers.cli.errors  # noqa: F401
    import vlmsafe_wrappers.cli.evaluate  # noqa: F401
    import vlmsafe_wrappers.cli.report  # noqa: F401
    import vlmsafe_wrappers.cli.sweep  # noqa: F401
    import vlmsafe_wrappers.cli.train  # noqa: F401
    import vlmsafe_wrappers.evaluation.statistics  # noqa: F401
    import vlmsafe_wrappers.runner.config  # noqa: F401
    import vlmsafe_wrappers.runner.sweep  # noqa: F401
    import vlmsafe_wrappers.runner.training  # noqa: F401

    with open(results_path, "w", encoding="utf-8") as f:
        json.dump(run_cases(cases), f)


if __name__ == "__main__":
    main()
