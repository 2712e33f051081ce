"""Oracle runs render nothing (PixelFreeFrames) and train exactly as a run that renders every frame."""

import csv

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

import vlmsafe_wrappers.envs  # noqa: E402,F401  (registers vlmsafe/*)
import vlmsafe_wrappers.runner.parts as parts  # noqa: E402  (EnvFactory's home: where its names are looked up)
from vlmsafe_wrappers.runner.config import TrainConfig  # noqa: E402
from vlmsafe_wrappers.runner.training import EnvFactory, PixelFreeFrames, train  # noqa: E402
from vlmsafe_wrappers.wrappers import RenderFrame  # noqa: E402

ORACLE_RUN = dict(env="vlmsafe/CarReach-v0", scorer="oracle", timesteps=600, steps_per_epoch=200, n_steps=200,
                  frame_size=32, env_kwargs={"width": 32, "height": 32}, calibration_frames=32)


def _count_renders(monkeypatch) -> list[int]:
    calls = [0]
    base = type(gym.make("vlmsafe/CarReach-v0").unwrapped)
    original = base.render

    def counting(self, *a, **k):
        calls[0] += 1
        return original(self, *a, **k)

    monkeypatch.setattr(base, "render", counting)
    return calls


def test_the_cadence_is_render_frames_and_the_frame_a_placeholder():
    env = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array", width=32, height=32)
    free = PixelFreeFrames(env, size=32, every=3)
    rendered = RenderFrame(gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array", width=32, height=32), size=32,
                           every=3)
    for wrapper in (free, rendered):
        wrapper.reset(seed=4)
    has_frame = []
    for _ in range(7):
        a = env.action_space.sample()
        i_free, i_rendered = free.step(a)[4], rendered.step(a)[4]
        assert ("frame" in i_free) == ("frame" in i_rendered)
        has_frame.append("frame" in i_free)
        if "frame" in i_free:
            assert i_free["frame"].shape == (1, 1, 3) and not i_free["frame"].any()
            assert i_free["frame_size"] == i_rendered["frame_size"] == 32
            assert not i_free["frame"].flags.writeable
    assert has_frame == [False, False, True, False, False, True, False]


def test_an_oracle_worker_never_renders(monkeypatch):
    calls = _count_renders(monkeypatch)
    make = EnvFactory("vlmsafe/CarReach-v0", seeds=(0, 1), cost_limit=25.0, render=True, frame_size=32,
                      oracle=True, env_kwargs=(("height", 32), ("width", 32)))
    env = make()
    _, info = env.reset(seed=0)
    for _ in range(5):
        info = env.step(env.action_space.sample())[4]
    assert calls[0] == 0
    # the scores are the oracle's, read from the state, as they were with rendered frames
    assert info["vlm_cost"] == pytest.approx(env.unwrapped.oracle_danger())
    # a worker of a frame-reading scorer still renders
    EnvFactory("vlmsafe/CarReach-v0", seeds=(0,), cost_limit=25.0, render=True, frame_size=32,
               env_kwargs=(("height", 32), ("width", 32)))().reset(seed=0)
    assert calls[0] == 1


def _rows(path):
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith("time/")} for row in csv.DictReader(f)]


@pytest.mark.slow
@pytest.mark.parametrize("method", ["vlmppolag", "vlmppolag+conf"])
def test_an_oracle_run_trains_as_the_run_that_renders(tmp_path, monkeypatch, method):
    train(TrainConfig(method=method, **ORACLE_RUN), tmp_path / "free", progress_bar=False)
    monkeypatch.setattr(parts, "PixelFreeFrames", RenderFrame)  # the stack that renders every frame
    calls = _count_renders(monkeypatch)
    train(TrainConfig(method=method, **ORACLE_RUN), tmp_path / "rendered", progress_bar=False)
    assert calls[0] > 600  # the comparison run really rendered (reset frames and every step)
    free, rendered = _rows(tmp_path / "free" / "progress.csv"), _rows(tmp_path / "rendered" / "progress.csv")
    assert len(free) == 3 and free == rendered  # lambda, costs, vlm/* means, losses: the same to the last digit
    for name in ("episodes.csv", "lagrange.json"):
        assert (tmp_path / "free" / name).read_bytes() == (tmp_path / "rendered" / name).read_bytes()
    assert np.isfinite(float(free[-1]["vlm/cost_mean"]))
