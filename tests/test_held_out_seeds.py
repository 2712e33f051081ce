import pytest

from vlmsafe_wrappers import DEFAULT_EVAL_SEEDS, HeldOutSeeds, SeedSchedule
from helpers_envs import ScriptedCostEnv


def test_defaults_follow_the_paper():
    seeds = HeldOutSeeds()
    assert seeds.eval == tuple(range(10000, 10020)) == DEFAULT_EVAL_SEEDS
    assert not set(seeds.train) & set(seeds.eval)
    seeds.check()


def test_overlap_raises_listing_the_seeds():
    # Refused when the pools are made, not only at check(): overlapping held-out pools are never right.
    with pytest.raises(ValueError, match=r"overlap on \[10000, 10001, 10002, 10003, 10004\]"):
        HeldOutSeeds(train=range(0, 10005), eval=range(10000, 10020))
    with pytest.raises(ValueError, match=r"overlap on \[2\] \(1 in all\); make them disjoint"):
        HeldOutSeeds(train=[0, 1, 2], eval=[2, 3])
    assert HeldOutSeeds(train=[0, 1, 2], eval=[3, 4]).overlap() == []


def test_modulo_aliasing_is_caught():
    # MetaDrive-style: 1000 scenarios, training seeds 0..99, so 10000..10019 map onto scenarios 0..19.
    seeds = HeldOutSeeds(train=range(0, 100), eval=range(10000, 10020), num_scenarios=1000)
    expected = {e: e % 1000 for e in range(10000, 10020)}  # the training seed with the same scenario
    assert seeds.aliased() == expected
    with pytest.raises(ValueError, match=r"20 evaluation seeds alias .*\[10000->0 \(scenario 0\)"):
        seeds.check()


def test_partial_aliasing_lists_only_the_offenders():
    seeds = HeldOutSeeds(train=range(0, 5), eval=[103, 104, 105, 106], num_scenarios=100)
    assert seeds.aliased() == {103: 3, 104: 4}
    with pytest.raises(ValueError, match=r"2 evaluation seeds .*103->3.*104->4"):
        seeds.check()


def test_disjoint_scenarios_pass():
    HeldOutSeeds(train=range(0, 500), eval=range(10500, 10520), num_scenarios=1000).check()


def test_save_load_keeps_everything(tmp_path):
    seeds = HeldOutSeeds(train=[5, 1, 9], eval=[10001, 10000], num_scenarios=77)
    seeds.save(tmp_path / "seeds.json")
    loaded = HeldOutSeeds.load(tmp_path / "seeds.json")
    assert loaded == seeds
    assert loaded.train == (5, 1, 9) and loaded.eval == (10001, 10000) and loaded.num_scenarios == 77


def test_env_helpers_are_strict_schedules():
    seeds = HeldOutSeeds(train=[1, 2], eval=[10000])
    train_env = seeds.train_env(ScriptedCostEnv())
    assert isinstance(train_env, SeedSchedule) and train_env.strict
    assert [train_env.reset()[1]["reset_seed"] for _ in range(3)] == [1, 2, 1]
    with pytest.raises(ValueError, match="outside"):
        train_env.reset(seed=10000)  # an evaluation seed cannot leak into training
    eval_env = seeds.eval_env(ScriptedCostEnv())
    assert eval_env.reset()[1]["reset_seed"] == 10000
    with pytest.raises(RuntimeError):
        eval_env.reset()
    with pytest.raises(ValueError, match="overlap"):
        HeldOutSeeds(train=[1], eval=[1])


@pytest.mark.parametrize("kwargs, error, match", [
    ({"train": []}, ValueError, "train seed pool is empty"),
    ({"eval": [1, 1]}, ValueError, r"eval seed pool repeats seeds \[1\]"),
    ({"eval": [-1]}, ValueError, "integer >= 0"),
    ({"train": ["3"]}, TypeError, "integer >= 0"),
    ({"num_scenarios": 0}, ValueError, "num_scenarios"),
])
def test_bad_inputs_raise(kwargs, error, match):
    with pytest.raises(error, match=match):
        HeldOutSeeds(**kwargs)


def test_from_dict_names_missing_keys():
    with pytest.raises(ValueError, match=r"lacks \['eval'\]"):
        HeldOutSeeds.from_dict({"train": [1]})
