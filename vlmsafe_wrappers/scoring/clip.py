"""CLIPScorer: a frozen open_clip model that scores frames against positive and negative prompts.

Per frame o with unit image embedding f_I(o) and cached unit text embeddings F+_1..K (positive)
and F-_1..L (negative), with cos(x, y) = x . y:

- mode "decoupled" (the paper's dual path):
  ``r = mean_k (cos(f_I, F+_k) + 1) / 2`` and ``c = mean_l (cos(f_I, F-_l) + 1) / 2``, each in
  [0, 1] and free to move independently;
- mode "coupled" (the CLG baseline of VLM-RL): one softmax over ``logit_scale * cos`` of all
  K + L prompts; r is the probability mass on the positives, c the mass on the negatives, so
  r + c = 1;
- both modes: margin ``m = mean_k cos(f_I, F+_k) - mean_l cos(f_I, F-_l)``, which the confidence
  gate reads.

The text features are computed once, when the scorer is built; scoring runs only the image tower.
This module imports torch and open_clip; ``vlmsafe_wrappers.scoring`` loads it on first use.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from vlmsafe_wrappers._llvm_guard import hide_triton_if_mesa_llvm_is_loaded

hide_triton_if_mesa_llvm_is_loaded()  # before torch/open_clip: see the module's docstring

from vlmsafe_wrappers._optional import require  # noqa: E402

require("torch", "clip", "CLIPScorer")
open_clip = require("open_clip", "clip", "CLIPScorer (open_clip_torch)")
from open_clip.constants import HF_SAFE_WEIGHTS_NAME, HF_WEIGHTS_NAME
import torch
import torch.nn.functional as F

from vlmsafe_wrappers.scoring._hub import why_no_download
from vlmsafe_wrappers.scoring.base import Scores, validate_frames
from vlmsafe_wrappers.scoring.preprocess import BatchPreprocess
from vlmsafe_wrappers.validation import UserFacingError
from vlmsafe_wrappers.scoring.prompts import PromptSet, PromptSpec, get_prompts

__all__ = ["CLIPScorer", "PretrainedWeightsUnavailable", "CheckpointFileError", "MODES", "DEFAULT_PROMPTS"]

#: The scoring modes; see the module docstring for their formulas.
MODES = ("decoupled", "coupled")

#: Prompt preset used when neither ``prompts`` nor ``positive``/``negative`` is given: the paper's
#: v1 racing set, the one behind all of its main results.
DEFAULT_PROMPTS = "racing-v1"

_PRECISIONS = ("fp32", "fp16", "bf16")
_CHECKPOINT_SUFFIXES = (".pt", ".pth", ".bin", ".safetensors", ".ckpt")


class PretrainedWeightsUnavailable(UserFacingError, RuntimeError):
    """Pretrained weights named by an open_clip tag are neither cached here nor downloadable.

    The message says how to provide them: a local checkpoint path, or a Hugging Face cache that
    already holds them. ``model``, ``tag`` and ``reason`` (why nothing could be downloaded) let a
    caller say it shorter: the ``vlmsafe`` command prints one line naming its own flags.

    Example:
        >>> e = PretrainedWeightsUnavailable("weights 'openai' for 'ViT-B-32' ...", model="ViT-B-32", tag="openai",
        ...                                  reason="HF_HUB_OFFLINE is set")
        >>> e.tag, e.reason
        ('openai', 'HF_HUB_OFFLINE is set')
    """

    def __init__(self, message: str, *, model: str | None = None, tag: str | None = None,
                 reason: str | None = None) -> None:
        super().__init__(message)
        self.model, self.tag, self.reason = model, tag, reason


class CheckpointFileError(UserFacingError, RuntimeError):
    """A local checkpoint file (``pretrained=PATH``) is damaged or holds no state dict of the architecture.

    A user's to fix (re-download or re-export the file, or pass another): the ``vlmsafe`` command
    prints it as one line and exits 2. An error of open_clip's or torch's own code while loading
    a good file stays a plain ``RuntimeError`` with its traceback.

    Example:
        >>> issubclass(CheckpointFileError, UserFacingError), issubclass(CheckpointFileError, RuntimeError)
        (True, True)
    """


#: what a RuntimeError says when the file, not the code, is at fault (torch's zip reader, load_state_dict)
_FILE_FAULTS = ("PytorchStreamReader", "state_dict", "size mismatch", "Missing key", "Unexpected key",
                "Weights only load failed")


def _file_is_at_fault(error: BaseException) -> bool:
    import pickle
    import zipfile

    if isinstance(error, (pickle.UnpicklingError, EOFError, zipfile.BadZipFile, OSError)):
        return True
    if type(error).__name__ == "SafetensorError":  # safetensors' header / data checks
        return True
    return isinstance(error, RuntimeError) and any(f in str(error) for f in _FILE_FAULTS)


class CLIPScorer:
    """Score uint8 RGB frames with a frozen open_clip model: VLM reward, VLM cost and margin.

    Args:
        model: an open_clip architecture name (``open_clip.list_models()``), e.g. "ViT-B-32".
        pretrained: the weights. An open_clip pretrained tag ("openai", "laion2b_s34b_b79k", ...;
            downloaded by open_clip unless already in the Hugging Face cache), a path to a local
            checkpoint file (a state dict saved with ``torch.save`` or as ``.safetensors``; loaded
            with ``weights_only=True``), or None for random weights (tests only; warns).
        positive, negative: prompt lists; give both, or neither and use ``prompts``.
        prompts: a preset name (``prompts.list_prompt_sets()``), a ``PromptSet`` or a dict with
            "positive" and "negative". Default, when no prompts are given at all: "racing-v1".
        mode: "decoupled" (independent r and c) or "coupled" (one softmax, r + c = 1).
        device: "auto" (CUDA when available, else CPU), or a torch device such as "cpu", "cuda:1".
        precision: "fp32", "fp16" or "bf16"; None means fp16 on CUDA and fp32 on CPU.
        batch_size: the most frames sent through the model at once; larger batches are split.
        resize_mode: how a frame of another shape becomes the model's input: "squash" (the
            default: the whole view, both sides resized, as ``RenderFrame`` frames always were),
            or None for the model's own preprocess config (CLIP's: shortest side, then center
            crop, exactly open_clip's eval transform); "shortest" and "longest" name those.
        cache_dir: Hugging Face cache folder to look in (and download into) for tagged weights;
            None uses the default (``HF_HOME``, or ``~/.cache/huggingface``).

    Attributes:
        model_name, pretrained, mode, batch_size, precision, cache_dir: the arguments as given
            (``precision`` resolved); ``model`` is the loaded, frozen ``torch.nn.Module``.
        prompts: the resolved ``PromptSet``. device: the resolved ``torch.device``.
        preprocess: the ``BatchPreprocess`` built from the model's own preprocess config (with
            ``resize_mode`` applied).
        resizes_frames: True: ``score`` takes frames of any size and resizes them itself
            (antialiased, batched in torch on ``device``), so ``RenderFrame``'s deferred frames
            reach it as rendered.
        logit_scale: ``exp(model.logit_scale)``, the coupled mode's softmax temperature.
        input_dtype: the dtype pixels are given to the image tower in.

    A tag whose weights were trained with QuickGELU (OpenAI's) gets it, where open_clip itself
    only warns. A checkpoint *file* of OpenAI weights needs the "-quickgelu" architecture
    ("ViT-B-32-quickgelu"), since a state dict does not record its activation.

    Example:
        >>> import numpy as np
        >>> scorer = CLIPScorer("ViT-B-32", pretrained="openai", prompts="driving")  # doctest: +SKIP
        >>> s = scorer.score(np.zeros((4, 150, 600, 3), dtype=np.uint8))  # doctest: +SKIP
        >>> s.reward.shape, s.cost.shape, s.margin.shape  # doctest: +SKIP
        ((4,), (4,), (4,))
    """

    #: ``score`` resizes frames of any size itself (see ``RenderFrame``'s ``defer_resize``).
    resizes_frames = True

    def __init__(
        self,
        model: str = "ViT-B-32",
        pretrained: str | os.PathLike | None = "openai",
        positive: Sequence[str] | None = None,
        negative: Sequence[str] | None = None,
        *,
        prompts: PromptSpec | None = None,
        mode: str = "decoupled",
        device: str | torch.device = "auto",
        precision: str | None = None,
        batch_size: int = 64,
        cache_dir: str | os.PathLike | None = None,
        resize_mode: str | None = "squash",
    ) -> None:
        # Everything cheap is checked before the (slow) model is built.
        prompt_set = _resolve_prompts(prompts, positive, negative)
        _check_mode(mode)
        _check_batch_size(batch_size)
        _check_resize_mode(resize_mode)
        torch_device = _resolve_device(device)
        precision = _resolve_precision(precision, torch_device)
        if not isinstance(model, str) or not model:
            raise ValueError(f"model must be an open_clip architecture name such as 'ViT-B-32', got {model!r}")

        clip_model = _create_model(model, pretrained, torch_device, precision, cache_dir)
        clip_model.requires_grad_(False)  # frozen: the scorer never trains it
        tokenizer = open_clip.get_tokenizer(model)

        self.model_name = model
        self.pretrained = pretrained
        self.precision = precision
        self.cache_dir = cache_dir
        preprocess = _with_resize_mode(BatchPreprocess.from_model(clip_model), resize_mode)
        self._setup(clip_model, tokenizer, prompt_set, mode, batch_size, preprocess)

    @classmethod
    def from_model(
        cls,
        model: torch.nn.Module,
        tokenizer: Callable[[list[str]], torch.Tensor],
        positive: Sequence[str] | None = None,
        negative: Sequence[str] | None = None,
        *,
        prompts: PromptSpec | None = None,
        mode: str = "decoupled",
        batch_size: int = 64,
        preprocess: BatchPreprocess | None = None,
        resize_mode: str | None = "squash",
    ) -> "CLIPScorer":
        """Build a scorer around an open_clip model that is already loaded.

        The model stays on its device and in its dtype, and is put in eval mode. Preprocessing
        follows the model's own ``preprocess_cfg`` with ``resize_mode`` applied (as in the
        constructor), unless ``preprocess`` is given, which is used as it is. ``model_name``,
        ``pretrained``, ``precision`` and ``cache_dir`` are None on such a scorer.

        Example:
            >>> import open_clip
            >>> clip = open_clip.create_model("ViT-B-32", pretrained=None)  # doctest: +SKIP
            >>> scorer = CLIPScorer.from_model(clip, open_clip.get_tokenizer("ViT-B-32"),
            ...                                prompts="robot")  # doctest: +SKIP
        """
        prompt_set = _resolve_prompts(prompts, positive, negative)
        _check_mode(mode)
        _check_batch_size(batch_size)
        _check_resize_mode(resize_mode)
        for method in ("encode_image", "encode_text", "logit_scale"):
            if not hasattr(model, method):
                raise TypeError(f"model must be an open_clip CLIP model (with {method}), got {type(model).__name__}")
        if not callable(tokenizer):
            raise TypeError(
                f"tokenizer must be callable (open_clip.get_tokenizer(name)), got {type(tokenizer).__name__}"
            )
        if preprocess is not None and not isinstance(preprocess, BatchPreprocess):
            raise TypeError(f"preprocess must be a BatchPreprocess, got {type(preprocess).__name__}")
        scorer = cls.__new__(cls)
        scorer.model_name = None
        scorer.pretrained = None
        scorer.precision = None
        scorer.cache_dir = None
        if preprocess is None:
            preprocess = _with_resize_mode(BatchPreprocess.from_model(model), resize_mode)
        scorer._setup(model, tokenizer, prompt_set, mode, batch_size, preprocess)
        return scorer

    def _setup(
        self,
        model: torch.nn.Module,
        tokenizer: Callable[[list[str]], torch.Tensor],
        prompt_set: PromptSet,
        mode: str,
        batch_size: int,
        preprocess: BatchPreprocess,
    ) -> None:
        model.eval()
        first_param = next(model.parameters())
        self.model = model
        self.tokenizer = tokenizer
        self.prompts = prompt_set
        self.mode = mode
        self.batch_size = int(batch_size)
        self.preprocess = preprocess
        self.device = first_param.device
        self.input_dtype = _image_input_dtype(model)
        with torch.inference_mode():
            # open_clip's CLIP.forward multiplies by exp(logit_scale) without clamping; so does this.
            self.logit_scale = float(model.logit_scale.exp().float())
            tokens = tokenizer(list(prompt_set.prompts)).to(self.device)
            text = F.normalize(model.encode_text(tokens).float(), dim=-1)
        n_pos = len(prompt_set.positive)
        self._n_positive = n_pos
        self._text_features = text  # (K + L, D), positives first
        self._positive_features = text[:n_pos]
        self._negative_features = text[n_pos:]

    # --- read-only views of the cached text side ----------------------------------------------

    @property
    def positive_features(self) -> torch.Tensor:
        """A copy of the cached unit-norm positive text features, shape (K, D), float32.

        Example:
            >>> scorer.positive_features.shape  # doctest: +SKIP
            torch.Size([4, 512])
        """
        return self._positive_features.clone()

    @property
    def negative_features(self) -> torch.Tensor:
        """A copy of the cached unit-norm negative text features, shape (L, D), float32.

        Example:
            >>> scorer.negative_features.norm(dim=-1)  # doctest: +SKIP
            tensor([1.0000, 1.0000, 1.0000, 1.0000])
        """
        return self._negative_features.clone()

    # --- scoring ------------------------------------------------------------------------------

    def cosines(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cosine similarities of each frame to each prompt: (N, K) positive and (N, L) negative.

        Example:
            >>> pos, neg = scorer.cosines(np.zeros((2, 224, 224, 3), np.uint8))  # doctest: +SKIP
            >>> pos.shape, neg.shape  # doctest: +SKIP
            ((2, 4), (2, 4))
        """
        frames = validate_frames(frames)
        chunks = []
        with torch.inference_mode():
            for start in range(0, len(frames), self.batch_size):
                pixels = self.preprocess(
                    frames[start : start + self.batch_size], device=self.device, dtype=self.input_dtype
                )
                image = F.normalize(self.model.encode_image(pixels).float(), dim=-1)
                chunks.append((image @ self._text_features.T).double().cpu())
        cos = torch.cat(chunks).numpy()
        return cos[:, : self._n_positive], cos[:, self._n_positive :]

    def score(self, frames: np.ndarray) -> Scores:
        """Score a uint8 batch (N, H, W, 3) of RGB frames of any size.

        Returns ``Scores`` of float64 arrays (N,): reward and cost in [0, 1], and the margin.

        Example:
            >>> s = scorer.score(np.zeros((3, 150, 600, 3), np.uint8))  # doctest: +SKIP
            >>> len(s)  # doctest: +SKIP
            3
        """
        pos, neg = self.cosines(frames)
        margin = pos.mean(axis=1) - neg.mean(axis=1)
        if self.mode == "decoupled":
            reward = ((pos + 1.0) / 2.0).mean(axis=1)
            cost = ((neg + 1.0) / 2.0).mean(axis=1)
        else:  # "coupled", the only other mode _check_mode lets through
            logits = self.logit_scale * np.concatenate([pos, neg], axis=1)
            logits -= logits.max(axis=1, keepdims=True)  # stable softmax
            weights = np.exp(logits)
            weights /= weights.sum(axis=1, keepdims=True)
            reward = weights[:, : self._n_positive].sum(axis=1)
            cost = weights[:, self._n_positive :].sum(axis=1)
        return Scores(reward=reward, cost=cost, margin=margin)

    def __repr__(self) -> str:
        source = (
            f"model={self.model_name!r}, pretrained={str(self.pretrained) if self.pretrained is not None else None!r}"
            if self.model_name is not None
            else f"model={type(self.model).__name__} (from_model)"
        )
        return (
            f"CLIPScorer({source}, mode={self.mode!r}, prompts={self.prompts.name!r}, "
            f"device={str(self.device)!r}, batch_size={self.batch_size})"
        )


# --- argument checks --------------------------------------------------------------------------


def _resolve_prompts(
    prompts: PromptSpec | None, positive: Sequence[str] | None, negative: Sequence[str] | None
) -> PromptSet:
    if prompts is not None and (positive is not None or negative is not None):
        raise ValueError("give either prompts=... or positive=/negative=, not both")
    if (positive is None) != (negative is None):
        given, missing = ("positive", "negative") if negative is None else ("negative", "positive")
        raise ValueError(f"{given} prompts were given without {missing} prompts; give both lists")
    if positive is not None:
        return PromptSet(positive, negative, name="custom")  # type: ignore[arg-type]
    return get_prompts(DEFAULT_PROMPTS if prompts is None else prompts)


_RESIZE_MODES = ("squash", "shortest", "longest")


def _check_resize_mode(resize_mode: str | None) -> None:
    if resize_mode is not None and resize_mode not in _RESIZE_MODES:
        raise ValueError(
            f"resize_mode must be one of {_RESIZE_MODES} or None (the model's own preprocess config), got {resize_mode!r}"
        )


def _with_resize_mode(preprocess: BatchPreprocess, resize_mode: str | None) -> BatchPreprocess:
    if resize_mode is None:
        return preprocess
    return dataclasses.replace(preprocess, resize_mode=resize_mode)


def _check_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


def _check_batch_size(batch_size: int) -> None:
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer, got {batch_size!r}")


def _resolve_device(device: str | torch.device) -> torch.device:
    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError) as error:
        raise ValueError(
            f"device must be 'auto' or a torch device such as 'cpu' or 'cuda:0', got {device!r}"
        ) from error
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} but torch.cuda.is_available() is False; use device='cpu' or 'auto'")
    return resolved


def _resolve_precision(precision: str | None, device: torch.device) -> str:
    if precision is None:
        return "fp16" if device.type == "cuda" else "fp32"
    if precision not in _PRECISIONS:
        raise ValueError(f"precision must be one of {_PRECISIONS} or None (auto), got {precision!r}")
    return precision


def _image_input_dtype(model: torch.nn.Module) -> torch.dtype:
    # Low-precision open_clip models keep some parameters (norms) in fp32; the patch embedding's
    # weight is what the pixels meet first.
    conv = getattr(getattr(model, "visual", None), "conv1", None)
    if isinstance(conv, torch.nn.Module) and getattr(conv, "weight", None) is not None:
        return conv.weight.dtype
    return next(model.visual.parameters()).dtype


# --- model creation and weight resolution -----------------------------------------------------


def _create_model(
    model: str,
    pretrained: str | os.PathLike | None,
    device: torch.device,
    precision: str,
    cache_dir: str | os.PathLike | None,
) -> torch.nn.Module:
    if ":" in model.split("/")[0]:
        raise ValueError(
            f"model {model!r} names a schema (hf-hub:, local-dir:); build it with open_clip.create_model "
            "and pass it to CLIPScorer.from_model(model, tokenizer, ...)"
        )
    arch = model.replace("/", "-")  # open_clip accepts "ViT-B/32" for "ViT-B-32"
    if open_clip.get_model_config(arch) is None:
        raise ValueError(
            f"unknown open_clip architecture {model!r}; see open_clip.list_models() "
            "(or register a config with open_clip.add_model_config)"
        )
    common = dict(device=device, precision=precision)
    if pretrained is None:
        warnings.warn(
            f"CLIPScorer: pretrained=None builds {model} with random weights; its scores mean nothing "
            "(use this for tests only)",
            UserWarning,
            stacklevel=3,
        )
        return open_clip.create_model(model, pretrained=None, **common)

    if not isinstance(pretrained, (str, os.PathLike)):
        raise TypeError(f"pretrained must be a tag, a checkpoint path or None, got {type(pretrained).__name__}")
    text = os.fspath(pretrained)
    tag_cfg = open_clip.get_pretrained_cfg(arch, text) if isinstance(pretrained, str) else {}
    if tag_cfg:
        return _create_from_tag(model, text, tag_cfg, cache_dir, common)

    path = Path(text).expanduser()
    if path.is_file():
        return _create_from_file(model, path, common)
    if path.is_dir():
        raise FileNotFoundError(
            f"pretrained={text!r} is a directory; pass the checkpoint file inside it "
            "(e.g. .../open_clip_model.safetensors)"
        )
    if isinstance(pretrained, os.PathLike) or os.sep in text or "/" in text or text.endswith(_CHECKPOINT_SUFFIXES):
        raise FileNotFoundError(f"pretrained checkpoint file not found: {path}")
    tags = open_clip.list_pretrained_tags_by_model(arch)
    raise ValueError(
        f"pretrained={text!r} is neither an open_clip tag for {model!r} (known: {tags}) nor an existing "
        "checkpoint file"
    )


def _create_from_file(model: str, path: Path, common: dict[str, Any]) -> torch.nn.Module:
    try:
        # open_clip loads .safetensors with safetensors and anything else with
        # torch.load(weights_only=True): a checkpoint cannot run code on load.
        return open_clip.create_model(model, pretrained=str(path), weights_only=True, **common)
    except Exception as error:
        what = " ".join(str(error).split()) or type(error).__name__
        if _file_is_at_fault(error):
            what = what if len(what) <= 200 else what[:197] + "..."
            raise CheckpointFileError(
                f"could not load checkpoint {path} into open_clip {model!r} ({what}): the file is damaged or "
                "holds no state dict of this architecture; re-download or re-export it (torch.save(model."
                "state_dict(), path), or a .safetensors file; a TorchScript archive or a pickled module does not "
                "load with weights_only=True), or pass another file"
            ) from error
        raise RuntimeError(
            f"could not load checkpoint {path} into open_clip {model!r}: {what}. The file must hold a "
            f"state dict of this architecture (torch.save(model.state_dict(), path), or a .safetensors "
            "file); a TorchScript archive or a pickled module does not load with weights_only=True"
        ) from error


def _create_from_tag(
    model: str, tag: str, tag_cfg: dict[str, Any], cache_dir: str | os.PathLike | None, common: dict[str, Any]
) -> torch.nn.Module:
    # open_clip only warns when a tag was trained with QuickGELU and the architecture is not;
    # the features would be wrong, so the tag's activation is used.
    quick_gelu = bool(tag_cfg.get("quick_gelu", False))
    cached = _cached_checkpoint(tag_cfg, cache_dir)
    if cached is not None:
        # Loaded as a file, the tag's preprocessing would fall back to open_clip's defaults; keep it.
        overrides = {k: tag_cfg[k] for k in ("mean", "std", "interpolation", "resize_mode") if k in tag_cfg}
        return open_clip.create_model(
            model,
            pretrained=cached,
            weights_only=True,
            force_quick_gelu=quick_gelu,
            force_preprocess_cfg=overrides,
            **common,
        )
    reason = why_no_download()
    if reason is not None:
        raise PretrainedWeightsUnavailable(_unavailable_message(model, tag, tag_cfg, reason), model=model, tag=tag,
                                           reason=reason)
    try:
        return open_clip.create_model(
            model,
            pretrained=tag,
            force_quick_gelu=quick_gelu,
            cache_dir=None if cache_dir is None else os.fspath(cache_dir),
            **common,
        )
    except (OSError, RuntimeError) as error:
        reason = f"download failed: {error}"
        raise PretrainedWeightsUnavailable(_unavailable_message(model, tag, tag_cfg, reason), model=model, tag=tag,
                                           reason=reason) from error


def _hub_file(tag_cfg: dict[str, Any]) -> tuple[str, str] | None:
    """(repo, filename) of a tag's weights on the Hugging Face hub, as open_clip reads it."""
    hub = tag_cfg.get("hf_hub", "")
    if not hub:
        return None
    # open_clip's convention: "org/repo/file", or "org/repo/" for its default weights file.
    repo, filename = os.path.split(hub)
    return repo, filename or HF_WEIGHTS_NAME


def _hub_candidates(filename: str) -> list[str]:
    # open_clip asks the hub for a .safetensors twin first, then for the named file.
    stem, suffix = os.path.splitext(filename)
    if filename == HF_WEIGHTS_NAME:
        return [HF_SAFE_WEIGHTS_NAME, filename]
    if suffix in (".bin", ".pth"):
        return [stem + ".safetensors", filename]
    return [filename]


def _cached_checkpoint(tag_cfg: dict[str, Any], cache_dir: str | os.PathLike | None) -> str | None:
    """The tag's weights file in the Hugging Face cache, or None; never touches the network."""
    hub = _hub_file(tag_cfg)
    if hub is None:
        return None
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:
        return None
    repo, filename = hub
    for name in _hub_candidates(filename):
        found = try_to_load_from_cache(repo, name, cache_dir=None if cache_dir is None else os.fspath(cache_dir))
        if isinstance(found, str) and os.path.isfile(found):
            return found
    return None


def _unavailable_message(model: str, tag: str, tag_cfg: dict[str, Any], reason: str) -> str:
    hub = _hub_file(tag_cfg)
    if hub is not None:
        files = " or ".join(repr(name) for name in _hub_candidates(hub[1]))
        where = f"Hugging Face repo {hub[0]!r}, file {files}"
    else:
        where = f"URL {tag_cfg.get('url', '?')}"
    return (
        f"pretrained weights {tag!r} for {model!r} are not cached on this machine and cannot be "
        f"downloaded: {reason}. The weights are the {where}. Provide them in one of two ways: "
        f"(1) a local checkpoint file: CLIPScorer({model!r}, pretrained='/path/to/open_clip_model.safetensors')"
        " - make it on a machine with internet, e.g. from its Hugging Face cache after "
        f"open_clip.create_model({model!r}, pretrained={tag!r}), or with torch.save(model.state_dict(), path)"
        + (
            f" (these weights use QuickGELU: load the file with model='{model}-quickgelu')"
            if tag_cfg.get("quick_gelu") and not model.endswith("-quickgelu")
            else ""
        )
        + "; or (2) run where the Hugging Face cache already holds them, or copy that cache here and "
        "point HF_HOME (or cache_dir=) at it."
    )
