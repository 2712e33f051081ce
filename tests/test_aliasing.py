import gymnasium as gym
import pytest

from helpers_envs import ModuloScenarioEnv
from vlmsafe_wrappers import RenderFrame, find_aliases


def test_modulo_env_aliases_are_exactly_the_same_residues():
    train, evals = range(0, 25), range(10000, 10015)
    report = find_aliases(lambda: ModuloScenarioEnv(num_scenarios=10), train, evals)
    expected = sorted((t, e) for e in evals for t in train if t % 10 == e % 10)
    assert sorted(report.pairs) == expected
    assert not report.ok
    with pytest.raises(ValueError, match=r"\(train, eval\) seed pairs produce the same initial scenario"):
        report.raise_if_aliased()
    # 15 evaluation seeds over 10 scenarios: five residues are hit twice.
    assert sorted(report.eval_duplicates) == [[e, e + 10] for e in range(10000, 10005)]


def test_frames_take_part_in_the_fingerprint():
    report = find_aliases(lambda: RenderFrame(ModuloScenarioEnv(num_scenarios=10), size=16), [1, 2], [11, 13])
    assert sorted(report.pairs) == [(1, 11)]


def test_modulo_env_with_enough_scenarios_has_no_alias():
    report = find_aliases(lambda: ModuloScenarioEnv(num_scenarios=100_000), range(0, 20), range(10000, 10020))
    assert report.ok and report.pairs == [] and report.eval_duplicates == []
    report.raise_if_aliased()


def test_unseeded_env_is_reported_not_reproducible():
    with pytest.warns(UserWarning, match="not seeded"):
        report = find_aliases(lambda: ModuloScenarioEnv(seeded=False), [0, 1], [10000, 10001])
    assert not report.reproducible and not report.ok
    with pytest.raises(ValueError, match="not reproducible"):
        report.raise_if_aliased()


@pytest.mark.slow
def test_highway_env_distinct_seeds_differ_and_a_shared_seed_is_caught():
    pytest.importorskip("highway_env")
    make = lambda: RenderFrame(gym.make("highway-fast-v0", render_mode="rgb_array"), size=64)  # noqa: E731
    report = find_aliases(make, train_seeds=[0, 1, 2, 10001], eval_seeds=[10000, 10001, 10002])
    assert report.reproducible
    assert report.pairs == [(10001, 10001)]
    assert len(set(report.fingerprints.values())) == 6  # 6 distinct seeds, 6 distinct scenarios
