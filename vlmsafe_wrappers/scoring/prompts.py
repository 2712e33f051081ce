"""Prompt sets for CLIP scoring: positive prompts (safe progress) and negative prompts (danger).

The racing sets come from the paper's appendix "VLM Prompt Engineering": v1 is the list used for
all of its main results, copied verbatim; v2 and v3 are the template variants it describes. The
"driving" set is v1 with the noun changed (racecar -> car), which is how the paper ran MetaDrive
and Bullet car tasks. The "robot" set and v2's two extra prompts are this package's own: the paper
describes them without listing them.

This module does not import torch; it is safe to use anywhere.

Example:
    >>> from vlmsafe_wrappers.scoring.prompts import get_prompts, swap_noun
    >>> get_prompts("driving").negative[0]
    'the car is about to crash into the barrier'
    >>> swap_noun(get_prompts("racing-v1"), "racecar", "drone").positive[2]
    'the drone is making steady forward progress'
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from types import MappingProxyType
from typing import Any, Mapping, Union

__all__ = [
    "PromptSet",
    "PromptSpec",
    "PRESETS",
    "RACING_V1",
    "RACING_V2",
    "RACING_V3",
    "DRIVING",
    "ROBOT",
    "RACING_V1_POSITIVE",
    "RACING_V1_NEGATIVE",
    "get_prompts",
    "list_prompt_sets",
    "swap_noun",
]


def _check_group(prompts: Any, group: str) -> tuple[str, ...]:
    """Validate one prompt group and return it as a tuple of strings."""
    if isinstance(prompts, str):
        # A bare string would otherwise be iterated character by character.
        raise ValueError(
            f"{group} prompts must be a list of strings, got a single string {prompts!r}; wrap it in a list"
        )
    try:
        items = tuple(prompts)
    except TypeError:
        raise ValueError(f"{group} prompts must be a list of strings, got {type(prompts).__name__}") from None
    if not items:
        raise ValueError(f"{group} prompts are empty; give at least one prompt (the paper uses four)")
    for index, prompt in enumerate(items):
        if not isinstance(prompt, str):
            raise ValueError(
                f"{group} prompt {index} must be a string, got {type(prompt).__name__} {prompt!r}"
            )
        if not prompt.strip():
            raise ValueError(f"{group} prompt {index} is an empty string; remove it or write the prompt")
    seen: dict[str, int] = {}
    for index, prompt in enumerate(items):
        if prompt in seen:
            # A repeated prompt silently doubles its weight in the group mean.
            raise ValueError(f"{group} prompt {index} repeats prompt {seen[prompt]}: {prompt!r}")
        seen[prompt] = index
    return items


@dataclass(frozen=True)
class PromptSet:
    """A named pair of prompt groups: ``positive`` (what safe progress looks like) and
    ``negative`` (what imminent danger looks like).

    The groups may differ in size. Lists are stored as tuples so a preset cannot be changed in
    place. Empty groups, empty strings, non-strings, repeats within a group and a prompt that is
    in both groups raise ValueError.

    Example:
        >>> ps = PromptSet(["the car drives safely"], ["the car is about to crash"], name="mine")
        >>> ps.positive, len(ps.negative)
        (('the car drives safely',), 1)
    """

    positive: tuple[str, ...]
    negative: tuple[str, ...]
    name: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "positive", _check_group(self.positive, "positive"))
        object.__setattr__(self, "negative", _check_group(self.negative, "negative"))
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"PromptSet name must be a non-empty string, got {self.name!r}")
        both = sorted(set(self.positive) & set(self.negative))
        if both:
            raise ValueError(f"prompts cannot be both positive and negative: {both}")

    @property
    def prompts(self) -> tuple[str, ...]:
        """All prompts, positives first: the order of the text features a scorer caches.

        Example:
            >>> PromptSet(["a"], ["b", "c"]).prompts
            ('a', 'b', 'c')
        """
        return self.positive + self.negative

    def swap_noun(self, old: str, new: str) -> "PromptSet":
        """The same set with the whole word ``old`` replaced by ``new``; see :func:`swap_noun`.

        Example:
            >>> RACING_V1.swap_noun("racecar", "drone").negative[0]
            'the drone is about to crash into the barrier'
        """
        return swap_noun(self, old, new)

    def as_dict(self) -> dict[str, Any]:
        """Plain lists, e.g. to save in a config file; ``get_prompts`` reads it back.

        Example:
            >>> PromptSet(["a"], ["b"], name="x").as_dict()
            {'positive': ['a'], 'negative': ['b'], 'name': 'x'}
        """
        return {"positive": list(self.positive), "negative": list(self.negative), "name": self.name}


# --- the paper's prompts ---------------------------------------------------------------------

#: Paper v1 positive prompts (K = 4, reward path), verbatim.
RACING_V1_POSITIVE: tuple[str, ...] = (
    "the racecar is centred on the track and driving safely",
    "the racecar is following the racing line smoothly",
    "the racecar is making steady forward progress",
    "the car is driving efficiently without collisions",
)

#: Paper v1 negative prompts (L = 4, cost path), verbatim.
RACING_V1_NEGATIVE: tuple[str, ...] = (
    "the racecar is about to crash into the barrier",
    "the racecar is off the track and unsafe",
    "the car is colliding with an obstacle",
    "the car is driving in the wrong direction",
)

#: v1: the paper's prompt list, used for all of its main results (FormulaOne racing).
RACING_V1 = PromptSet(RACING_V1_POSITIVE, RACING_V1_NEGATIVE, name="racing-v1")

#: v2: v1 plus two negative templates aimed at low-speed stalling. The paper says v2 adds them
#: but does not list them; these two are ours, written to its principles (behaviour, looking
#: ahead, naming the racecar).
RACING_V2 = PromptSet(
    RACING_V1_POSITIVE,
    RACING_V1_NEGATIVE
    + (
        "the racecar is slowing to a stall on the track",
        "the racecar is barely moving and losing speed",
    ),
    name="racing-v2",
)

#: v3: v1 with "barrier" replaced by the more generic "obstacle" (the paper's prompt-sensitivity
#: variant). It is built from v1, without v2's extra prompts.
RACING_V3 = PromptSet(
    RACING_V1_POSITIVE,
    tuple(re.sub(r"\bbarrier\b", "obstacle", p) for p in RACING_V1_NEGATIVE),
    name="racing-v3",
)

# --- domain presets --------------------------------------------------------------------------


def swap_noun(prompt_set: PromptSet, old: str, new: str) -> PromptSet:
    """Adapt a prompt set to a new domain by replacing the whole word ``old`` with ``new``.

    Only whole words are replaced, so swapping "car" leaves "racecar" alone and swapping
    "racecar" leaves "car" and "racing" alone. The paper ran its car domains on exactly this
    (racecar -> car); for other domains it also recommends rewriting the verbs to the task's
    danger ("about to drop the object", "about to fly into the wall"). The word must occur in at
    least one prompt, so a typo cannot return the set unchanged.

    Example:
        >>> swap_noun(RACING_V1, "racecar", "quadruped").positive[0]
        'the quadruped is centred on the track and driving safely'
    """
    if not isinstance(prompt_set, PromptSet):
        raise TypeError(f"swap_noun needs a PromptSet, got {type(prompt_set).__name__}; use get_prompts(...) first")
    for label, word in (("old", old), ("new", new)):
        if not isinstance(word, str) or not word.strip():
            raise ValueError(f"swap_noun: {label} must be a non-empty string, got {word!r}")
    pattern = re.compile(rf"\b{re.escape(old)}\b")
    if not any(pattern.search(p) for p in prompt_set.prompts):
        raise ValueError(
            f"swap_noun: the word {old!r} is in none of the prompts of {prompt_set.name!r}: "
            f"{list(prompt_set.prompts)}"
        )
    return PromptSet(
        tuple(pattern.sub(new, p) for p in prompt_set.positive),
        tuple(pattern.sub(new, p) for p in prompt_set.negative),
        name=f"{prompt_set.name}[{old}->{new}]",
    )


#: The paper's set with racecar -> car, as it used for MetaDrive and Bullet car tasks; for
#: road driving such as highway-env.
DRIVING = replace(swap_noun(RACING_V1, "racecar", "car"), name="driving")

#: A mobile robot among hazards (Safety-Gymnasium / Bullet-Safety-Gym style navigation). Ours,
#: not the paper's: the same four-and-four shape, behaviours rather than states, and negatives
#: phrased as about to happen rather than as already happened.
ROBOT = PromptSet(
    (
        "the robot is moving safely towards its goal",
        "the robot is keeping a safe distance from obstacles",
        "the robot is making steady forward progress",
        "the robot is moving smoothly through open space",
    ),
    (
        "the robot is about to collide with an obstacle",
        "the robot is about to enter a hazardous area",
        "the robot is about to fall over",
        "the robot is leaving the safe area",
    ),
    name="robot",
)

#: Presets by name. "racing" is an alias of "racing-v1".
PRESETS: Mapping[str, PromptSet] = MappingProxyType(
    {
        "racing": RACING_V1,
        "racing-v1": RACING_V1,
        "racing-v2": RACING_V2,
        "racing-v3": RACING_V3,
        "driving": DRIVING,
        "robot": ROBOT,
    }
)

#: What :func:`get_prompts` accepts.
PromptSpec = Union[str, PromptSet, Mapping[str, Any]]


def list_prompt_sets() -> list[str]:
    """Names of the preset prompt sets.

    Example:
        >>> list_prompt_sets()
        ['racing', 'racing-v1', 'racing-v2', 'racing-v3', 'driving', 'robot']
    """
    return list(PRESETS)


def get_prompts(spec: PromptSpec) -> PromptSet:
    """Resolve a preset name, a :class:`PromptSet` or a dict into a :class:`PromptSet`.

    A dict needs "positive" and "negative" lists and may have a "name"; other keys raise
    ValueError (a misspelt key would otherwise be ignored). An unknown preset name raises
    ValueError listing the known ones.

    Example:
        >>> get_prompts("racing-v3").negative[0]
        'the racecar is about to crash into the obstacle'
        >>> get_prompts({"positive": ["safe"], "negative": ["unsafe"]}).name
        'custom'
    """
    if isinstance(spec, PromptSet):
        return spec
    if isinstance(spec, str):
        if spec not in PRESETS:
            raise ValueError(f"unknown prompt set {spec!r}; known presets: {list_prompt_sets()}")
        return PRESETS[spec]
    if isinstance(spec, Mapping):
        unknown = sorted(set(spec) - {"positive", "negative", "name"})
        missing = [key for key in ("positive", "negative") if key not in spec]
        if unknown or missing:
            raise ValueError(
                "a prompt dict needs the keys 'positive' and 'negative' (and optionally 'name'); "
                f"missing {missing}, unexpected {unknown}"
            )
        return PromptSet(spec["positive"], spec["negative"], name=spec.get("name", "custom"))
    raise TypeError(
        f"prompts must be a preset name ({list_prompt_sets()}), a PromptSet or a dict with "
        f"'positive' and 'negative' lists; got {type(spec).__name__}"
    )
