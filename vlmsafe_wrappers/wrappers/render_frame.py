"""RenderFrame: the env's own render, for the vision model, every k-th step."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.scoring.frames import resize_frame
from vlmsafe_wrappers.validation import check_positive_int


class RenderedFrame(np.ndarray):
    """A read-only uint8 frame that ``copy.deepcopy`` shares instead of copying.

    SB3's ``DummyVecEnv`` deep-copies every step's infos; for a 400 x 600 render that copy cost
    more than the rest of the wrapper stack. A frame RenderFrame hands out is never written again
    (it is read-only, and every env tried here renders into a fresh array each call), so sharing
    it is as safe as a copy. A writeable array derived from it is copied as usual.

    Example:
        >>> import copy
        >>> frame = as_rendered_frame(np.zeros((4, 4, 3), np.uint8))
        >>> copy.deepcopy(frame) is frame, frame.flags.writeable
        (True, False)
    """

    def __deepcopy__(self, memo: dict) -> np.ndarray:
        if self.flags.writeable:
            return np.array(self.view(np.ndarray), copy=True)
        return self


def as_rendered_frame(image: np.ndarray) -> RenderedFrame:
    """A read-only ``RenderedFrame`` view of ``image`` (no pixel is copied).

    Example:
        >>> type(as_rendered_frame(np.zeros((2, 2, 3), np.uint8))).__name__
        'RenderedFrame'
    """
    frame = image.view(RenderedFrame)
    frame.flags.writeable = False
    return frame


def skip_intermediate_renders(env: Any) -> None:
    """Stop highway-env drawing the next step's intermediate simulation frames offscreen.

    A highway-env env sets ``enable_auto_render`` on every ``render()``; its next ``step`` then
    draws each intermediate simulation frame too (``simulation_frequency / policy_frequency - 1``
    of them: 4 on highway-fast-v0, 14 on the Medium and Hard presets) for a viewer window or its
    video recorder. Offscreen (``render_mode="rgb_array"``, no recorder attached) those frames are
    drawn and thrown away, at a render's cost each. The next ``render()`` redraws the whole scene,
    so the frames RenderFrame gets are the same. Any other env is left alone.

    Example:
        >>> class Viewer: enable_auto_render, render_mode, _record_video_wrapper = True, "rgb_array", None
        >>> env = Viewer(); skip_intermediate_renders(env); env.enable_auto_render
        False
    """
    if (getattr(env, "enable_auto_render", None) is True and getattr(env, "render_mode", None) == "rgb_array"
            and getattr(env, "_record_video_wrapper", None) is None):
        env.enable_auto_render = False


class RenderFrame(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """Put ``env.render()`` in ``info["frame"]`` for a vision model, every k-th step.

    A frame is rendered at reset and on every ``every``-th step after it (steps k, 2k, ...),
    and nowhere else, so a scorer downstream can hold its scores in between (the paper's
    ``clip_inference_frequency``). The wrapped env must be made with ``render_mode="rgb_array"``.

    Where the resize happens (``defer_resize``):

    * True (the default): ``info["frame"]`` is the render as the env drew it, (H, W, 3), and
      ``info["frame_size"]`` is ``size``. The scoring wrappers (``VLMScore``, ``VecVLMScore``,
      ``VectorVLMScore``) make the (size, size) frame for the scorer in one batch: a scorer that
      resizes for itself (``resizes_frames = True``; ``CLIPScorer`` does it antialiased in its
      batched torch preprocessing, on its device, the whole view squashed to its input) gets the
      renders, any other scorer gets each frame resized here with OpenCV as below. No env step
      pays for a per-frame OpenCV resize (about 1 ms for 400 x 600 -> 224 x 224).
    * False: ``info["frame"]`` is already (size, size, 3): OpenCV's INTER_AREA when shrinking
      (antialiased), bilinear when enlarging, the aspect ratio not kept (``resize_frame``).
      Worth it where many SubprocVecEnv workers would otherwise send large renders to one
      process, or where other readers of the info need model-sized frames.

    Frames are read-only ``RenderedFrame`` arrays, which ``copy.deepcopy`` (SB3's DummyVecEnv
    copies every info) shares rather than copies. The metadata lists only ``"rgb_array"``: the
    one render mode a stack with RenderFrame can be rebuilt in (Gymnasium's ``check_env`` does).

    Args:
        env: an env made with ``render_mode="rgb_array"``.
        size: side of the square frame the scorer sees in pixels (CLIP ViT-B/32 takes 224), or
            None to keep the env's own resolution.
        every: render on every k-th step (k >= 1).
        defer_resize: leave the resize to the scoring wrappers (see above).

    Example:
        >>> import gymnasium as gym
        >>> env = RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=224, every=2)
        >>> _, info = env.reset(seed=0)
        >>> info["frame"].shape, info["frame"].dtype, info["frame_size"]
        ((400, 600, 3), dtype('uint8'), 224)
        >>> "frame" in env.step(0)[4], "frame" in env.step(0)[4]
        (False, True)
        >>> env = RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=224, defer_resize=False)
        >>> env.reset(seed=0)[1]["frame"].shape
        (224, 224, 3)
    """

    def __init__(self, env: gym.Env, size: int | None = 224, every: int = 1, defer_resize: bool = True) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, size=size, every=every, defer_resize=defer_resize)
        gym.Wrapper.__init__(self, env)
        if env.render_mode != "rgb_array":
            raise ValueError(
                f"RenderFrame needs an env that renders RGB arrays, but this one has render_mode={env.render_mode!r}. "
                f'Make it with gym.make(env_id, render_mode="rgb_array").'
            )
        if not isinstance(defer_resize, bool):
            raise TypeError(f"defer_resize must be True or False, got {defer_resize!r}")
        self.size = None if size is None else check_positive_int(size, "size")
        self.every = check_positive_int(every, "every")
        self.defer_resize = defer_resize
        # Only "rgb_array" can be rebuilt with RenderFrame in the stack ("human" draws no array).
        self.metadata = {**env.metadata, "render_modes": ["rgb_array"]}
        self.steps_since_reset = 0
        #: the last frame put in info (None before the first reset).
        self.last_frame: np.ndarray | None = None
        self._warned_black = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self.steps_since_reset = 0
        self._put_frame(info)
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps_since_reset += 1
        if self.steps_since_reset % self.every == 0:
            self._put_frame(info)
        return obs, reward, terminated, truncated, info

    def _put_frame(self, info: dict[str, Any]) -> None:
        info["frame"] = self._render()
        info["frame_size"] = self.size

    def _render(self) -> np.ndarray:
        image = self.env.render()
        skip_intermediate_renders(self.env.unwrapped)
        if not isinstance(image, np.ndarray):
            raise TypeError(
                f"env.render() returned {type(image).__name__}, expected a numpy uint8 array of shape (H, W, 3); "
                f'is the env really made with render_mode="rgb_array"?'
            )
        if image.dtype != np.uint8:
            raise TypeError(f"env.render() returned dtype {image.dtype}, expected uint8 RGB values 0..255")
        if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] == 0 or image.shape[1] == 0:
            raise ValueError(f"env.render() returned shape {image.shape}, expected (H, W, 3) RGB")
        # The middle row first (~1 us): nearly every frame has a lit pixel there; then a sparse
        # grid (~15 us), and the full scan only on (almost) black frames.
        if (not self._warned_black and not image[image.shape[0] // 2].any() and not image[::8, ::8].any()
                and not image.any()):
            # Scores of black frames are constant: the agent would learn from noise without knowing.
            warnings.warn(
                "env.render() returned an all-black frame. highway-env (pygame) draws only black frames under "
                "SDL_VIDEODRIVER=dummy: unset it or set it to 'offscreen'; MuJoCo needs MUJOCO_GL=egl headless.",
                RuntimeWarning,
                stacklevel=4,
            )
            self._warned_black = True
        if not self.defer_resize:
            image = resize_frame(image, self.size)
        self.last_frame = as_rendered_frame(image)
        return self.last_frame
