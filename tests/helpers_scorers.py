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


class FailOnceScorer(BrightnessScorer):
    """Raises on its ``after``-th ``score`` call unless the marker file exists (then writes it first).

    The marker makes the failure happen once per test, across processes: the sweep test uses it
    for a trial that dies mid-training (after its first checkpoint) and must be retried.
    """

    def __init__(self, marker: str, after: int) -> None:
        super().__init__()
        self.marker = Path(marker)
        self.after = after
        self.calls = 0

    def score(self, frames: np.ndarray) -> Scores:
        self.calls += 1
        if self.calls >= self.after and not self.marker.exists():
            self.marker.parent.mkdir(parents=True, exist_ok=True)
            self.marker.write_text(str(os.getpid()))
            raise RuntimeError(f"fail_once: call {self.calls} raised (marker {self.marker} written); the retry succeeds")
        return super().score(frames)


def fail_once(marker: str, after: int = 1) -> FailOnceScorer:
    """A scorer whose ``after``-th call raises the first time (across processes, by a marker file)."""
    return FailOnceScorer(marker, after)


def not_a_scorer() -> object:
    return object()
