"""Argument checks shared by the wrappers: fail early, say what was wrong and how to fix it."""

from __future__ import annotations

import math
import numbers
from collections import Counter


class UserFacingError(Exception):
    """Base of the toolkit's errors that a user can fix: the message says what was wrong and how to fix it.

    A missing or damaged state file, pretrained weights that cannot be fetched, a dead env worker,
    a bad command-line value. The ``vlmsafe`` command prints such an error as one line
    (``vlmsafe train: error: ...``) and exits 2, without a traceback; every subclass also derives
    from the built-in class it has always been (``ValueError``, ``RuntimeError``, ...), so existing
    ``except`` clauses keep catching it.

    Example:
        >>> from vlmsafe_wrappers.fileio import StateFileError
        >>> issubclass(StateFileError, UserFacingError), issubclass(StateFileError, ValueError)
        (True, True)
    """


def check_finite(value, name: str) -> float:
    """Return ``value`` as a float, or raise if it is not a finite real number (bools refused).

    Example:
        >>> check_finite(-0.5, "c")
        -0.5
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


def check_positive_finite(value, name: str) -> float:
    """Return ``value`` as a float, or raise if it is not a finite number > 0.

    Example:
        >>> check_positive_finite(25, "cost_limit")
        25.0
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return value


def check_nonnegative_finite(value, name: str) -> float:
    """Return ``value`` as a float, or raise if it is not a finite number >= 0.

    Example:
        >>> check_nonnegative_finite(0.1, "lambda_r")
        0.1
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {value!r} ({type(value).__name__})")
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"{name} must be finite and >= 0 (0 switches the term off), got {value!r}")
    return value


def check_positive_int(value, name: str) -> int:
    """Return ``value`` as an int, or raise if it is not an integer >= 1.

    Example:
        >>> check_positive_int(4, "every")
        4
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer >= 1, got {value!r} ({type(value).__name__})")
    if value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def check_seed(value, name: str = "seed") -> int:
    """Return ``value`` as an int if it is a valid Gymnasium reset seed (an integer >= 0).

    Example:
        >>> check_seed(10000)
        10000
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer >= 0, got {value!r} ({type(value).__name__})")
    if value < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def parse_seed_range(text: str, what: str) -> list[int]:
    """Reset seeds written as a range ``'START:STOP'`` (STOP excluded) or a list ``'a,b,c'``: each >= 0, none twice.

    The one reading of the flags (``--seeds``, ``--train-seeds``), config files and sweep files;
    ``what`` names the field in the ValueError ("" where argparse names the flag).

    Example:
        >>> parse_seed_range("10000:10003", "--seeds"), parse_seed_range("4,7", "--seeds")
        ([10000, 10001, 10002], [4, 7])
    """
    head = f"{what}: " if what else ""  # argparse names the flag itself
    start, sep, stop = text.partition(":")
    try:
        seeds = list(range(int(start), int(stop))) if sep else [int(s) for s in text.split(",")]
    except ValueError:
        raise ValueError(f"{head}expected a range 'START:STOP' (e.g. '0:1000') or a list 'a,b,c' of reset seeds, "
                         f"got {text!r}") from None
    if not seeds:
        raise ValueError(f"{head}expected a range 'START:STOP' with START < STOP, got {text!r}, an empty range")
    if min(seeds) < 0:
        raise ValueError(f"{head}reset seeds are integers >= 0, got {min(seeds)} in {text!r}")
    repeated = sorted(seed for seed, n in Counter(seeds).items() if n > 1)
    if repeated:
        raise ValueError(f"{head}repeats seeds {repeated} in {text!r}")
    return seeds


def info_number(value, key: str, where: str = "") -> float:
    """An info entry (``info[key]``) as a finite float; a clear error for anything else.

    Unlike ``check_finite`` it takes whatever ``float()`` takes (numpy scalars and 0-d arrays that
    VecEnvs put in infos); ``where`` is appended to the message (e.g. ``" (env 3)"``).

    Example:
        >>> import numpy as np
        >>> info_number(np.array(0.25), "cost")
        0.25
        >>> info_number(float("nan"), "cost", " (env 1)")
        Traceback (most recent call last):
        ...
        ValueError: info['cost'] must be finite, got nan (env 1)
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise TypeError(f"info[{key!r}] must be a number, got {value!r}{where}") from None
    if not math.isfinite(number):
        raise ValueError(f"info[{key!r}] must be finite, got {number!r}{where}")
    return number
