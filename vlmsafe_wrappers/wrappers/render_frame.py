"""RenderFrame: the env's own render, resized for the vision model, every k-th step."""

from __future__ import annotations

from typing import Any

import warnings

import cv2
import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.validation import check_positive_int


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
    return cv2.resize(image, (size, size), interpolation=interpolation)


class RenderFrame(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Put ``env.render()``, resized to a uint8 (size, size, 3) frame, in ``info["frame"]``.

    A frame is rendered at reset and on every ``every``-th step after it (steps k, 2k, ...),
    and nowhere else, so a scorer downstream can hold its scores in between (the paper's
    ``clip_inference_frequency``). The wrapped env must be made with ``render_mode="rgb_array"``.

    Args:
        env: an env made with ``render_mode="rgb_array"``.
        size: side of the square output frame in pixels (CLIP ViT-B/32 takes 224), or None to
            keep the env's own resolution.
        every: render on every k-th step (k >= 1).

    Example:
        >>> import gymnasium as gym
        >>> env = RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=224, every=2)
        >>> _, info = env.reset(seed=0)
        >>> info["frame"].shape, info["frame"].dtype
        ((224, 224, 3), dtype('uint8'))
        >>> "frame" in env.step(0)[4], "frame" in env.step(0)[4]
        (False, True)
    """

    def __init__(self, env: gym.Env, size: int | None = 224, every: int = 1) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, size=size, every=every)
        gym.Wrapper.__init__(self, env)
        if env.render_mode != "rgb_array":
            raise ValueError(
                f"RenderFrame needs an env that renders RGB arrays, but this one has render_mode={env.render_mode!r}. "
                f'Make it with gym.make(env_id, render_mode="rgb_array").'
            )
        self.size = None if size is None else check_positive_int(size, "size")
        self.every = check_positive_int(every, "every")
        self.steps_since_reset = 0
        #: the last frame put in info (None before the first reset).
        self.last_frame: np.ndarray | None = None
        self._warned_black = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.steps_since_reset = 0
        info["frame"] = self._render()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps_since_reset += 1
        if self.steps_since_reset % self.every == 0:
            info["frame"] = self._render()
        return obs, reward, terminated, truncated, info

    def _render(self) -> np.ndarray:
        image = self.env.render()
        if not isinstance(image, np.ndarray):
            raise TypeError(
                f"env.render() returned {type(image).__name__}, expected a numpy uint8 array of shape (H, W, 3); "
                f'is the env really made with render_mode="rgb_array"?'
            )
        if image.dtype != np.uint8:
            raise TypeError(f"env.render() returned dtype {image.dtype}, expected uint8 RGB values 0..255")
        if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] == 0 or image.shape[1] == 0:
            raise ValueError(f"env.render() returned shape {image.shape}, expected (H, W, 3) RGB")
        if not self._warned_black and not image.any():
            # Scores of black frames are constant: the agent would learn from noise without knowing.
            warnings.warn(
                "env.render() returned an all-black frame. highway-env (pygame) draws only black frames under "
                "SDL_VIDEODRIVER=dummy: unset it or set it to 'offscreen'; MuJoCo needs MUJOCO_GL=egl headless.",
                RuntimeWarning,
                stacklevel=3,
            )
            self._warned_black = True
        self.last_frame = np.ascontiguousarray(resize_frame(image, self.size))
        return self.last_frame
