"""The toolkit's own cost per env step, outside rendering and the model (issue 13's benchmark).

PPO on 4 x CartPole-v1 (DummyVecEnv, rgb_array), three stacks trained side by side in one run:

* ``render only``: each env renders a frame every step and does nothing else with it (the floor);
* ``vw.wrap``: the full stack (CostBudget, RenderFrame, VLMScore, VLMShaping) with a scorer that
  returns constants: it reads no pixels, so it takes frames of any size (``resizes_frames``);
* ``vw.wrap, OpenCV frames``: the same stack with a constant scorer that asks for model-sized
  frames, so every frame is resized per env with OpenCV INTER_AREA (400 x 600 -> 224 x 224), which
  is what every stack paid before RenderFrame deferred the resize (the "before" figure).

The overhead is (stack's seconds per env step) - (render only's), in ms, measured as this
process's CPU time (``time.process_time``): on a machine shared with other jobs, wall time
stretches with their load, CPU time much less; wall-clock figures are printed too. The three run in a
rotated order in each repeat, so drift in machine load lands on all of them; every repeat is
printed, and the median. Target: <= 0.15 ms per env step for ``vw.wrap``.

CartPole's pygame render costs ~2.5 ms and varies by ~0.1-0.3 ms from one PPO run to the next, so
the PPO figure is a small difference of two noisy numbers. The second table isolates the toolkit:
the same three stacks over CartPole whose ``render()`` hands back one fixed 400 x 600 frame (no
drawing), stepped by a DummyVecEnv with seeded random actions, without PPO. Its overhead is the
toolkit's own work (and DummyVecEnv's deepcopy of the info keys it adds) with nothing else left to
vary.

Run:  .venv/bin/python benchmarks/bench_overhead.py [--quick] [--repeats 3] [--steps 4096]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
import warnings

import gymnasium as gym
import numpy as np

# pygame (CartPole's renderer) prints an error on every env without one, on a headless machine.
os.environ.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="bench-xdg-"))

TARGET_MS = 0.15
N_ENVS = 4


class ConstantScorer:
    """Constant scores, no model: what is left is the toolkit's own work."""

    resizes_frames = True  # it reads no pixels, so any frame size will do

    def __init__(self) -> None:
        from vlmsafe_wrappers.scoring import Scores

        self.scores = Scores(reward=[0.5], cost=[0.25], margin=[0.0])

    def score(self, frames: np.ndarray):
        return self.scores if len(frames) == 1 else self.scores[[0] * len(frames)]


class ConstantScorerOnModelSizedFrames(ConstantScorer):
    """The same constants, for a scorer that needs (224, 224) frames made by OpenCV."""

    resizes_frames = False


class RenderOnly(gym.Wrapper):
    """Renders a frame on reset and every step and throws it away: rendering and nothing else."""

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self.env.render()
        return out

    def step(self, action):
        out = self.env.step(action)
        self.env.render()
        return out


def cartpole_cost(obs, *_):
    return float(abs(obs[0]) > 1.0)


class EnvClock(gym.Wrapper):
    """Adds the wall time of the env's own step/reset/render (CartPole and gym.make's wrappers) to ``clock``."""

    def __init__(self, env: gym.Env, clock: list[float]) -> None:
        super().__init__(env)
        self.clock = clock

    def _timed(self, fn, *args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            self.clock[0] += time.perf_counter() - start

    def step(self, action):
        return self._timed(self.env.step, action)

    def reset(self, **kwargs):
        return self._timed(self.env.reset, **kwargs)

    def render(self):
        return self._timed(self.env.render)


def timed_vec_env(venv, clock: list[float]):
    """``venv`` with the wall time of its step_wait/reset added to ``clock``."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class VecClock(VecEnvWrapper):
        def reset(self):
            start = time.perf_counter()
            out = self.venv.reset()
            clock[0] += time.perf_counter() - start
            return out

        def step_wait(self):
            start = time.perf_counter()
            out = self.venv.step_wait()
            clock[0] += time.perf_counter() - start
            return out

    return VecClock(venv)


_CANNED = np.full((400, 600, 3), 255, dtype=np.uint8)  # CartPole's white background: not a black frame


class CannedRender(gym.Wrapper):
    """CartPole whose render() returns one fixed 400 x 600 frame: a render that costs nothing."""

    def render(self):
        return _CANNED


def make_factory(kind: str, env_clock: list[float] | None = None, canned: bool = False):
    """A factory of CartPole under ``kind``'s stack; ``canned``: render() hands back a fixed frame."""
    import vlmsafe_wrappers as vw

    def make():
        env = gym.make("CartPole-v1", render_mode="rgb_array")
        if canned:
            env = CannedRender(env)
        if env_clock is not None:
            env = EnvClock(env, env_clock)
        if kind == "render only":
            return RenderOnly(env)
        scorer = ConstantScorer() if kind == "vw.wrap" else ConstantScorerOnModelSizedFrames()
        return vw.wrap(env, cost_limit=25.0, cost_fn=cartpole_cost, scorer=scorer, frame_size=224)

    return make


def isolated_ms_per_env_step(kind: str, steps: int, seed: int) -> float:
    """CPU ms of this process per env step of a DummyVecEnv stepping the stack on canned frames."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    venv = DummyVecEnv([make_factory(kind, canned=True) for _ in range(N_ENVS)])
    venv.seed(seed)
    venv.reset()
    actions = np.random.default_rng(seed).integers(0, 2, size=(steps, N_ENVS))
    cpu = time.process_time()
    for action in actions:
        venv.step(action)
    cpu = time.process_time() - cpu
    venv.close()
    return 1e3 * cpu / (steps * N_ENVS)


def seconds_per_env_step(kind: str, steps: int, seed: int) -> tuple[float, float, float]:
    """(CPU seconds, wall seconds, in-run wrapper seconds) per env step of PPO's learn().

    The third is measured inside the run: the vector env's step/reset time minus the env's own
    (CartPole's step, reset and render), i.e. what the wrappers and DummyVecEnv add, with
    rendering's and PPO's variance left out.
    """
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    env_clock, vec_clock = [0.0], [0.0]
    venv = timed_vec_env(DummyVecEnv([make_factory(kind, env_clock) for _ in range(N_ENVS)]), vec_clock)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=128, n_epochs=4, seed=seed, device="cpu", verbose=0)
    env_clock[0] = vec_clock[0] = 0.0  # PPO's constructor reset the envs
    cpu, wall = time.process_time(), time.perf_counter()
    model.learn(steps)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    venv.close()
    n = model.num_timesteps
    return cpu / n, wall / n, (vec_clock[0] - env_clock[0]) / n


KINDS = ("render only", "vw.wrap", "vw.wrap, OpenCV frames")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="1024 steps per stack and repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--steps", type=int, default=None, help="env steps per stack and repeat (default 4096)")
    args = parser.parse_args(argv)
    steps = args.steps or (1024 if args.quick else 4096)
    warnings.filterwarnings("ignore")
    import torch

    torch.set_num_threads(1)  # the MLP is tiny; threads would only add noise
    print(f"PPO, {N_ENVS} x CartPole-v1, DummyVecEnv, {steps} env steps per stack per repeat; "
          f"ms per env step (CPU time of this process; wall time in brackets)")
    print(f"{'repeat':>6} | " + " | ".join(f"{k:>26}" for k in KINDS)
          + " | overhead wrap | overhead OpenCV | in-run wrap | in-run OpenCV")
    rows = []
    for rep in range(args.repeats):
        order = KINDS[rep % 3:] + KINDS[: rep % 3]
        times = {kind: tuple(1e3 * t for t in seconds_per_env_step(kind, steps, seed=rep)) for kind in order}
        over = times["vw.wrap"][0] - times["render only"][0]
        over_cv = times["vw.wrap, OpenCV frames"][0] - times["render only"][0]
        inrun = times["vw.wrap"][2] - times["render only"][2]
        inrun_cv = times["vw.wrap, OpenCV frames"][2] - times["render only"][2]
        rows.append((over, over_cv, inrun, inrun_cv))
        cells = " | ".join(f"{times[k][0]:>15.3f} ({times[k][1]:>7.3f})" for k in KINDS)
        print(f"{rep:>6} | {cells} | {over:>13.3f} | {over_cv:>15.3f} | {inrun:>11.3f} | {inrun_cv:>13.3f}", flush=True)
    med, med_cv, med_in, med_in_cv = (statistics.median(r[i] for r in rows) for i in range(4))
    print(f"median overhead (CPU time): vw.wrap {med:.3f} ms per env step (target <= {TARGET_MS}): "
          f"{'met' if med <= TARGET_MS else 'missed'}; with per-env OpenCV frames (before) {med_cv:.3f} ms")
    print(f"median in-run overhead (wrapper time inside the same PPO runs, wall): vw.wrap {med_in:.3f} ms "
          f"(target <= {TARGET_MS}): {'met' if med_in <= TARGET_MS else 'missed'}; OpenCV frames {med_in_cv:.3f} ms")

    iso_steps = steps
    print(f"\nisolated: the same stacks on canned 400 x 600 frames (no drawing), DummyVecEnv, "
          f"{iso_steps} vector steps of seeded random actions, no PPO; CPU ms per env step")
    print(f"{'repeat':>6} | " + " | ".join(f"{k:>22}" for k in KINDS) + " | overhead wrap | overhead OpenCV")
    iso_rows = []
    for rep in range(args.repeats):
        order = KINDS[rep % 3:] + KINDS[: rep % 3]
        times = {kind: isolated_ms_per_env_step(kind, iso_steps, seed=rep) for kind in order}
        over = times["vw.wrap"] - times["render only"]
        over_cv = times["vw.wrap, OpenCV frames"] - times["render only"]
        iso_rows.append((over, over_cv))
        print(f"{rep:>6} | " + " | ".join(f"{times[k]:>22.4f}" for k in KINDS) + f" | {over:>13.4f} | {over_cv:>15.4f}",
              flush=True)
    iso = statistics.median(r[0] for r in iso_rows)
    iso_cv = statistics.median(r[1] for r in iso_rows)
    print(f"median isolated overhead: vw.wrap {iso:.4f} ms per env step (target <= {TARGET_MS}): "
          f"{'met' if iso <= TARGET_MS else 'missed'}; with per-env OpenCV frames (before) {iso_cv:.4f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
