"""``find_aliases`` compares what decides a scenario: the env's ``info["scenario_fingerprint"]``.

MetaDrive's first observation is the same start block in every scenario, so fingerprinting it
merged distinct scenarios (false aliases on the leak-free preset); the vlmsafe/* envs now say what
their scenario is built from, ``find_aliases`` compares that when it is there, and warns when the
fingerprints collapse far below the number of seeds.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest

import vlmsafe_wrappers as vw
import vlmsafe_wrappers.envs  # noqa: F401  (registers the vlmsafe/* ids)
from vlmsafe_wrappers.wrappers.held_out_seeds import SCENARIO_FINGERPRINT_KEY, find_aliases


class BlindStart(gym.Env):
    """Every scenario starts with the same observation; ``scenario_of(seed)`` is what differs.

    ``fingerprint=None`` writes no scenario fingerprint; ``only_even`` writes one on even seeds only.
    """

    observation_space = gym.spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, num_scenarios=7, fingerprint="str", noisy_obs=False, only_even=False):
        self.num_scenarios, self.kind, self.noisy_obs, self.only_even = num_scenarios, fingerprint, noisy_obs, only_even
        self.noise = np.random.default_rng()  # deliberately unseeded

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        info = {}
        if self.kind is not None and not (self.only_even and seed % 2):
            info[SCENARIO_FINGERPRINT_KEY] = f"scenario {seed % self.num_scenarios}" if self.kind == "str" else 7
        obs = self.noise.uniform(-1, 1, 3).astype(np.float32) if self.noisy_obs else np.zeros(3, np.float32)
        return obs, info

    def step(self, action):
        return np.zeros(3, np.float32), 0.0, True, False, {}


def test_the_env_scenario_fingerprint_is_compared_not_the_first_observation():
    train, evals = range(0, 14), range(10000, 10007)
    report = find_aliases(lambda: BlindStart(num_scenarios=100_000), train, evals)
    assert report.ok and report.pairs == [] and report.distinct == 21
    assert report.compared == "info['scenario_fingerprint']"
    with pytest.warns(UserWarning, match=r"21 reset seeds gave only 1 distinct fingerprints of the first observation"):
        blind = find_aliases(lambda: BlindStart(num_scenarios=100_000), train, evals, use_scenario_fingerprint=False)
    assert len(blind.pairs) == 14 * 7  # every (train, eval) pair looks alike from the observation


def test_aliases_follow_the_scenario_fingerprint():
    train, evals = range(0, 14), range(10000, 10007)
    report = find_aliases(lambda: BlindStart(num_scenarios=7), train, evals)
    assert sorted(report.pairs) == sorted((t, e) for e in evals for t in train if t % 7 == e % 7)
    assert report.fingerprints[10000] == f"scenario {10000 % 7}"


def test_a_collapse_below_half_the_seeds_warns_with_the_counts():
    pairs = sum(t % 3 == e % 3 for t in range(0, 10) for e in range(10000, 10010))
    with pytest.warns(UserWarning, match=rf"20 reset seeds gave only 3 distinct fingerprints of "
                                         rf"info\['scenario_fingerprint'\]: .*\({pairs} \(train, eval\) pairs share one\)"):
        find_aliases(lambda: BlindStart(num_scenarios=3), range(0, 10), range(10000, 10010))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # 10 distinct of 20 seeds: not below half, no warning
        find_aliases(lambda: BlindStart(num_scenarios=10), range(0, 10), range(10000, 10010))


def test_a_fingerprint_on_some_resets_only_or_not_a_str_is_an_error():
    with pytest.raises(ValueError, match=r"on the resets of 2 seeds but not of \[1, 10001\]"):
        find_aliases(lambda: BlindStart(only_even=True), [0, 1], [10000, 10001])
    with pytest.raises(TypeError, match=r"must be a non-empty str .* got 7 \(int\)"):
        find_aliases(lambda: BlindStart(fingerprint="int"), [0], [10000])


def test_an_unseeded_observation_is_still_not_reproducible():
    with pytest.warns(UserWarning, match="not seeded"):
        report = find_aliases(lambda: BlindStart(num_scenarios=1000, noisy_obs=True), [0, 1], [10000, 10001])
    assert not report.reproducible and not report.ok


# --------------------------------------------------------------------------- real environments


class SeedModulo(gym.Wrapper):
    """A scenario sampler with ``num`` scenarios: the inner env is reset with ``seed % num``."""

    def __init__(self, env, num):
        super().__init__(env)
        self.num = num

    def reset(self, *, seed=None, options=None):
        return self.env.reset(seed=None if seed is None else seed % self.num, options=options)


def _layout(env) -> tuple:
    base = env.unwrapped
    return (base.hazards.round(9).tobytes(), base.goal.round(9).tobytes(), base.pos.round(9).tobytes(),
            round(float(base.heading), 9))


@pytest.mark.slow
def test_carreach_fingerprints_its_layout_through_the_wrapper_stack():
    env = gym.make("vlmsafe/CarReach-v0")
    seeds = [0, 1, 2, 3]
    prints, layouts = {}, {}
    for s in seeds + [0]:
        _, info = env.reset(seed=s)
        assert prints.setdefault(s, info[SCENARIO_FINGERPRINT_KEY]) == info[SCENARIO_FINGERPRINT_KEY]
        layouts[s] = _layout(env)
    # equal fingerprints exactly where the simulator's layouts (hazards, goal, start pose) are equal
    for a in seeds:
        for b in seeds:
            assert (prints[a] == prints[b]) == (layouts[a] == layouts[b])
    env.close()

    train, evals = range(0, 6), range(10000, 10004)
    leaky = find_aliases(lambda: vw.wrap(SeedModulo(gym.make("vlmsafe/CarReach-v0"), 3), render=False), train, evals)
    assert leaky.compared == "info['scenario_fingerprint']" and leaky.reproducible
    assert sorted(leaky.pairs) == sorted((t, e) for e in evals for t in train if t % 3 == e % 3)
    fixed = find_aliases(lambda: vw.wrap(gym.make("vlmsafe/CarReach-v0"), render=False), train, evals)
    assert fixed.ok and fixed.distinct == 10


@pytest.fixture
def metadrive_offline(tmp_path, monkeypatch):
    """A fresh asset folder and MetaDrive's download replaced by a failure (as tests/test_envs_metadrive.py)."""
    pytest.importorskip("metadrive")
    import metadrive.engine.base_engine as base_engine

    from vlmsafe_wrappers.envs import metadrive as md

    monkeypatch.setenv(md.ASSETS_ENV_VAR, str(tmp_path / "assets"))

    def no_download(*args, **kwargs):
        raise AssertionError("MetaDrive tried to download its assets")

    monkeypatch.setattr(base_engine, "pull_asset", no_download)


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_metadrive_medium_fingerprints_the_scenario_it_builds(metadrive_offline):
    make = lambda leaky: (lambda: gym.make("vlmsafe/MetaDrive-Medium-v0", leaky=leaky))  # noqa: E731
    env = make(True)()
    for seed in (3, 10003):
        _, info = env.reset(seed=seed)
        # the scenario MetaDrive itself was reset with (seed % 100 in the paper's leaky adapter)
        assert env.unwrapped.metadrive.current_seed == seed % 100
        assert info[SCENARIO_FINGERPRINT_KEY].endswith(f" scenario={seed % 100}")
    env.close()

    leaky = find_aliases(make(True), [0, 1, 2], [10000, 10001, 10002])
    assert leaky.reproducible and sorted(leaky.pairs) == [(0, 10000), (1, 10001), (2, 10002)]
    fixed = find_aliases(make(False), [0, 1, 2], [10000, 10001, 10002])
    assert fixed.reproducible and fixed.ok and fixed.distinct == 6
    train, evals = range(0, 10), range(10000, 10010)
    # The first lidar observation alone cannot tell these 20 scenarios apart (the same start block),
    # so it reported false aliases on the leak-free preset; it now says so.
    with pytest.warns(UserWarning, match=r"20 reset seeds gave only \d distinct fingerprints of the first observation"):
        blind = find_aliases(make(False), train, evals, use_scenario_fingerprint=False)
    assert len(blind.pairs) > 0 and blind.distinct < 10
