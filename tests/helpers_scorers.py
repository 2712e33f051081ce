"""Custom scorers loaded by import path (``scorer: helpers_scorers:brightness``) in the config and sweep tests.

They are not VLMs: they stand in for "any scorer with the Scorer interface", which is what the
import-path mechanism promises to plug in without a change to the toolkit.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from vlmsafe_wrappers.scoring.base import Scores, validate_frames


class BrightnessScorer:
    """Danger = darkness of the frame: cost = 1 - mean brightness, reward = brightness."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale

    def score(self, frames: np.ndarray) -> Scores:
        b = validate_frames(frames).mean(axis=(1, 2, 3)) / 255.0 * self.scale
        b = np.clip(b, 0.0, 1.0)
        return Scores(reward=b, cost=1.0 - b, margin=2.0 * b - 1.0)


def brightness(scale: float = 1.0) -> BrightnessScorer:
    return BrightnessScorer(scale)


def fail_once(marker: str) -> BrightnessScorer:
    """A scorer factory that raises the first time it is called in a fresh folder (the marker is absent).

    The sweep test uses it as a trial that fails once and must be retried by Ray Tune.
    """
    path = Path(marker)
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(str(os.getpid()))
        raise RuntimeError(f"fail_once: first call (marker {path} written); the retry succeeds")
    return BrightnessScorer()


def not_a_scorer() -> object:
    return object()
