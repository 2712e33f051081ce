"""Batched CLIP image preprocessing in torch that reproduces open_clip's PIL pipeline.

open_clip preprocesses one PIL image at a time: resize (shortest side, bicubic), center crop,
``ToTensor`` and ``Normalize``. An RL loop does that every step for every environment's frame, so
:class:`BatchPreprocess` does the same to a whole uint8 batch at once, on the model's device.

How the numbers are kept equal to Pillow's: Pillow resamples separably, one pass per side, with an
antialiased filter (bicubic a = -0.5), and keeps the intermediate image as uint8. torch's
``interpolate(..., antialias=True)`` uses the same filter, so running the two passes as separate
calls, rounding to 0..255 between them and keeping Pillow's pass order gives Pillow's values up
to coefficient rounding: at most 1-2 grey levels on about 1% of the pixels (uint8 kernel, CPU) or
0.1% (float kernel, GPU). A single 2-D float call would differ by up to ~20 levels at sharp edges.
"""

from __future__ import annotations

import functools
import warnings
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as F
import torchvision.transforms.functional as TF

__all__ = ["BatchPreprocess"]

_INTERPOLATIONS = ("bicubic", "bilinear")
_RESIZE_MODES = ("shortest", "longest", "squash")


def _as_pair(size: int | Sequence[int]) -> tuple[int, int]:
    if isinstance(size, (int, np.integer)):
        return int(size), int(size)
    size = tuple(int(s) for s in size)
    if len(size) == 1:
        return size[0], size[0]
    if len(size) != 2:
        raise ValueError(f"preprocess size must be an int or (height, width), got {size}")
    return size  # type: ignore[return-value]


def _as_triple(values: float | Sequence[float], name: str) -> tuple[float, float, float]:
    if isinstance(values, (int, float)):
        return (float(values),) * 3
    values = tuple(float(v) for v in values)
    if len(values) != 3:
        raise ValueError(f"preprocess {name} must have one value per RGB channel, got {values}")
    return values  # type: ignore[return-value]


@dataclass(frozen=True)
class BatchPreprocess:
    """Turn a uint8 batch (N, H, W, 3) into the normalized float tensor (N, 3, h, w) that a CLIP
    image tower expects, the way open_clip's eval transform does it for one PIL image.

    Args:
        size: the model's input size, an int or (height, width).
        mean, std: per-channel normalization, applied to pixel values scaled to [0, 1].
        interpolation: "bicubic" or "bilinear".
        resize_mode: "shortest" (resize the shortest side, then center crop; CLIP's default),
            "longest" (resize the longest side, then center pad), or "squash" (resize both sides).
        fill_color: padding value (0..255) for "longest".

    Example:
        >>> import numpy as np
        >>> pre = BatchPreprocess(size=224, mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5))
        >>> pre(np.zeros((2, 150, 600, 3), dtype=np.uint8)).shape
        torch.Size([2, 3, 224, 224])
    """

    size: tuple[int, int]
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    interpolation: str = "bicubic"
    resize_mode: str = "shortest"
    fill_color: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "size", _as_pair(self.size))
        object.__setattr__(self, "mean", _as_triple(self.mean, "mean"))
        object.__setattr__(self, "std", _as_triple(self.std, "std"))
        if min(self.size) <= 0:
            raise ValueError(f"preprocess size must be positive, got {self.size}")
        if any(s <= 0 for s in self.std):
            raise ValueError(f"preprocess std must be positive, got {self.std}")
        if self.interpolation not in _INTERPOLATIONS:
            raise ValueError(
                f"interpolation must be one of {_INTERPOLATIONS}, got {self.interpolation!r}"
            )
        if self.resize_mode not in _RESIZE_MODES:
            raise ValueError(f"resize_mode must be one of {_RESIZE_MODES}, got {self.resize_mode!r}")
        if not 0 <= int(self.fill_color) <= 255:
            raise ValueError(f"fill_color must be a grey level in 0..255, got {self.fill_color}")

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> "BatchPreprocess":
        """Build from an open_clip preprocess config dict (``open_clip.get_model_preprocess_cfg``).

        Example:
            >>> pre = BatchPreprocess.from_config({"size": (224, 224), "mean": (0.5,) * 3,
            ...                                    "std": (0.5,) * 3})
            >>> pre.size, pre.interpolation
            ((224, 224), 'bicubic')
        """
        missing = [key for key in ("size", "mean", "std") if key not in cfg]
        if missing:
            raise ValueError(f"preprocess config lacks {missing}; got keys {sorted(cfg)}")
        mode = cfg.get("mode", "RGB")
        if mode != "RGB":
            raise ValueError(f"only RGB preprocessing is supported, the config asks for mode {mode!r}")
        return cls(
            size=cfg["size"],
            mean=cfg["mean"],
            std=cfg["std"],
            interpolation=cfg.get("interpolation") or "bicubic",
            resize_mode=cfg.get("resize_mode") or "shortest",
            fill_color=int(cfg.get("fill_color") or 0),
        )

    @classmethod
    def from_model(cls, model: torch.nn.Module) -> "BatchPreprocess":
        """Read the preprocessing an open_clip model was created with (its ``preprocess_cfg``).

        Example:
            >>> import open_clip
            >>> model = open_clip.create_model("ViT-B-32", pretrained=None)  # doctest: +SKIP
            >>> BatchPreprocess.from_model(model).size  # doctest: +SKIP
            (224, 224)
        """
        import open_clip

        cfg = dict(open_clip.get_model_preprocess_cfg(model))
        if not cfg:
            raise ValueError(
                "the model carries no preprocess config (model.visual.preprocess_cfg); build it with "
                "open_clip.create_model, or pass preprocess=BatchPreprocess(...) explicitly"
            )
        return cls.from_config(cfg)

    # -- geometry: the output sizes and crop offsets of open_clip's eval transform -----------

    def resized_size(self, height: int, width: int) -> tuple[int, int]:
        """Size (h, w) that a (height, width) frame is resized to before cropping or padding.

        Example:
            >>> BatchPreprocess(224, (0.5,) * 3, (0.5,) * 3).resized_size(150, 600)
            (224, 896)
        """
        target_h, target_w = self.size
        if self.resize_mode == "squash":
            return target_h, target_w
        if self.resize_mode == "shortest" and target_h == target_w:
            # torchvision Resize(int): the short side becomes `size`, the long side is truncated.
            short, long = min(height, width), max(height, width)
            new_long = int(target_h * long / short)
            return (target_h, new_long) if height <= width else (new_long, target_h)
        # open_clip's ResizeKeepRatio (non-square "shortest", and "longest"): rounded sizes.
        ratio_h, ratio_w = height / target_h, width / target_w
        ratio = max(ratio_h, ratio_w) if self.resize_mode == "longest" else min(ratio_h, ratio_w)
        return round(height / ratio), round(width / ratio)

    def _interpolation_for(self) -> str:
        # open_clip builds ResizeKeepRatio without passing the configured interpolation, so its
        # non-square "shortest" path is always bicubic; copy that so the numbers agree.
        if self.resize_mode == "shortest" and self.size[0] != self.size[1]:
            return "bicubic"
        return self.interpolation

    # -- the transform -----------------------------------------------------------------------

    def __call__(
        self,
        frames: np.ndarray | torch.Tensor,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """Preprocess a uint8 batch (N, H, W, 3) into a tensor (N, 3, h, w) of ``dtype`` on ``device``.

        Callers validate ``frames`` first (``validate_frames``); this rechecks only the dtype and
        shape, since a float input would skip the 0..255 scaling without any error.

        Example:
            >>> import numpy as np
            >>> pre = BatchPreprocess(size=64, mean=(0.5,) * 3, std=(0.5,) * 3)
            >>> x = pre(np.full((1, 64, 64, 3), 255, dtype=np.uint8))  # white: (1 - 0.5) / 0.5
            >>> round(float(x.min()), 5), round(float(x.max()), 5)
            (1.0, 1.0)
        """
        if isinstance(frames, np.ndarray):
            # torch.from_numpy refuses negative strides (frames[..., ::-1]): those are copied. It
            # warns on read-only arrays (RenderFrame's frames are) because the tensor could write
            # into them; this one is only read, so no copy is taken for that.
            frames = np.ascontiguousarray(frames).view(np.ndarray)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="The given NumPy array is not writable")
                batch = torch.from_numpy(frames)
        elif isinstance(frames, torch.Tensor):
            batch = frames
        else:
            raise TypeError(f"frames must be a numpy array or torch tensor, got {type(frames).__name__}")
        if batch.dtype != torch.uint8 or batch.ndim != 4 or batch.shape[-1] != 3:
            raise TypeError(
                f"BatchPreprocess expects a uint8 batch (N, H, W, 3), got shape {tuple(batch.shape)} "
                f"dtype {batch.dtype}"
            )
        # Upload uint8 (a quarter of float32's bytes). The NCHW view keeps NHWC memory, which is
        # the channels-last layout torch's fast uint8 resampler wants.
        batch = batch.to(device, non_blocking=True).permute(0, 3, 1, 2)
        if not _has_uint8_resampler(batch.device):
            batch = batch.float()
        batch = self._resize(batch)
        if self.resize_mode == "longest":
            from open_clip.transform import center_crop_or_pad

            batch = center_crop_or_pad(batch, list(self.size), fill=self.fill_color)
        elif self.resize_mode == "shortest":
            batch = TF.center_crop(batch, list(self.size))
        # ToTensor (x / 255) then Normalize ((x - mean) / std), as one fused multiply-add that
        # reads the uint8 (or float) pixels once and writes a contiguous float32 batch.
        scale, shift = _normalization(self.mean, self.std, batch.device)
        out = torch.empty(batch.shape, dtype=torch.float32, device=batch.device)
        torch.addcmul(shift, batch, scale, out=out)
        return out if dtype == torch.float32 else out.to(dtype)

    def _resize(self, batch: torch.Tensor) -> torch.Tensor:
        height, width = batch.shape[-2:]
        new_h, new_w = self.resized_size(height, width)
        mode = self._interpolation_for()
        # The center crop of the side the first pass finished can be taken before the second
        # pass, which treats that side's lines independently: same numbers, less work (a 150x600
        # frame's vertical pass then runs on 224 columns, not 896).
        crop_between = self.resize_mode == "shortest"
        if _pillow_resizes_vertically_first(height, width, new_h, new_w):
            batch = _resample(batch, (new_h, width), mode)
            if crop_between and new_h > self.size[0]:
                top = int(round((new_h - self.size[0]) / 2.0))
                batch = batch[..., top : top + self.size[0], :]
            batch = _resample(batch, (batch.shape[-2], new_w), mode)
        else:
            batch = _resample(batch, (height, new_w), mode)
            if crop_between and new_w > self.size[1]:
                left = int(round((new_w - self.size[1]) / 2.0))
                batch = batch[..., left : left + self.size[1]]
            batch = _resample(batch, (new_h, batch.shape[-1]), mode)
        return batch


@functools.lru_cache(maxsize=16)
def _normalization(
    mean: tuple[float, float, float], std: tuple[float, float, float], device: torch.device
) -> tuple[torch.Tensor, torch.Tensor]:
    """(scale, shift) with ``x * scale + shift == (x / 255 - mean) / std``, cached per device."""
    std_t = torch.tensor(std, dtype=torch.float64).view(1, 3, 1, 1)
    mean_t = torch.tensor(mean, dtype=torch.float64).view(1, 3, 1, 1)
    scale = (1.0 / (255.0 * std_t)).to(device=device, dtype=torch.float32)
    shift = (-mean_t / std_t).to(device=device, dtype=torch.float32)
    return scale, shift


def _has_uint8_resampler(device: torch.device) -> bool:
    # torch's antialiased uint8 resampler (AVX2, Pillow-like fixed point) exists on CPU only;
    # elsewhere the passes run in float32 and are rounded in between.
    return device.type == "cpu"


def _resample(batch: torch.Tensor, size: tuple[int, int], mode: str) -> torch.Tensor:
    """One antialiased resampling pass to ``size`` (one side changes), on the 0..255 scale.

    uint8 input stays uint8 (the kernel rounds and clips); float input is rounded half-up and
    clipped to 0..255, which is what Pillow's uint8 intermediate image does.
    """
    if tuple(batch.shape[-2:]) == tuple(size):
        return batch
    batch = F.interpolate(batch, size=size, mode=mode, antialias=True, align_corners=False)
    if batch.dtype == torch.uint8:
        return batch
    return batch.add_(0.5).floor_().clamp_(0.0, 255.0)


def _pillow_resizes_vertically_first(height: int, width: int, new_h: int, new_w: int) -> bool:
    """Whether Pillow runs the vertical pass first for this resize.

    Pillow resampled horizontally first until Pillow 13 (python-pillow/Pillow#9549) began with
    the vertical pass when the height shrinks by more than twice as many pixels as the width.
    The order changes the rounding of the uint8 intermediate, so it is copied; which rule the
    installed Pillow follows is measured once rather than inferred from its version number.
    """
    shrinks_height_more = height > new_h and (height - new_h) > 2 * (width - new_w)
    return shrinks_height_more and _installed_pillow_can_start_vertically()


@functools.lru_cache(maxsize=1)
def _installed_pillow_can_start_vertically() -> bool:
    try:
        from PIL import Image
    except ImportError:  # no Pillow, nothing to match: either order is as good
        return False
    # A noise image whose resize (40x40 -> 20x36) falls under the vertical-first rule: the two
    # orders disagree on many of its pixels, and the order Pillow used agrees on almost all.
    image = np.random.RandomState(0).randint(0, 256, (40, 40, 3)).astype(np.uint8)
    reference = torch.from_numpy(np.array(Image.fromarray(image).resize((36, 20), Image.BICUBIC)))
    batch = torch.from_numpy(image).permute(2, 0, 1)[None].float()
    vertical = _resample(_resample(batch.clone(), (20, 40), "bicubic"), (20, 36), "bicubic")
    horizontal = _resample(_resample(batch.clone(), (40, 36), "bicubic"), (20, 36), "bicubic")

    def mismatches(candidate: torch.Tensor) -> int:
        return int((candidate[0].permute(1, 2, 0) != reference).sum())

    return mismatches(vertical) < mismatches(horizontal)
