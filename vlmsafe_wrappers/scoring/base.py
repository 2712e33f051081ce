"""The scorer interface every VLM backend implements.

A scorer turns a batch of RGB frames into three per-frame signals: a VLM reward, a VLM danger
cost (both in [0, 1]) and the margin that the confidence gate reads. CLIP is one backend; a
privileged oracle built from simulator state, another VLM or a novelty score plug in the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass(frozen=True)
class Scores:
    """Per-frame VLM signals for a batch of N frames.

    Attributes:
        reward: float64 array (N,), the VLM reward r_vlm in [0, 1].
        cost: float64 array (N,), the VLM danger cost c_vlm in [0, 1].
        margin: float64 array (N,), mean positive minus mean negative cosine similarity.

    Example:
        >>> s = Scores(reward=[0.6], cost=[0.4], margin=[0.2])
        >>> s.reward.dtype, len(s)
        (dtype('float64'), 1)
    """

    reward: np.ndarray
    cost: np.ndarray
    margin: np.ndarray

    def __post_init__(self) -> None:
        arrays = {}
        for name in ("reward", "cost", "margin"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.ndim != 1:
                raise ValueError(f"Scores.{name} must be a 1-D array (one value per frame), got shape {value.shape}")
            arrays[name] = value
            object.__setattr__(self, name, value)
        lengths = {name: len(a) for name, a in arrays.items()}
        if len(set(lengths.values())) != 1:
            raise ValueError(f"Scores arrays must have the same length, got {lengths}")

    def __len__(self) -> int:
        return len(self.reward)

    def __getitem__(self, index) -> "Scores":
        """Select frames, keeping the result a batch: ``scores[2:4]``, ``scores[[0, 3]]``."""
        index = [index] if isinstance(index, (int, np.integer)) else index
        return Scores(self.reward[index], self.cost[index], self.margin[index])


@runtime_checkable
class Scorer(Protocol):
    """Anything that scores a batch of uint8 RGB frames of shape (N, H, W, 3).

    Example:
        >>> class Brightness:
        ...     def score(self, frames):
        ...         frames = validate_frames(frames)
        ...         b = frames.mean(axis=(1, 2, 3)) / 255.0
        ...         return Scores(reward=b, cost=1.0 - b, margin=2.0 * b - 1.0)
        >>> isinstance(Brightness(), Scorer)
        True
    """

    def score(self, frames: np.ndarray) -> Scores: ...


def validate_frames(frames: np.ndarray) -> np.ndarray:
    """Check that ``frames`` is a uint8 RGB batch of shape (N, H, W, 3) and return it as an array.

    Raises TypeError for another dtype and ValueError for another rank, channel count or an empty
    batch, each saying what was expected.

    Example:
        >>> validate_frames(np.zeros((2, 64, 64, 3), dtype=np.uint8)).shape
        (2, 64, 64, 3)
    """
    if not isinstance(frames, np.ndarray):
        raise TypeError(f"frames must be a numpy array of dtype uint8 and shape (N, H, W, 3), got {type(frames).__name__}")
    if frames.dtype != np.uint8:
        raise TypeError(
            f"frames must have dtype uint8 (RGB values 0..255), got {frames.dtype}; "
            "convert with (frames * 255).clip(0, 255).astype(np.uint8) if they are floats in [0, 1]"
        )
    if frames.ndim != 4:
        hint = " (a single frame: pass frames[None])" if frames.ndim == 3 else ""
        raise ValueError(f"frames must have shape (N, H, W, 3), got rank {frames.ndim} shape {frames.shape}{hint}")
    if frames.shape[-1] != 3:
        raise ValueError(f"frames must have 3 RGB channels in the last axis, got shape {frames.shape}")
    if frames.shape[0] == 0 or frames.shape[1] == 0 or frames.shape[2] == 0:
        raise ValueError(f"frames must be a non-empty batch of non-empty images, got shape {frames.shape}")
    return frames
