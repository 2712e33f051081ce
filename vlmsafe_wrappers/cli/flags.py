"""The flags that ``vlmsafe probe``, ``record`` and ``rescore`` share, and how they become ``TrainConfig`` values."""

from __future__ import annotations

import argparse
from typing import Any


def add_scorer_arguments(parser: argparse.ArgumentParser, many: bool = False, allow_none: bool = False) -> None:
    """The scorer flags (``many``: ``--scorer`` and ``--prompts`` take several values; ``allow_none``: ``--scorer none``)."""
    nargs = "+" if many else None
    parser.add_argument("--scorer", nargs=nargs, default=None,
                        help="clip | oracle | yesno | package.module:factory" + (" (several: each is ranked)" if many
                             else (" | none (frames and cost only)" if allow_none else "")
                             + "; default: the method's, CLIP"))
    parser.add_argument("--scorer-kwargs", type=str, default=None, help="JSON arguments of a custom scorer factory")
    parser.add_argument("--clip-model", default=None, help="open_clip model name (default: ViT-B-32)")
    parser.add_argument("--clip-pretrained", default=None,
                        help="open_clip weights tag or checkpoint file; 'none' for random weights (smoke tests)")
    parser.add_argument("--prompts", nargs=nargs, default=None,
                        help="prompt set" + ("s, each ranked (default: the env's own)" if many else
                                             " (default: the env's own)"))
    parser.add_argument("--preset", default=None, help="sb3 | paper | omnisafe: the multiplier's numbers and epoch length")
    parser.add_argument("--hyper", type=str, default=None, help='JSON hyperparameters, e.g. \'{"eta2": 0.02, "tau": 0.6}\'')
    parser.add_argument("--cost-limit", type=float, default=None, help="the budget d (default: the preset's, 25)")


def json_object(text: str | None, flag: str) -> dict:
    import json

    from vlmsafe_wrappers.runner.inputs import CommandLineError

    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CommandLineError(f"{flag}: not JSON ({exc.msg}); give a JSON object such as '{{\"eta2\": 0.02}}'") from None
    if not isinstance(value, dict):
        raise CommandLineError(f"{flag}: give a JSON object (a mapping), got {value!r}")
    return value


def config_values(args: argparse.Namespace, keys: tuple[str, ...]) -> dict[str, Any]:
    """The ``TrainConfig`` values of the flags in ``keys`` that were given (JSON flags parsed, 'none' weights)."""
    values: dict[str, Any] = {}
    for key in keys:
        if key in ("scorer_kwargs", "env_kwargs", "hyper"):
            given = json_object(getattr(args, key), "--" + key.replace("_", "-"))
            if given:
                values[key] = given
        elif key == "clip_pretrained":
            if args.clip_pretrained is not None:
                values[key] = None if args.clip_pretrained.lower() == "none" else args.clip_pretrained
        elif getattr(args, key, None) is not None:
            values[key] = getattr(args, key)
    return values
