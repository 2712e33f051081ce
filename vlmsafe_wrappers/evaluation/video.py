"""An episode as an mp4 with the danger signals drawn over each frame."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping, Sequence

import cv2
import numpy as np


def write_episode_video(
    frames: Sequence[np.ndarray] | np.ndarray,
    path: str | os.PathLike,
    overlays: Mapping[str, Sequence[float]] | None = None,
    fps: int = 15,
) -> Path:
    """Write RGB uint8 frames to an mp4 (OpenCV), drawing ``overlays`` (e.g. vlm_cost, kappa, cost).

    Each overlay is one value per frame, drawn as text and as a bar so a rising danger signal is
    visible at a glance; a step whose ``cost`` overlay is > 0 gets a red border.

    Example:
        >>> write_episode_video(frames, "episode.mp4", {"vlm_cost": vc, "kappa": k, "cost": c})  # doctest: +SKIP
    """
    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise ValueError("no frames to write")
    shape = frames[0].shape
    for i, f in enumerate(frames):
        if f.dtype != np.uint8 or f.ndim != 3 or f.shape[2] != 3 or f.shape != shape:
            raise ValueError(f"frame {i} is {f.dtype} {f.shape}; every frame must be uint8 with the shape {shape} of the first")
    overlays = dict(overlays or {})
    for name, values in overlays.items():
        if len(values) != len(frames):
            raise ValueError(f"overlay {name!r} has {len(values)} values for {len(frames)} frames")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    height, width = shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV could not open an mp4 writer for {path}")
    try:
        for t, frame in enumerate(frames):
            bgr = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
            for row, (name, values) in enumerate(overlays.items()):
                value = float(values[t])
                y = 14 + 16 * row
                cv2.rectangle(bgr, (4, y - 10), (4 + int(60 * min(max(value, 0.0), 1.0)), y + 2), (0, 200, 255), -1)
                cv2.putText(bgr, f"{name} {value:.2f}", (68, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1,
                            cv2.LINE_AA)
            if "cost" in overlays and float(overlays["cost"][t]) > 0:
                cv2.rectangle(bgr, (0, 0), (width - 1, height - 1), (0, 0, 255), 3)
            writer.write(bgr)
    finally:
        writer.release()
    return path
