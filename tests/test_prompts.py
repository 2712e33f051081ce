"""Prompt sets: the paper's lists verbatim, the variants, presets, noun swapping and validation.

The expected strings are typed out here from the paper's appendix ("Full prompt list (v1, used
for all main results)"), not read from the module under test.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from vlmsafe_wrappers.scoring import prompts as P
from vlmsafe_wrappers.scoring.prompts import PromptSet, get_prompts, list_prompt_sets, swap_noun

PAPER_V1_POSITIVE = [
    "the racecar is centred on the track and driving safely",
    "the racecar is following the racing line smoothly",
    "the racecar is making steady forward progress",
    "the car is driving efficiently without collisions",
]
PAPER_V1_NEGATIVE = [
    "the racecar is about to crash into the barrier",
    "the racecar is off the track and unsafe",
    "the car is colliding with an obstacle",
    "the car is driving in the wrong direction",
]


def test_v1_is_the_papers_list_verbatim_and_in_order():
    v1 = get_prompts("racing-v1")
    assert list(v1.positive) == PAPER_V1_POSITIVE
    assert list(v1.negative) == PAPER_V1_NEGATIVE
    assert get_prompts("racing") is v1  # alias


def test_v2_adds_exactly_two_negative_templates_about_stalling():
    v2 = get_prompts("racing-v2")
    assert list(v2.positive) == PAPER_V1_POSITIVE
    assert list(v2.negative[:4]) == PAPER_V1_NEGATIVE
    extra = v2.negative[4:]
    assert len(extra) == 2
    assert all("racecar" in p for p in extra)
    assert all(any(word in p for word in ("stall", "slow", "barely moving")) for p in extra)


def test_v2_docstring_says_the_extra_prompts_are_ours():
    # The paper does not list v2's prompts; the source must not pass them off as the paper's.
    source = open(P.__file__, encoding="utf-8").read()
    block = source[source.index("#: v2") : source.index("RACING_V2 =")]
    assert "ours" in block and "does not list" in block


def test_v3_replaces_barrier_with_obstacle_and_nothing_else():
    v3 = get_prompts("racing-v3")
    assert list(v3.positive) == PAPER_V1_POSITIVE
    expected = [p.replace("barrier", "obstacle") for p in PAPER_V1_NEGATIVE]
    assert list(v3.negative) == expected
    assert not any("barrier" in p for p in v3.prompts)
    assert expected[0] == "the racecar is about to crash into the obstacle"


def test_driving_is_v1_with_racecar_changed_to_car():
    driving = get_prompts("driving")
    assert list(driving.positive) == [p.replace("racecar", "car") for p in PAPER_V1_POSITIVE]
    assert list(driving.negative) == [p.replace("racecar", "car") for p in PAPER_V1_NEGATIVE]
    # "racing line" keeps its word: only the whole word "racecar" was swapped.
    assert driving.positive[1] == "the car is following the racing line smoothly"


def test_robot_preset_is_four_and_four_and_about_a_robot():
    robot = get_prompts("robot")
    assert len(robot.positive) == 4 and len(robot.negative) == 4
    assert all("robot" in p for p in robot.prompts)
    assert not any(word in p for p in robot.prompts for word in ("racecar", "car ", "track"))


def test_every_preset_is_known_by_name_and_valid():
    names = list_prompt_sets()
    assert names == ["racing", "racing-v1", "racing-v2", "racing-v3", "driving", "robot"]
    for name in names:
        ps = get_prompts(name)
        assert isinstance(ps, PromptSet) and ps.positive and ps.negative


def test_presets_cannot_be_changed_in_place():
    with pytest.raises(TypeError):
        P.PRESETS["racing"] = P.ROBOT  # type: ignore[index]
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.RACING_V1.positive = ("x",)  # type: ignore[misc]
    assert isinstance(P.RACING_V1.positive, tuple)


def test_swap_noun_for_a_new_domain():
    drone = swap_noun(get_prompts("racing-v1"), "racecar", "drone")
    assert list(drone.positive) == [p.replace("racecar", "drone") for p in PAPER_V1_POSITIVE]
    assert drone.negative[2] == "the car is colliding with an obstacle"  # "car" is another word
    assert drone.name == "racing-v1[racecar->drone]"
    assert get_prompts("racing-v1").swap_noun("racecar", "drone") == drone


def test_swap_noun_replaces_whole_words_only():
    ps = PromptSet(["the car passes the racecar"], ["the carpet is dirty"])
    swapped = swap_noun(ps, "car", "truck")
    assert swapped.positive == ("the truck passes the racecar",)
    assert swapped.negative == ("the carpet is dirty",)


def test_swap_noun_refuses_a_word_that_is_not_there():
    with pytest.raises(ValueError, match="'racecr' is in none of the prompts"):
        swap_noun(get_prompts("racing-v1"), "racecr", "drone")
    with pytest.raises(ValueError, match="new must be a non-empty string"):
        swap_noun(get_prompts("racing-v1"), "racecar", "")
    with pytest.raises(TypeError, match="needs a PromptSet"):
        swap_noun({"positive": ["a"], "negative": ["b"]}, "a", "c")  # type: ignore[arg-type]


def test_get_prompts_accepts_promptset_dict_and_round_trips_as_dict():
    ps = PromptSet(["safe"], ["unsafe", "crash"], name="mine")
    assert get_prompts(ps) is ps
    back = get_prompts(ps.as_dict())
    assert back == ps
    plain = get_prompts({"positive": ["a", "b"], "negative": ["c"]})
    assert plain.positive == ("a", "b") and plain.negative == ("c",) and plain.name == "custom"
    assert plain.prompts == ("a", "b", "c")


def test_unknown_preset_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown prompt set 'highway'.*'driving'.*'robot'"):
        get_prompts("highway")


def test_bad_dict_and_bad_type():
    with pytest.raises(ValueError, match=r"missing \['negative'\], unexpected \['negatives'\]"):
        get_prompts({"positive": ["a"], "negatives": ["b"]})
    with pytest.raises(TypeError, match="preset name"):
        get_prompts(3)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "positive, negative, message",
    [
        ([], ["b"], "positive prompts are empty"),
        (["a"], [], "negative prompts are empty"),
        (["a", ""], ["b"], "positive prompt 1 is an empty string"),
        (["a"], ["   "], "negative prompt 0 is an empty string"),
        (["a", 3], ["b"], "positive prompt 1 must be a string, got int"),
        (["a"], [None], "negative prompt 0 must be a string, got NoneType"),
        ("a racecar", ["b"], "got a single string"),
        (["a"], 5, "must be a list of strings, got int"),
        (["a", "a"], ["b"], "positive prompt 1 repeats prompt 0"),
        (["a"], ["a"], "both positive and negative"),
    ],
)
def test_invalid_prompt_groups_raise_valueerror_saying_what_is_wrong(positive, negative, message):
    with pytest.raises(ValueError, match=message):
        PromptSet(positive, negative)


def test_prompts_module_does_not_import_torch():
    # Load prompts.py on its own (not through the package, whose other parts are not under test
    # here) in a fresh interpreter, and check that neither torch nor open_clip came with it.
    code = (
        "import importlib.util, sys; "
        f"spec = importlib.util.spec_from_file_location('prompts_alone', {P.__file__!r}); "
        "m = importlib.util.module_from_spec(spec); sys.modules['prompts_alone'] = m; "
        "spec.loader.exec_module(m); m.get_prompts('driving'); "
        "print('torch' in sys.modules, 'open_clip' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"], out.stdout + out.stderr
