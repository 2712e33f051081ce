"""A run's scorer as a description, built the same way in the run and in the node's scorer service.

``scorer_service: node`` (``vlmsafe train --scorer-service``, or a sweep's train block) makes a run
score its frames in the node's one scorer service (``vlmsafe_wrappers.scoring.service``) rather than
load a model of its own. Both paths build the scorer with ``build_described_scorer(**kwargs)`` from
``scorer_description(cfg, method)``, so the served model is the one the run would have loaded:
random CLIP weights (``clip_pretrained: null``, tests) are drawn from a fixed seed
(``RANDOM_WEIGHTS_SEED``) in a forked torch RNG in either path, which leaves the caller's RNG as it was.

Runs whose descriptions are equal share a service: the description holds what decides the
scores (model, weights, prompts, scoring mode, device) and nothing of the run (env, seed, method
hyperparameters but VLM-RM's alpha), so every trial of a sweep over seeds and methods shares one.

Example:
    >>> from vlmsafe_wrappers.runner.config import TrainConfig
    >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", clip_pretrained=None)
    >>> scorer_description(cfg, cfg.get_method())["kwargs"]["model"]
    'ViT-B-32'
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, Iterator

from vlmsafe_wrappers.runner.methods import Method
from vlmsafe_wrappers.runner.scorers import is_custom_scorer, load_scorer

#: the values of ``TrainConfig.scorer_service``: "own" (the run loads its scorer), "node" (the node's service)
SCORER_SERVICE_MODES = ("own", "node")

#: the seed of random CLIP weights (``clip_pretrained: null``), the same in a run and in its service
RANDOM_WEIGHTS_SEED = 0

_FACTORY = "vlmsafe_wrappers.runner.scorer_service:build_described_scorer"


def scorer_description(cfg: Any, method: Method) -> dict[str, Any]:
    """The JSON description of ``cfg``'s scorer: ``{"factory": ..., "kwargs": {...}}`` (see the module docstring).

    Raises ValueError for a scorer no service can hold: the privileged oracle reads the state of
    its own env, and "none" is no scorer.

    Example:
        >>> from vlmsafe_wrappers.runner.config import TrainConfig
        >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", clip_pretrained=None)
        >>> sorted(scorer_description(cfg, cfg.get_method())["kwargs"])
        ['device', 'kind', 'mode', 'model', 'pretrained', 'prompts']
    """
    kind = cfg.resolved_scorer()
    if kind == "clip":
        kwargs: dict[str, Any] = {"kind": "clip", "model": cfg.clip_model, "pretrained": cfg.clip_pretrained,
                                  "prompts": cfg.prompts, "mode": method.scoring, "device": cfg.clip_device}
        if method.scoring == "vlm-rm":
            kwargs["vlmrm_alpha"] = method.hyper["vlmrm_alpha"]
    elif kind == "yesno":
        kwargs = {"kind": "yesno", "model": cfg.vlm_model, "prompts": cfg.prompts, "device": cfg.clip_device,
                  "dtype": cfg.vlm_dtype}
    elif is_custom_scorer(kind):
        kwargs = {"kind": "custom", "factory": kind, "factory_kwargs": dict(cfg.scorer_kwargs)}
    else:
        raise ValueError(f"scorer_service 'node' serves a VLM to the runs of a node; scorer {kind!r} "
                         + ("reads the state of each worker's own env, so it cannot be shared"
                            if kind == "oracle" else "is no model") + ": use scorer_service 'own'")
    if kwargs.get("pretrained") is not None:
        kwargs["pretrained"] = str(kwargs["pretrained"])
    return {"factory": _FACTORY, "kwargs": kwargs}


def build_described_scorer(kind: str, **kwargs: Any) -> Any:
    """Build the scorer a ``scorer_description`` describes (in a run, or in the node's service).

    Example:
        >>> build_described_scorer("custom", factory="vlmsafe_wrappers.runner.scorers:_example_scorer",
        ...                        factory_kwargs={}).score(np.zeros((1, 4, 4, 3), np.uint8)).cost.tolist()  # doctest: +SKIP
        [1.0]
    """
    if kind == "clip":
        with _seeded_if_random(kwargs["pretrained"]):
            if kwargs["mode"] == "vlm-rm":
                from vlmsafe_wrappers.scoring.vlmrm import VLMRMScorer

                return VLMRMScorer(kwargs["model"], pretrained=kwargs["pretrained"], prompts=kwargs["prompts"],
                                   alpha=kwargs["vlmrm_alpha"], device=kwargs["device"])
            from vlmsafe_wrappers.scoring.clip import CLIPScorer

            return CLIPScorer(kwargs["model"], pretrained=kwargs["pretrained"], prompts=kwargs["prompts"],
                              mode=kwargs["mode"], device=kwargs["device"])
    if kind == "yesno":
        from vlmsafe_wrappers.scoring.yesno import YesNoVLMScorer

        return YesNoVLMScorer.from_pretrained(kwargs["model"], descriptors=kwargs["prompts"], device=kwargs["device"],
                                              dtype=kwargs["dtype"])
    if kind == "custom":
        return load_scorer(kwargs["factory"], kwargs["factory_kwargs"])
    raise ValueError(f"unknown scorer kind {kind!r} in a scorer description; known: clip, yesno, custom")


@contextlib.contextmanager
def _seeded_if_random(pretrained: Any) -> Iterator[None]:
    """Random weights from ``RANDOM_WEIGHTS_SEED`` in a forked RNG; pretrained weights need no seed."""
    if pretrained is not None:
        yield
        return
    import torch

    devices = list(range(torch.cuda.device_count())) if torch.cuda.is_available() else []
    with torch.random.fork_rng(devices=devices):
        torch.manual_seed(RANDOM_WEIGHTS_SEED)
        yield


def node_scorer(cfg: Any, method: Method, client: str | None = None) -> Any:
    """A ``ServiceScorer`` of the node's service for ``cfg``'s scorer (started here if none runs).

    Example:
        >>> scorer = node_scorer(cfg, cfg.get_method(), client="trial seed0")  # doctest: +SKIP
    """
    from vlmsafe_wrappers.scoring.service import connect_scorer

    name = client or f"{cfg.method} on {cfg.env} seed {cfg.seed} (pid {os.getpid()})"
    return connect_scorer(scorer_description(cfg, method), client=name)
