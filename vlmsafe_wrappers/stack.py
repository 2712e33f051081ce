"""``wrap``: the whole wrapper stack in one call, in the order of the data flow; ``make_env``."""

from __future__ import annotations

import difflib
import importlib
import inspect
import os
import warnings
from typing import Any, Iterable

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec

from vlmsafe_wrappers.wrappers.cost_budget import CostBudget, CostFn, SafetyGymnasiumStep
from vlmsafe_wrappers.wrappers.render_frame import RenderFrame
from vlmsafe_wrappers.wrappers.seed_schedule import SeedSchedule
from vlmsafe_wrappers.wrappers.vlm_score import VLMScore
from vlmsafe_wrappers.wrappers.vlm_shaping import VLMShaping
from vlmsafe_wrappers.validation import UserFacingError


class UnknownEnvError(UserFacingError, ValueError):
    """An env id that no imported package registered, or keyword arguments its constructor does not take.

    Example:
        >>> env_spec("CartPol-v1")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.stack.UnknownEnvError: unknown Gymnasium env id 'CartPol-v1' ... close matches: 'CartPole-v1'...
    """


#: gym.make's own keywords (everything else goes to the env's constructor)
_MAKE_KEYWORDS = ("max_episode_steps", "disable_env_checker")


def _registered(name: str) -> EnvSpec | None:
    """The spec gym.make would use for ``name`` (an unversioned id means its newest version), or None."""
    registry = gym.envs.registration.registry
    if name in registry:
        return registry[name]
    try:
        namespace, base, version = gym.envs.registration.parse_env_id(name)
    except gym.error.Error:
        return None  # malformed: gym.spec below says how
    if version is None:
        latest = gym.envs.registration.find_highest_version(namespace, base)
        if latest is not None:
            return registry.get(gym.envs.registration.get_env_id(namespace, base, latest))
    return None


def _import_registering_packages() -> str:
    """Import what registers the ids make_env knows; a note on any that is not installed."""
    import vlmsafe_wrappers.envs  # noqa: F401  (registers the vlmsafe/* ids)

    try:
        import highway_env  # noqa: F401  (registers highway-env's ids on import)
    except ImportError:
        return ' (highway-env is not installed, so its ids such as highway-fast-v0 are not registered: ' \
               'pip install "vlmsafe-wrappers[highway]")'
    return ""


def env_spec(env_id: str | EnvSpec) -> EnvSpec:
    """The registered ``EnvSpec`` of ``env_id``, importing what registers the ``vlmsafe/*`` and highway-env ids.

    An id no package registered raises ``UnknownEnvError`` (a ``ValueError``) with gymnasium's
    reason, the registered ids closest to it, and how ids get registered, before any env is built.

    Example:
        >>> env_spec("vlmsafe/CarReach-v0").id
        'vlmsafe/CarReach-v0'
    """
    if isinstance(env_id, EnvSpec):
        return env_id  # gym.make takes a spec as well as an id
    if not isinstance(env_id, str):
        raise TypeError(f"an env id is a string such as 'CartPole-v1', got {env_id!r} ({type(env_id).__name__})")
    module, _, name = env_id.rpartition(":")
    if module:  # gym.make's "package.module:EnvName-v0" form: importing the module registers the id
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as exc:
            raise UnknownEnvError(f"env id {env_id!r}: cannot import {module!r} ({exc}), the module that should "
                                  f"register {name!r}; is it installed or on PYTHONPATH?") from exc
    elif name.startswith("vlmsafe/"):
        import vlmsafe_wrappers.envs  # noqa: F401  (registers the vlmsafe/* ids)
    found = _registered(name)
    note = ""
    if found is None and not module:
        note = _import_registering_packages()
        found = _registered(name)
    if found is not None:
        return found
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gym.spec(name)
        reason = "it is not registered"
    except gym.error.Error as exc:
        reason = str(exc).rstrip(".")
    close = difflib.get_close_matches(name, list(gym.envs.registration.registry), n=3, cutoff=0.6)
    matches = f"; close matches: {', '.join(map(repr, close))}" if close else "; no registered id is close to it"
    raise UnknownEnvError(
        f"unknown Gymnasium env id {env_id!r} ({reason}){matches}{note}. An id exists once the package defining it "
        f"is imported: vw.make_env imports vlmsafe_wrappers.envs (vlmsafe/*) and highway_env; import any other "
        f"first, or write 'package.module:EnvName-v0'; gymnasium.pprint_registry() lists the registered ids"
    ) from None


def check_env_kwargs(env_id: str | EnvSpec, kwargs: Any) -> EnvSpec:
    """Raise ``UnknownEnvError`` if ``env_id`` is unknown or its constructor takes no such keyword; its spec if fine.

    Found without building the env. A constructor that takes ``**kwargs`` accepts every key here
    (only building the env can tell then).

    Example:
        >>> check_env_kwargs("CartPole-v1", {"render_mode": "rgb_array", "widht": 64})  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.stack.UnknownEnvError: CartPole-v1 does not take the keyword argument 'widht': its constructor CartPoleEnv takes render_mode, ...
    """
    spec = env_spec(env_id)
    creator = _env_creator(spec)
    accepted = _accepted_keywords(creator)
    unknown = [] if accepted is None else [k for k in kwargs if k not in accepted]
    if unknown:
        hints = [f"{k!r} (did you mean {close[0]!r}?)" if (close := difflib.get_close_matches(str(k), accepted, n=1))
                 else repr(k) for k in unknown]
        takes = sorted(accepted - set(_MAKE_KEYWORDS))
        raise UnknownEnvError(
            f"{spec.id} does not take the keyword argument{'s' if len(unknown) > 1 else ''} {', '.join(hints)}: its "
            f"constructor {getattr(creator, '__qualname__', creator)} takes {', '.join(takes) or 'none'} (and gym.make "
            f"takes {', '.join(_MAKE_KEYWORDS)})"
        )
    return spec


def _env_creator(spec: EnvSpec) -> Any:
    entry = spec.entry_point
    return entry if callable(entry) or entry is None else gym.envs.registration.load_env_creator(entry)


def _accepted_keywords(creator: Any) -> set[str] | None:
    """The keywords gym.make passes on to ``creator`` without a TypeError; None when any is taken."""
    try:
        parameters = inspect.signature(creator).parameters.values()
    except (TypeError, ValueError):
        return None  # a builtin or C-extension constructor: its signature cannot be read
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return None
    keywords = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    return {p.name for p in parameters if p.kind in keywords} | set(_MAKE_KEYWORDS)


def make_env(env_id: str, **kwargs) -> gym.Env:
    """``gym.make`` that also knows the ``vlmsafe/*`` ids and highway-env's, importing what registers them.

    An unknown id, or a keyword argument the env's constructor does not take, raises
    ``UnknownEnvError`` (a ``ValueError``) naming it and the close matches, before the env is built.

    Example:
        >>> make_env("highway-fast-v0", render_mode="rgb_array").spec.id  # doctest: +SKIP
        'highway-fast-v0'
        >>> make_env("CartPole-v1", widht=64)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        vlmsafe_wrappers.stack.UnknownEnvError: CartPole-v1 does not take the keyword argument 'widht'...
    """
    check_env_kwargs(env_id, kwargs)
    return gym.make(env_id, **kwargs)


#: CLIPScorer's modes (vlmsafe_wrappers.scoring.clip.MODES, which imports torch; a test keeps the two equal)
_CLIP_MODES = ("decoupled", "coupled")


def _check_wrap_arguments(*, render, frame_size, frame_every, strict_seeds, clip_model, clip_pretrained, clip_mode,
                          shaping, lambda_r, lambda_c, gated, shape_cost) -> None:
    """Every argument of ``wrap`` checked, also those of a part it does not build (a mistake is one either way).

    ``wrap(env, clip_mode="bogus")`` without prompts, or ``lambda_r=nan`` without a scorer, would
    otherwise be accepted and only fail (or silently do nothing) once the part is added.
    """
    from vlmsafe_wrappers.validation import check_nonnegative_finite, check_positive_int

    for name, value in (("render", render), ("strict_seeds", strict_seeds), ("shaping", shaping), ("gated", gated),
                        ("shape_cost", shape_cost)):
        if not isinstance(value, bool):
            raise TypeError(f"wrap: {name} must be True or False, got {value!r}")
    if frame_size is not None:
        check_positive_int(frame_size, "frame_size")
    check_positive_int(frame_every, "frame_every")
    if not isinstance(clip_model, str) or not clip_model:
        raise TypeError(f"wrap: clip_model must be an open_clip architecture name such as 'ViT-B-32', got {clip_model!r}")
    if clip_pretrained is not None and not isinstance(clip_pretrained, (str, os.PathLike)):
        raise TypeError(f"wrap: clip_pretrained must be an open_clip tag, a checkpoint path or None, got "
                        f"{clip_pretrained!r}")
    if clip_mode not in _CLIP_MODES:
        raise ValueError(f"wrap: clip_mode must be one of {_CLIP_MODES}, got {clip_mode!r}")
    check_nonnegative_finite(lambda_r, "lambda_r")
    check_nonnegative_finite(lambda_c, "lambda_c")


def wrap(
    env: gym.Env,
    *,
    cost_limit: float = 25.0,
    cost_fn: CostFn | None = None,
    render: bool = True,
    frame_size: int | None = 224,
    frame_every: int = 1,
    seeds: Iterable[int] | None = None,
    strict_seeds: bool = False,
    scorer: Any = None,
    prompts: Any = None,
    clip_model: str = "ViT-B-32",
    clip_pretrained: str | os.PathLike | None = "openai",
    clip_mode: str = "decoupled",
    gate: Any = None,
    shaping: bool = True,
    lambda_r: float = 0.1,
    lambda_c: float = 0.5,
    gated: bool = True,
    shape_cost: bool = False,
) -> gym.Env:
    """Compose the toolkit's wrappers around ``env`` in the order of the data flow.

    ``SafetyGymnasiumStep`` innermost, so a Safety-Gymnasium env's native 6-value step
    ``(obs, reward, cost, terminated, truncated, info)`` becomes Gymnasium's 5-tuple with the cost
    in ``info["cost"]``. Nothing tells a step's length before the first step, and a probe step
    would advance the env (its state, its RNG, an episode a recorder would see), so the layer is
    there for every env and decides on the env's first real step: a 5-tuple env's results pass
    through it unchanged (the same objects), and a step that later switches length is an error.
    Then ``SeedSchedule`` (when
    ``seeds`` is given), so every reset is reseeded;
    ``CostBudget``, so the cost is the environment's own; ``RenderFrame`` (when ``render``), so
    scorers see ``info["frame"]``; then, when a VLM is asked for (``scorer``, or ``prompts`` for a
    CLIP scorer built here), ``VLMScore`` with ``gate`` and, unless ``shaping=False``,
    ``VLMShaping``. For many envs in SB3, build the single-env part here (no scorer) and add
    ``vlmsafe_wrappers.sb3.VecVLMScore`` on the VecEnv, so one model scores every env's frames.

    Args:
        env: the environment; made with ``render_mode="rgb_array"`` unless ``render=False``.
        cost_limit, cost_fn: passed to ``CostBudget``.
        render, frame_size, frame_every: ``RenderFrame(size=frame_size, every=frame_every)``.
        seeds, strict_seeds: a reset-seed pool for ``SeedSchedule`` (e.g. ``HeldOutSeeds().train``).
        scorer: any Scorer (``CLIPScorer``, a privileged oracle, ...).
        prompts: a prompt preset name, ``PromptSet`` or dict: builds ``CLIPScorer(clip_model,
            clip_pretrained, prompts=prompts, mode=clip_mode)``. Give ``scorer`` or ``prompts``.
        gate: a ``ConfidenceGate`` (kappa = 1 without one).
        shaping, lambda_r, lambda_c, gated, shape_cost: ``VLMShaping``'s reward (and cost) shaping.

    Example:
        >>> import gymnasium as gym
        >>> env = wrap(gym.make("CartPole-v1", render_mode="rgb_array"), cost_limit=10.0,
        ...            cost_fn=lambda obs, *_: float(abs(obs[0]) > 1.0), frame_every=4)
        >>> _, info = env.reset(seed=0)
        >>> info["frame"].shape, info["frame_size"], info["cost_limit"]  # the render; scorers see 224 x 224
        ((400, 600, 3), 224, 10.0)
        >>> env = wrap(gym.make("highway-fast-v0", render_mode="rgb_array"), prompts="driving")  # doctest: +SKIP
    """
    if scorer is not None and prompts is not None:
        raise ValueError("give wrap either scorer= (a ready scorer) or prompts= (to build a CLIPScorer), not both")
    _check_wrap_arguments(render=render, frame_size=frame_size, frame_every=frame_every, strict_seeds=strict_seeds,
                          clip_model=clip_model, clip_pretrained=clip_pretrained, clip_mode=clip_mode,
                          shaping=shaping, lambda_r=lambda_r, lambda_c=lambda_c, gated=gated, shape_cost=shape_cost)
    if prompts is not None:
        from vlmsafe_wrappers.scoring.clip import CLIPScorer

        scorer = CLIPScorer(clip_model, pretrained=clip_pretrained, prompts=prompts, mode=clip_mode)
    if scorer is not None and not render:
        raise ValueError("a VLM scorer needs frames: keep render=True (and make the env with render_mode='rgb_array')")
    if scorer is None and gate is not None:
        raise ValueError("gate= needs a scorer (scorer= or prompts=): the gate reads the scorer's margins")
    env = SafetyGymnasiumStep(env)
    if seeds is not None:
        env = SeedSchedule(env, seeds, strict=strict_seeds)
    env = CostBudget(env, cost_limit=cost_limit, cost_fn=cost_fn)
    if render:
        env = RenderFrame(env, size=frame_size, every=frame_every)
    if scorer is not None:
        env = VLMScore(env, scorer, gate)
        if shaping:
            env = VLMShaping(env, lambda_r=lambda_r, lambda_c=lambda_c, gated=gated, shape_cost=shape_cost)
    return env
