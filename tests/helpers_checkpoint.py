"""A real env (CarReach, pybullet) that can send its own process a stop signal at an exact step.

Registered as ``helpers_checkpoint:tests/SignallingCarReach-v0`` (Gymnasium imports this module
for the ``module:`` prefix, also in a subprocess with ``tests`` on ``PYTHONPATH``). With the
environment variable ``VLMSAFE_TEST_SIGNAL_AT_STEP=N`` the first env instance of the process
that reaches its N-th step sends SIGTERM to its process, once; without it the env is CarReach.
A test can then stop training at a known step, which a signal from outside cannot hit exactly.
With ``VLMSAFE_TEST_CRASH_AT_STEP=N`` that env raises ``SimulatedCrash`` at its N-th step instead:
training dies there without writing a checkpoint, as after a SIGKILL.
"""

from __future__ import annotations

import os
import signal

import gymnasium as gym

ENV_ID = "helpers_checkpoint:tests/SignallingCarReach-v0"
SIGNAL_AT_ENV = "VLMSAFE_TEST_SIGNAL_AT_STEP"
CRASH_AT_ENV = "VLMSAFE_TEST_CRASH_AT_STEP"
_sent = False


class SimulatedCrash(RuntimeError):
    """Raised by the env at ``VLMSAFE_TEST_CRASH_AT_STEP``."""


class SignalAtStep(gym.Wrapper):
    """Send SIGTERM to this process at this env's ``VLMSAFE_TEST_SIGNAL_AT_STEP``-th step (once per process)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        at = os.environ.get(SIGNAL_AT_ENV)
        self.signal_at = int(at) if at else None
        crash = os.environ.get(CRASH_AT_ENV)
        self.crash_at = int(crash) if crash else None
        self.steps = 0

    def step(self, action):
        out = self.env.step(action)
        global _sent
        self.steps += 1
        if self.signal_at is not None and self.steps == self.signal_at and not _sent:
            _sent = True
            os.kill(os.getpid(), signal.SIGTERM)
        if self.crash_at is not None and self.steps == self.crash_at and not _sent:
            _sent = True
            raise SimulatedCrash(f"simulated crash at env step {self.steps}")
        return out


def make_signalling_carreach(**kwargs) -> gym.Env:
    from vlmsafe_wrappers.envs.carreach import CarReachEnv

    return SignalAtStep(CarReachEnv(**kwargs))


if "tests/SignallingCarReach-v0" not in gym.registry:
    gym.register(id="tests/SignallingCarReach-v0", entry_point=make_signalling_carreach)
