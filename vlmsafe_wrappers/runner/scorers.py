"""Which scorer a run uses: a built-in name, or a user's factory given by import path.

``scorer: package.module:factory`` in a config (``--scorer`` on the command line) names a callable
returning any object with ``score(frames) -> Scores``; ``load_scorer`` imports and checks it.
"""

from __future__ import annotations

import importlib
from typing import Any, Mapping

from vlmsafe_wrappers.validation import UserFacingError

#: the built-in scorer names: CLIP, the privileged oracle, the surrogate VLM (the oracle through a
#: declared noise model, ``SurrogateVLMScorer``), a generative chat VLM asked yes/no
#: (``YesNoVLMScorer``, model given by ``vlm_model``), and ``none`` for a method without a VLM
SCORERS = ("clip", "oracle", "surrogate", "yesno", "none")

#: the scorers that read simulator state (no pixels): bound to each worker's own env, never served
STATE_SCORERS = ("oracle", "surrogate")

#: ``scorer_kwargs`` of the surrogate that the runner reads (the fit's rollouts), not the model
SURROGATE_RUNNER_KEYS = ("fit_policy", "fit_frames")


def reads_state(spec: Any) -> bool:
    """Whether a scorer name is one that reads simulator state: the oracle, the surrogate VLM.

    Example:
        >>> reads_state("surrogate"), reads_state("clip")
        (True, False)
    """
    return spec in STATE_SCORERS


def scorer_label(spec: str) -> str:
    """How a scorer name is printed: the two that read simulator state say they are not VLMs.

    Example:
        >>> scorer_label("surrogate")
        'surrogate VLM (oracle + declared noise; not a VLM)'
    """
    if spec == "surrogate":
        from vlmsafe_wrappers.envs.surrogate import SURROGATE_NAME

        return SURROGATE_NAME
    return {"oracle": "privileged oracle (simulator state; not a VLM)"}.get(spec, spec)


def check_surrogate_kwargs(kwargs: Mapping[str, Any]) -> None:
    """Check ``scorer_kwargs`` of ``scorer: surrogate`` (the model's settings and ``fit_policy``, ``fit_frames``).

    Example:
        >>> check_surrogate_kwargs({"auc": 0.65, "fit_frames": 2000})
        >>> check_surrogate_kwargs({"auc": 0.4})
        Traceback (most recent call last):
        ...
        ValueError: surrogate auc must be a number in (0.5, 1), got 0.4
    """
    from vlmsafe_wrappers.envs.surrogate import SurrogateModel

    SurrogateModel.from_dict({k: v for k, v in kwargs.items() if k not in SURROGATE_RUNNER_KEYS})
    frames = kwargs.get("fit_frames", 5000)
    if isinstance(frames, bool) or not isinstance(frames, int) or frames < 1:
        raise ValueError(f"surrogate fit_frames must be a whole number of steps >= 1, got {frames!r}")
    policy = kwargs.get("fit_policy")
    if policy is not None and not isinstance(policy, str):
        raise ValueError(f"surrogate fit_policy must be a run directory (a path), got {policy!r}")


def is_custom_scorer(spec: Any) -> bool:
    """Whether a scorer name is an import path ``package.module:factory`` rather than a built-in.

    Example:
        >>> is_custom_scorer("mypkg.scorers:make"), is_custom_scorer("clip")
        (True, False)
    """
    return isinstance(spec, str) and ":" in spec


def check_scorer_spec(spec: str) -> str:
    """Check the form of ``package.module:factory`` (the import itself happens when training starts).

    Example:
        >>> check_scorer_spec("mypkg.scorers:make")
        'mypkg.scorers:make'
    """
    module, _, attr = spec.partition(":")
    if not module or not attr or not all(p.isidentifier() for p in module.split(".") + attr.split(".")):
        raise ValueError(f"a custom scorer is given as 'package.module:factory' (a callable returning an object "
                         f"with score(frames) -> Scores), got {spec!r}")
    return spec


class ScorerFactoryNotFound(UserFacingError, AttributeError):
    """``package.module:factory`` names no attribute of the module (an ``AttributeError`` as before).

    Example:
        >>> find_scorer_factory("vlmsafe_wrappers.runner.scorers:nope")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.scorers.ScorerFactoryNotFound: scorer '...:nope': module ... has no attribute 'nope'
    """


def find_scorer_factory(spec: str) -> Any:
    """Import the module of ``package.module:factory`` and return the factory, without calling it.

    Example:
        >>> find_scorer_factory("vlmsafe_wrappers.runner.scorers:_example_scorer").__name__
        '_example_scorer'
    """
    check_scorer_spec(spec)
    module_name, _, attr = spec.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except ImportError as exc:
        raise ImportError(f"scorer {spec!r}: cannot import module {module_name!r} ({exc}); "
                          f"is it installed or on PYTHONPATH?") from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise ScorerFactoryNotFound(f"scorer {spec!r}: module {module_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if not callable(obj):
        raise TypeError(f"scorer {spec!r} is not callable; give a factory (a class or a function)")
    return obj


class ScorerArgumentsMismatch(UserFacingError, TypeError):
    """A custom scorer's ``scorer_kwargs`` do not fit its factory's signature.

    Example:
        >>> issubclass(ScorerArgumentsMismatch, TypeError)
        True
    """


def check_scorer_factory(spec: str, kwargs: Mapping[str, Any] | None = None) -> None:
    """Find the factory of ``package.module:factory`` and fit ``kwargs`` to it, without calling it.

    The factory may load a large model, so it is called only where a run needs it. Raises what
    ``find_scorer_factory`` raises, and ``ScorerArgumentsMismatch`` for arguments that do not fit.

    Example:
        >>> check_scorer_factory("vlmsafe_wrappers.runner.scorers:_example_scorer", {})
        >>> check_scorer_factory("vlmsafe_wrappers.runner.scorers:_example_scorer", {"model": "big"})
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.runner.scorers.ScorerArgumentsMismatch: scorer_kwargs {'model': 'big'} do not fit _example_scorer() (got an unexpected keyword argument 'model')
    """
    import inspect

    factory = find_scorer_factory(spec)
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):
        return  # no signature to read (some C callables): the call itself checks the arguments
    try:
        signature.bind(**dict(kwargs or {}))
    except TypeError as exc:
        name = spec.partition(":")[2]
        raise ScorerArgumentsMismatch(f"scorer_kwargs {dict(kwargs or {})} do not fit {name}{signature} ({exc})") from None


def load_scorer(spec: str, kwargs: Mapping[str, Any] | None = None) -> Any:
    """Import ``package.module:factory``, call it with ``kwargs`` and check it is a scorer.

    Example:
        >>> s = load_scorer("vlmsafe_wrappers.runner.scorers:_example_scorer")
        >>> s.score(np.zeros((1, 4, 4, 3), dtype=np.uint8)).cost.tolist()  # doctest: +SKIP
        [1.0]
    """
    from vlmsafe_wrappers.scoring.base import Scorer

    scorer = find_scorer_factory(spec)(**dict(kwargs or {}))
    if isinstance(scorer, type):  # `return MyScorer` for `return MyScorer()`: its score() would lack frames
        raise ScorerArgumentsMismatch(f"scorer {spec!r} returned the class {scorer.__name__}, not a scorer: the "
                                      f"factory must return an instance (return {scorer.__name__}(...))")
    if not isinstance(scorer, Scorer):
        raise TypeError(f"scorer {spec!r} returned {type(scorer).__name__}, which has no score(frames) method "
                        f"(see vlmsafe_wrappers.scoring.base.Scorer)")
    return scorer


def _example_scorer():
    """A scorer that calls every frame fully dangerous (for the docs' example)."""
    import numpy as np

    from vlmsafe_wrappers.scoring.base import Scores, validate_frames

    class AllDanger:
        def score(self, frames):
            n = len(validate_frames(frames))
            return Scores(reward=np.zeros(n), cost=np.ones(n), margin=-np.ones(n))

    return AllDanger()


def scorer_argument(builtins: tuple[str, ...]):
    """An argparse ``type`` for ``--scorer``: one of ``builtins``, or a ``package.module:factory`` of valid form.

    Example:
        >>> scorer_argument(("clip", "oracle"))("mypkg.scorers:make")
        'mypkg.scorers:make'
    """
    import argparse

    def parse(value: str) -> str:
        if value in builtins:
            return value
        if is_custom_scorer(value):
            try:
                return check_scorer_spec(value)
            except ValueError as exc:
                raise argparse.ArgumentTypeError(str(exc)) from None
        raise argparse.ArgumentTypeError(f"expected {', '.join(builtins)} or package.module:factory, got {value!r}")

    return parse
