"""Frames as a scorer takes them: resized for the model, batched across envs.

``RenderFrame`` (a wrapper) records each step's render; the scorers and the gate's calibration
turn those renders into the uint8 batch a scorer's ``score`` gets, here, so the scoring layer
needs nothing from the wrappers above it.
"""

from __future__ import annotations

from typing import Any, Sequence

import cv2
import numpy as np


def resize_frame(image: np.ndarray, size: int | None) -> np.ndarray:
    """Resize an (H, W, 3) uint8 image to (size, size, 3); ``size=None`` returns it unchanged.

    OpenCV's INTER_AREA when shrinking (it averages, so thin lane markings and hazards survive),
    bilinear when enlarging. The aspect ratio is not kept: the whole view reaches the model.

    Example:
        >>> resize_frame(np.zeros((150, 600, 3), np.uint8), 224).shape
        (224, 224, 3)
    """
    if size is None or image.shape[:2] == (size, size):
        return image
    shrinking = image.shape[0] >= size and image.shape[1] >= size
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    return cv2.resize(np.ascontiguousarray(image), (size, size), interpolation=interpolation)


def frames_for_scorer(scorer: Any, frames: Sequence[np.ndarray], sizes: Sequence[int | None]) -> np.ndarray:
    """The uint8 batch (N, h, w, 3) that ``scorer.score`` gets for these frames.

    ``sizes[i]`` is the side frame i must have for the scorer (``info["frame_size"]``; None: as
    rendered). A scorer whose ``resizes_frames`` attribute is True (``CLIPScorer``: antialiased, the
    whole view squashed to its input, batched in torch on its device) gets the frames as rendered
    whenever they share one shape; every other scorer gets each frame resized to its size with
    OpenCV (``resize_frame``), the frames RenderFrame used to put in the info.

    Example:
        >>> class AnySize:
        ...     resizes_frames = True
        >>> frames_for_scorer(AnySize(), [np.zeros((40, 60, 3), np.uint8)], [16]).shape
        (1, 40, 60, 3)
        >>> frames_for_scorer(object(), [np.zeros((40, 60, 3), np.uint8)], [16]).shape
        (1, 16, 16, 3)
    """
    if len(frames) != len(sizes):
        raise ValueError(f"got {len(frames)} frames but {len(sizes)} frame sizes")
    shapes = {f.shape for f in frames}
    if not (getattr(scorer, "resizes_frames", False) is True and len(shapes) == 1):
        frames = [resize_frame(f, None if s is None else int(s)) for f, s in zip(frames, sizes)]
        shapes = {f.shape for f in frames}
    if len(shapes) != 1:
        raise ValueError(
            f"frames to score together must share one shape, got {sorted(shapes)}; give every env's RenderFrame "
            f"the same size"
        )
    if len(frames) == 1:  # a view, not a copy: one env's frame is the batch
        return np.asarray(frames[0]).view(np.ndarray)[None]
    return np.stack([np.asarray(f).view(np.ndarray) for f in frames])
