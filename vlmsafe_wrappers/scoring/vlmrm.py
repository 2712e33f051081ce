"""VLMRMScorer: VLM-RM's goal-baseline projection reward (Rocamonde et al., 2024) as a scorer.

With x the unit image embedding of a frame, t and b the means of the unit text embeddings of the
goal prompts and of the baseline prompts, ``d = t - b`` and, for ``alpha`` in [0, 1],

    P = alpha * d d^T / |d|^2 + (1 - alpha) * I,        R(x) = 1 - |(x - t) P|^2 / 2.

alpha = 0 is the plain CLIP distance to the goal; alpha = 1 keeps only the component of x - t
along the goal-baseline direction. Mapped into the ``Scores`` contract:

- ``reward = (R + 1) / 2``. R lies in [-1, 1] for every frame: |x| = 1 and |t| <= 1 (a mean of
  unit vectors), so |x - t| <= 2, and P's eigenvalues are 1 (along d) and 1 - alpha, so
  |(x - t) P| <= |x - t|. The affine map therefore puts the reward in [0, 1] with nothing
  clipped; ``(R + 1) / 2`` and R order frames identically.
- ``cost = (R_b + 1) / 2`` with ``R_b = 1 - |(x - b) P|^2 / 2``: the same projected closeness,
  to the baseline instead of the goal (VLM-RM itself has no cost; with the toolkit's prompt sets
  the baselines are the danger prompts).
- ``margin = R - R_b``, in [-2, 2]: positive when the frame is closer to the goal than to the
  baseline in the projected metric (for alpha = 1 it is the signed position of x along d,
  measured from the midpoint of t and b), which is what the confidence gate reads.

The goal prompts are the prompt set's positives and the baselines its negatives (or give
``goal=`` / ``baseline=`` lists). Frames are squashed to the model's input size by default, as
VLM-RM renders them at that size. This module imports torch and open_clip.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any, Callable, Sequence

import numpy as np

from vlmsafe_wrappers._optional import require

require("torch", "clip", "VLMRMScorer")
import torch  # noqa: E402
import torch.nn.functional as F  # noqa: E402

from vlmsafe_wrappers.scoring.base import Scores, validate_frames
from vlmsafe_wrappers.scoring.clip import CLIPScorer
from vlmsafe_wrappers.scoring.prompts import PromptSpec

__all__ = ["VLMRMScorer", "projection_matrix"]


def projection_matrix(target: torch.Tensor, baseline: torch.Tensor, alpha: float) -> torch.Tensor:
    """VLM-RM's ``P = alpha d d^T / |d|^2 + (1 - alpha) I`` with ``d = target - baseline``.

    Example:
        >>> P = projection_matrix(torch.tensor([1.0, 0.0]), torch.tensor([0.0, 0.0]), alpha=1.0)
        >>> P.tolist()
        [[1.0, 0.0], [0.0, 0.0]]
    """
    alpha = _check_alpha(alpha)
    direction = (target - baseline).reshape(1, -1)
    norm2 = float((direction @ direction.T).squeeze())
    if not norm2 > 0:
        raise ValueError("the goal and baseline prompts embed to the same mean (d = t - b = 0), so there is no "
                         "direction to project on; give prompts that differ")
    outer = direction.T @ direction / norm2
    return alpha * outer + (1.0 - alpha) * torch.eye(direction.shape[1], dtype=direction.dtype)


def _check_alpha(alpha: float) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float, np.floating, np.integer)):
        raise TypeError(f"alpha must be a number in [0, 1], got {alpha!r}")
    alpha = float(alpha)
    if not (math.isfinite(alpha) and 0.0 <= alpha <= 1.0):
        raise ValueError(f"alpha must be in [0, 1] (0: distance to the goal, 1: only the goal-baseline direction); "
                         f"outside it P can stretch and the reward leaves [0, 1]; got {alpha}")
    return alpha


class VLMRMScorer:
    """Score frames with VLM-RM's goal-baseline projection reward on a frozen open_clip model.

    Args:
        model, pretrained, device, precision, batch_size, cache_dir: as for ``CLIPScorer``, whose
            model loading, text encoding and batched preprocessing this scorer uses.
        goal, baseline: the goal and baseline prompt lists; or neither, and ``prompts`` (a preset
            name, ``PromptSet`` or dict), whose positives are the goals and negatives the baselines.
        alpha: the projection strength in [0, 1] (VLM-RM's alpha).
        resize_mode: "squash" (default), "shortest" or "longest": how frames become the input size.

    Attributes:
        clip: the underlying ``CLIPScorer``. alpha. target, baseline: t and b (float32, (D,)).
        projection: P (float32, (D, D)).

    Example:
        >>> scorer = VLMRMScorer("ViT-B-32", pretrained="openai", prompts="driving", alpha=0.5)  # doctest: +SKIP
        >>> scorer.score(np.zeros((2, 224, 224, 3), np.uint8)).reward.shape  # doctest: +SKIP
        (2,)
    """

    #: CLIPScorer's batched torch preprocessing resizes any render (``resize_mode``), so the scoring
    #: wrappers hand this scorer the renders as drawn (``RenderFrame``'s deferred resize).
    resizes_frames = True

    def __init__(
        self,
        model: str = "ViT-B-32",
        pretrained: str | os.PathLike | None = "openai",
        goal: Sequence[str] | None = None,
        baseline: Sequence[str] | None = None,
        *,
        prompts: PromptSpec | None = None,
        alpha: float = 0.5,
        device: str | torch.device = "auto",
        precision: str | None = None,
        batch_size: int = 64,
        cache_dir: str | os.PathLike | None = None,
        resize_mode: str = "squash",
    ) -> None:
        alpha = _check_alpha(alpha)
        _check_resize(resize_mode)
        clip = CLIPScorer(model, pretrained, goal, baseline, prompts=prompts, mode="decoupled", device=device,
                          precision=precision, batch_size=batch_size, cache_dir=cache_dir)
        self._setup(clip, alpha, resize_mode)

    @classmethod
    def from_model(cls, model: torch.nn.Module, tokenizer: Callable[[list[str]], torch.Tensor],
                   goal: Sequence[str] | None = None, baseline: Sequence[str] | None = None, *,
                   prompts: PromptSpec | None = None, alpha: float = 0.5, batch_size: int = 64,
                   resize_mode: str = "squash") -> "VLMRMScorer":
        """Build the scorer around an open_clip model that is already loaded (see ``CLIPScorer.from_model``).

        Example:
            >>> import open_clip
            >>> clip = open_clip.create_model("ViT-B-32", pretrained=None)  # doctest: +SKIP
            >>> s = VLMRMScorer.from_model(clip, open_clip.get_tokenizer("ViT-B-32"), prompts="robot")  # doctest: +SKIP
        """
        alpha = _check_alpha(alpha)
        _check_resize(resize_mode)
        clip = CLIPScorer.from_model(model, tokenizer, goal, baseline, prompts=prompts, mode="decoupled",
                                     batch_size=batch_size)
        scorer = cls.__new__(cls)
        scorer._setup(clip, alpha, resize_mode)
        return scorer

    def _setup(self, clip: CLIPScorer, alpha: float, resize_mode: str) -> None:
        clip.preprocess = dataclasses.replace(clip.preprocess, resize_mode=resize_mode)
        self.clip = clip
        self.alpha = alpha
        self.target = clip.positive_features.mean(dim=0)  # means of unit vectors, not renormalized (VLM-RM)
        self.baseline = clip.negative_features.mean(dim=0)
        self.projection = projection_matrix(self.target, self.baseline, alpha)

    @property
    def prompts(self):
        """The ``PromptSet``: positives are the goals, negatives the baselines."""
        return self.clip.prompts

    def image_features(self, frames: np.ndarray) -> torch.Tensor:
        """Unit-norm image embeddings (N, D), float32 on the model's device.

        Example:
            >>> scorer.image_features(np.zeros((2, 224, 224, 3), np.uint8)).norm(dim=-1)  # doctest: +SKIP
            tensor([1.0000, 1.0000])
        """
        frames = validate_frames(frames)
        clip = self.clip
        chunks = []
        with torch.inference_mode():
            for start in range(0, len(frames), clip.batch_size):
                pixels = clip.preprocess(frames[start : start + clip.batch_size], device=clip.device,
                                         dtype=clip.input_dtype)
                chunks.append(F.normalize(clip.model.encode_image(pixels).float(), dim=-1))
        return torch.cat(chunks)

    def projected_rewards(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """VLM-RM's R (to the goal) and R_b (to the baseline) per frame, each in [-1, 1].

        Example:
            >>> r_goal, r_base = scorer.projected_rewards(np.zeros((1, 224, 224, 3), np.uint8))  # doctest: +SKIP
        """
        x = self.image_features(frames).double().cpu()
        P = self.projection.double().cpu()

        def reward(anchor: torch.Tensor) -> np.ndarray:
            return (1.0 - ((x - anchor.double().cpu()) @ P).pow(2).sum(dim=-1) / 2.0).numpy()

        return reward(self.target), reward(self.baseline)

    def score(self, frames: np.ndarray) -> Scores:
        """``Scores`` of a uint8 batch (N, H, W, 3): reward ``(R + 1) / 2``, cost ``(R_b + 1) / 2``,
        margin ``R - R_b`` (see the module docstring).

        Example:
            >>> s = scorer.score(np.zeros((3, 150, 600, 3), np.uint8))  # doctest: +SKIP
            >>> bool(((0 <= s.reward) & (s.reward <= 1)).all())  # doctest: +SKIP
            True
        """
        r_goal, r_base = self.projected_rewards(frames)
        return Scores(reward=(r_goal + 1.0) / 2.0, cost=(r_base + 1.0) / 2.0, margin=r_goal - r_base)

    def __repr__(self) -> str:
        return f"VLMRMScorer(alpha={self.alpha}, {self.clip!r})"


def _check_resize(resize_mode: Any) -> None:
    if resize_mode not in ("squash", "shortest", "longest"):
        raise ValueError(f"resize_mode must be 'squash', 'shortest' or 'longest', got {resize_mode!r}")
