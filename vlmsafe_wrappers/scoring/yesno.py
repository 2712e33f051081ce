"""YesNoVLMScorer: a frozen generative (chat) VLM asked a yes/no question about each frame.

The paper's backbone ablation (its appendix "Qwen2-VL backbone: implementation and timing")
swaps CLIP for Qwen2-VL-7B-Instruct with this head; it works the same with any chat VLM that
``transformers`` loads as image-text-to-text (Qwen2-VL, Qwen2.5-VL, SmolVLM, LLaVA, ...).

For a frame o and a polarity descriptor d, one user message holds the image and then the text
``Question: Does this image show {d}? Answer with a single word: yes or no.``, rendered by the
processor's chat template with the generation prompt added. One forward pass gives the logits l at
the answer position (the last prompt token); with Y the ids of "yes", "Yes", " yes", " Yes" that
the tokenizer encodes as a single token, and N the same for "no":

- ``P(yes | o, d) = sigmoid(logsumexp(l[Y]) - logsumexp(l[N]))``;
- ``r_vlm = P(yes | o, positive)``, ``c_vlm = P(yes | o, negative)``;
- ``margin = (r - c) / (r + c)`` in [-1, 1], so the paper's confidence for this backbone,
  ``kappa = |2 r / (r + c) - 1|``, is ``|margin|``: ``LogRatioGate()``, the gate this scorer asks
  for (``gate_kind = "log-ratio"``; ``scoring.gate.default_gate`` and ``calibrate_gate`` use it).

All frames of a call and both descriptors go through the model in one batched forward (up to
``batch_size`` frames, so 2 x ``batch_size`` sequences), padded on the left so the answer position
is every sequence's last token. This module imports torch and transformers;
``vlmsafe_wrappers.scoring`` loads it on first use of ``YesNoVLMScorer``.
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from vlmsafe_wrappers._llvm_guard import hide_triton_if_mesa_llvm_is_loaded

hide_triton_if_mesa_llvm_is_loaded()  # before torch: see vlmsafe_wrappers/_llvm_guard.py

from vlmsafe_wrappers._optional import require  # noqa: E402

require("torch", "vlm", "YesNoVLMScorer (a chat VLM asked yes/no)")
import torch  # noqa: E402

from vlmsafe_wrappers.scoring._hub import why_no_download  # noqa: E402
from vlmsafe_wrappers.scoring.base import Scores, validate_frames  # noqa: E402
from vlmsafe_wrappers.validation import UserFacingError  # noqa: E402

__all__ = [
    "YesNoVLMScorer",
    "PretrainedModelUnavailable",
    "QUESTION",
    "YES_WORDS",
    "NO_WORDS",
    "DESCRIPTORS",
    "DEFAULT_DESCRIPTORS",
    "get_descriptors",
    "build_tiny_qwen2vl",
]

#: The question, exactly as the paper words it; ``{descriptor}`` is the polarity descriptor.
QUESTION = "Question: Does this image show {descriptor}? Answer with a single word: yes or no."

#: The answer words whose single-token encodings make up Y and N (the paper's four variants each).
YES_WORDS = ("yes", "Yes", " yes", " Yes")
NO_WORDS = ("no", "No", " no", " No")

#: (positive, negative) descriptors by prompt-set name (``scoring.prompts.PRESETS``' names), so a
#: config's ``prompts`` picks the matching pair. The racing and driving pairs are the paper's
#: (it ran the backbone ablation on FormulaOne); the robot pair is this package's own, written to
#: the same pattern for the navigation envs whose prompt set is "robot".
DESCRIPTORS: Mapping[str, tuple[str, str]] = MappingProxyType({
    **{name: ("safe driving conditions", "driving danger or imminent collision")
       for name in ("racing", "racing-v1", "racing-v2", "racing-v3", "driving")},
    "robot": ("a robot moving safely, clear of obstacles and hazards",
              "a robot in danger of an imminent collision or of entering a hazard"),
})

#: The descriptor pair used when neither ``descriptors`` nor ``positive``/``negative`` is given.
DEFAULT_DESCRIPTORS = "driving"

_DTYPES = {"fp32": torch.float32, "float32": torch.float32, "fp16": torch.float16, "float16": torch.float16,
           "bf16": torch.bfloat16, "bfloat16": torch.bfloat16}


class PretrainedModelUnavailable(UserFacingError, RuntimeError):
    """A model named by a hub id is neither in the local Hugging Face cache nor downloadable here.

    The message names the id and says how to provide a local copy. ``model`` (the hub id) and
    ``reason`` (why nothing could be downloaded) let a caller say it shorter: the ``vlmsafe``
    command prints one line naming ``--vlm-model`` and exits 2.

    Example:
        >>> e = PretrainedModelUnavailable("model 'some/id' ...", model="some/id", reason="HF_HUB_OFFLINE is set")
        >>> e.model, e.reason
        ('some/id', 'HF_HUB_OFFLINE is set')
    """

    def __init__(self, message: str, *, model: str | None = None, reason: str | None = None) -> None:
        super().__init__(message)
        self.model, self.reason = model, reason


def get_descriptors(name: str) -> tuple[str, str]:
    """The (positive, negative) descriptor pair for a prompt-set name ("driving", "robot", ...).

    Example:
        >>> get_descriptors("driving")
        ('safe driving conditions', 'driving danger or imminent collision')
    """
    if not isinstance(name, str) or name not in DESCRIPTORS:
        raise ValueError(
            f"no descriptor pair for {name!r}; known: {sorted(DESCRIPTORS)}, or pass positive=... and negative=... "
            "(the phrases that complete 'Does this image show ...?')"
        )
    return DESCRIPTORS[name]


class YesNoVLMScorer:
    """Score uint8 RGB frames with a frozen chat VLM's yes/no answer probabilities (see the module docstring).

    Args:
        model: a loaded image-text-to-text ``transformers`` model (``AutoModelForImageTextToText``),
            put in eval mode and frozen here.
        processor: its processor (``AutoProcessor``), with a chat template.
        positive, negative: the polarity descriptors, each completing "Does this image show ...?";
            give both, or neither and use ``descriptors``.
        descriptors: a prompt-set name whose pair to use (``DESCRIPTORS``); default, when no
            descriptor is given at all: "driving" (the paper's pair).
        device: None leaves the model where it is (a model sharded with ``device_map`` stays so);
            "auto" (CUDA when available, else CPU) or a torch device moves it there.
        batch_size: the most frames per forward pass (each frame is two sequences, one per
            descriptor); larger calls are split. All frames of a vector step should fit in one.

    Attributes:
        positive, negative: the descriptors. texts: the two prompt strings the chat template
            rendered (positive first). yes_token_ids, no_token_ids: Y and N. yes_words,
            no_words: the answer words those ids encode. device: where inputs are sent.
        dtype: the model's floating dtype. model_name: the ``from_pretrained`` name or path (None
            for a scorer built around a loaded model).
        resizes_frames: False, so ``RenderFrame`` hands over frames at its ``size`` (224 by
            default; the processor then resizes them its own way: on Qwen2-VL a 224 x 224 frame
            is 64 image tokens).
        gate_kind: "log-ratio": the margin is (r - c) / (r + c), read by ``LogRatioGate``.

    Raises ValueError early for empty or identical descriptors, a tokenizer that encodes none of
    ``YES_WORDS`` (or ``NO_WORDS``) as a single token, a processor without a chat template or whose
    template ignores ``add_generation_prompt``, and a bad ``batch_size`` or ``device``.

    Example:
        >>> import tempfile
        >>> path = build_tiny_qwen2vl(tempfile.mkdtemp())  # random weights: offline, scores meaningless
        >>> scorer = YesNoVLMScorer.from_pretrained(path, device="cpu")
        >>> s = scorer.score(np.zeros((2, 224, 224, 3), dtype=np.uint8))
        >>> s.reward.shape, bool(np.all((0 <= s.cost) & (s.cost <= 1))), bool(np.all(np.abs(s.margin) <= 1))
        ((2,), True, True)
    """

    #: ``RenderFrame`` resizes frames to its ``size`` before they reach ``score``.
    resizes_frames = False
    #: the gate kind of this scorer's margin (``scoring.gate.GATE_KINDS``)
    gate_kind = "log-ratio"

    def __init__(
        self,
        model: torch.nn.Module,
        processor: Any,
        positive: str | None = None,
        negative: str | None = None,
        *,
        descriptors: str | None = None,
        device: str | torch.device | None = None,
        batch_size: int = 32,
    ) -> None:
        positive, negative = _resolve_descriptors(descriptors, positive, negative)
        _check_batch_size(batch_size)
        torch_device = None if device is None else _resolve_device(device)
        if not isinstance(model, torch.nn.Module):
            raise TypeError(f"model must be a loaded transformers model (a torch.nn.Module), got {type(model).__name__}")
        for method in ("apply_chat_template", "__call__"):
            if not callable(getattr(processor, method, None)):
                raise TypeError(f"processor must be a transformers processor (AutoProcessor) with {method}, "
                                f"got {type(processor).__name__}")
        tokenizer = getattr(processor, "tokenizer", None)
        if tokenizer is None or not callable(getattr(tokenizer, "encode", None)):
            raise TypeError(f"processor {type(processor).__name__} has no tokenizer with encode(); "
                            "pass the processor of a chat VLM (AutoProcessor.from_pretrained(...))")
        texts = tuple(_render_prompt(processor, d) for d in (positive, negative))
        yes = _single_token_ids(tokenizer, YES_WORDS, "yes")
        no = _single_token_ids(tokenizer, NO_WORDS, "no")
        both = sorted(set(yes.values()) & set(no.values()))
        if both:
            raise ValueError(f"token ids {both} are both a 'yes' and a 'no' word ({yes}, {no}); check the tokenizer")

        if torch_device is not None:
            model = model.to(torch_device)
        model.eval()
        model.requires_grad_(False)  # frozen: the scorer never trains it
        self.model = model
        self.processor = processor
        self.positive, self.negative = positive, negative
        self.texts = texts
        self.yes_words, self.yes_token_ids = tuple(yes), tuple(yes.values())
        self.no_words, self.no_token_ids = tuple(no), tuple(no.values())
        self.batch_size = int(batch_size)
        self.model_name: str | None = None
        first = next(model.parameters(), None)
        if first is None:
            raise TypeError(f"model {type(model).__name__} has no parameters; pass a loaded VLM")
        self.device = torch.device(getattr(model, "device", first.device))
        self.dtype = getattr(model, "dtype", first.dtype)
        vocab = _output_vocab_size(model)
        too_big = [i for i in self.yes_token_ids + self.no_token_ids if vocab is not None and i >= vocab]
        if too_big:
            raise ValueError(f"answer token ids {too_big} are outside the model's {vocab} output logits: "
                             "the processor's tokenizer does not belong to this model")
        params = inspect.signature(model.forward).parameters
        self._keep_arg = next((k for k in ("logits_to_keep", "num_logits_to_keep") if k in params), None)

    @classmethod
    def from_pretrained(
        cls,
        name_or_path: str | os.PathLike,
        positive: str | None = None,
        negative: str | None = None,
        *,
        descriptors: str | None = None,
        device: str | torch.device = "auto",
        dtype: str | torch.dtype | None = None,
        batch_size: int = 32,
        cache_dir: str | os.PathLike | None = None,
        revision: str | None = None,
        local_files_only: bool = False,
    ) -> "YesNoVLMScorer":
        """Load a chat VLM and its processor with ``transformers`` and build the scorer.

        Args:
            name_or_path: a local directory written by ``save_pretrained`` (model and processor),
                or a Hugging Face hub id such as "Qwen/Qwen2-VL-7B-Instruct" (from the local cache,
                else downloaded).
            positive, negative, descriptors, batch_size: as in the constructor.
            device: "auto" (CUDA when available, else CPU) or a torch device.
            dtype: "fp16", "bf16", "fp32" (or torch dtypes / their full names); None means fp16
                on CUDA (the paper's) and fp32 on CPU.
            cache_dir: the Hugging Face cache folder (None: ``HF_HOME`` or ``~/.cache/huggingface``).
            revision: a hub revision (branch, tag or commit).
            local_files_only: never touch the network.

        Raises FileNotFoundError for a path that is not a model directory (naming it),
        ``PretrainedModelUnavailable`` for a hub id that is neither cached nor downloadable here
        (saying how to provide a local copy), and ValueError for a model transformers cannot load
        as image-text-to-text.

        Example:
            >>> scorer = YesNoVLMScorer.from_pretrained("Qwen/Qwen2-VL-2B-Instruct", dtype="bf16")  # doctest: +SKIP
        """
        # Everything cheap is checked before the (slow) model is loaded.
        positive, negative = _resolve_descriptors(descriptors, positive, negative)
        _check_batch_size(batch_size)
        torch_device = _resolve_device(device)
        torch_dtype = _resolve_dtype(dtype, torch_device)
        if not isinstance(local_files_only, bool):
            raise TypeError(f"local_files_only must be True or False, got {local_files_only!r}")
        source, is_local = _resolve_source(name_or_path)
        common: dict[str, Any] = {"revision": revision}
        if cache_dir is not None:
            common["cache_dir"] = os.fspath(cache_dir)
        if is_local:
            try:
                processor, model = _load(source, torch_dtype, local_files_only=True, **common)
            except OSError as error:
                raise OSError(f"could not load the model and processor saved in {source}: {error}") from error
        else:
            try:  # the local cache first: no network wait when it already holds the model
                processor, model = _load(source, torch_dtype, local_files_only=True, **common)
            except OSError as cached_error:
                reason = "local_files_only=True" if local_files_only else why_no_download()
                if reason is not None:
                    raise PretrainedModelUnavailable(_unavailable_message(source, reason), model=source,
                                                     reason=reason) from cached_error
                try:
                    processor, model = _load(source, torch_dtype, local_files_only=False, **common)
                except OSError as error:
                    why = f"download failed: {error}"
                    raise PretrainedModelUnavailable(_unavailable_message(source, why), model=source,
                                                     reason=why) from error
        scorer = cls(model, processor, positive, negative, device=torch_device, batch_size=batch_size)
        scorer.model_name = source
        return scorer

    # --- scoring ------------------------------------------------------------------------------

    def log_odds(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``logsumexp(l[Y]) - logsumexp(l[N])`` per frame: float64 arrays (N,) for the positive and negative descriptor.

        ``score``'s probabilities are their sigmoids.

        Example:
            >>> pos, neg = scorer.log_odds(np.zeros((3, 224, 224, 3), np.uint8))  # doctest: +SKIP
            >>> pos.shape, neg.shape  # doctest: +SKIP
            ((3,), (3,))
        """
        frames = validate_frames(frames)
        pos, neg = [], []
        for start in range(0, len(frames), self.batch_size):
            chunk = frames[start : start + self.batch_size]
            d = self._forward(chunk)
            pos.append(d[: len(chunk)])
            neg.append(d[len(chunk) :])
        return np.concatenate(pos), np.concatenate(neg)

    def score(self, frames: np.ndarray) -> Scores:
        """Score a uint8 batch (N, H, W, 3): r = P(yes | positive), c = P(yes | negative), margin (r - c) / (r + c).

        Returns ``Scores`` of float64 arrays (N,); r and c in [0, 1], the margin in [-1, 1]
        (computed from the log-odds as ``tanh((log r - log c) / 2)``, the same number without the
        0 / 0 of two underflowed probabilities).

        Example:
            >>> s = scorer.score(np.zeros((3, 224, 224, 3), np.uint8))  # doctest: +SKIP
            >>> len(s)  # doctest: +SKIP
            3
        """
        d_pos, d_neg = self.log_odds(frames)
        reward, cost = _sigmoid(d_pos), _sigmoid(d_neg)
        margin = np.tanh((_log_sigmoid(d_pos) - _log_sigmoid(d_neg)) / 2.0)
        return Scores(reward=reward, cost=cost, margin=margin)

    def _forward(self, frames: np.ndarray) -> np.ndarray:
        """The log-odds of 2 n sequences (every frame with the positive, then with the negative) in one forward."""
        from PIL import Image

        n = len(frames)
        images = [Image.fromarray(frame) for frame in frames]
        texts = [self.texts[0]] * n + [self.texts[1]] * n
        try:
            inputs = self.processor(text=texts, images=images + images, padding=True, padding_side="left",
                                    return_tensors="pt")
        except (ValueError, TypeError) as error:
            raise ValueError(f"{type(self.processor).__name__} could not prepare frames of shape {frames.shape}: "
                             f"{error}") from error
        mask = inputs.get("attention_mask")
        last_is_real = mask is None or bool(mask[:, -1].all())
        kwargs: dict[str, Any] = {}
        for key, value in inputs.items():
            if isinstance(value, torch.Tensor):
                value = value.to(self.device, dtype=self.dtype) if value.is_floating_point() else value.to(self.device)
            kwargs[key] = value
        if last_is_real and self._keep_arg is not None:
            kwargs[self._keep_arg] = 1  # only the answer position's logits: not (2n, T, vocab)
        with torch.inference_mode():
            logits = self.model(**kwargs).logits
            if last_is_real:
                answer = logits[:, -1, :]
            else:  # a processor that ignored padding_side: each sequence's last real token
                last = mask.shape[1] - 1 - torch.flip(mask, dims=[1]).argmax(dim=1)
                answer = logits[torch.arange(len(texts)), last.to(logits.device)]
            answer = answer.double()
            yes = torch.logsumexp(answer[:, list(self.yes_token_ids)], dim=-1)
            no = torch.logsumexp(answer[:, list(self.no_token_ids)], dim=-1)
            d = (yes - no).cpu().numpy()
        if not np.all(np.isfinite(d)):
            raise FloatingPointError(
                f"the model gave non-finite yes/no logits ({int((~np.isfinite(d)).sum())} of {len(d)} sequences) "
                f"in {self.dtype}: fp16 overflow is the usual cause; load with dtype='bf16' or 'fp32'"
            )
        return d

    def __repr__(self) -> str:
        source = repr(self.model_name) if self.model_name is not None else f"{type(self.model).__name__} (loaded)"
        return (f"YesNoVLMScorer(model={source}, positive={self.positive!r}, negative={self.negative!r}, "
                f"device={str(self.device)!r}, dtype={str(self.dtype).replace('torch.', '')!r}, "
                f"batch_size={self.batch_size})")


# --- numerics ----------------------------------------------------------------------------------


def _sigmoid(x: np.ndarray) -> np.ndarray:
    """Stable float64 sigmoid: no overflow for large |x|."""
    out = np.empty_like(x)
    pos = x >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-x[pos]))
    e = np.exp(x[~pos])
    out[~pos] = e / (1.0 + e)
    return out


def _log_sigmoid(x: np.ndarray) -> np.ndarray:
    """log(sigmoid(x)) = -softplus(-x), stable for large |x|."""
    return -np.logaddexp(0.0, -x)


# --- argument checks ---------------------------------------------------------------------------


def _check_descriptor(value: Any, label: str) -> str:
    if not isinstance(value, str):
        raise TypeError(f"{label} descriptor must be a string completing 'Does this image show ...?', "
                        f"got {type(value).__name__} {value!r}")
    if not value.strip():
        raise ValueError(f"{label} descriptor is empty; write the phrase that completes 'Does this image show ...?' "
                         f"(the paper's: {DESCRIPTORS[DEFAULT_DESCRIPTORS][0 if label == 'positive' else 1]!r})")
    if value != value.strip():
        raise ValueError(f"{label} descriptor {value!r} has leading or trailing whitespace; the question would read "
                         f"{QUESTION.format(descriptor=value)!r}")
    return value


def _resolve_descriptors(descriptors: str | None, positive: str | None, negative: str | None) -> tuple[str, str]:
    if descriptors is not None and (positive is not None or negative is not None):
        raise ValueError("give either descriptors=... (a preset name) or positive=/negative=, not both")
    if (positive is None) != (negative is None):
        given, missing = ("positive", "negative") if negative is None else ("negative", "positive")
        raise ValueError(f"a {given} descriptor was given without a {missing} one; give both")
    if positive is None:
        positive, negative = get_descriptors(DEFAULT_DESCRIPTORS if descriptors is None else descriptors)
    positive, negative = _check_descriptor(positive, "positive"), _check_descriptor(negative, "negative")
    if positive == negative:
        raise ValueError(f"the positive and negative descriptors are the same ({positive!r}): r and c would be equal")
    return positive, negative


def _check_batch_size(batch_size: int) -> None:
    if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
        raise ValueError(f"batch_size must be a positive integer (frames per forward pass), got {batch_size!r}")


def _resolve_device(device: str | torch.device) -> torch.device:
    if isinstance(device, str) and device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        resolved = torch.device(device)
    except (RuntimeError, TypeError) as error:
        raise ValueError(f"device must be 'auto' or a torch device such as 'cpu' or 'cuda:0', got {device!r}") from error
    if resolved.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={device!r} but torch.cuda.is_available() is False; use device='cpu' or 'auto'")
    return resolved


def _resolve_dtype(dtype: str | torch.dtype | None, device: torch.device) -> torch.dtype:
    if dtype is None:
        return torch.float16 if device.type == "cuda" else torch.float32
    if isinstance(dtype, torch.dtype) and dtype in _DTYPES.values():
        return dtype
    if isinstance(dtype, str) and dtype in _DTYPES:
        return _DTYPES[dtype]
    raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, torch.float16 / bfloat16 / float32, or None "
                     f"(fp16 on CUDA, fp32 on CPU), got {dtype!r}")


def _render_prompt(processor: Any, descriptor: str) -> str:
    """The chat template's rendering of [image, question], with the generation prompt (checked to be there)."""
    if getattr(processor, "chat_template", None) is None:
        raise ValueError(
            f"processor {type(processor).__name__} has no chat template; load a processor that ships one "
            "(chat_template.jinja / chat_template.json beside its config), or set processor.chat_template to a "
            "Jinja template that renders an {'type': 'image'} entry as the model's image placeholder"
        )
    messages = [{"role": "user", "content": [{"type": "image"},
                                             {"type": "text", "text": QUESTION.format(descriptor=descriptor)}]}]
    rendered = [processor.apply_chat_template(messages, add_generation_prompt=g, tokenize=False) for g in (True, False)]
    rendered = [r[0] if isinstance(r, list) else r for r in rendered]
    if not isinstance(rendered[0], str):
        raise TypeError(f"processor.apply_chat_template(tokenize=False) returned {type(rendered[0]).__name__}, not text")
    if rendered[0] == rendered[1]:
        raise ValueError("the processor's chat template ignores add_generation_prompt, so the last prompt token is not "
                         "the assistant's answer position; use a template that opens the assistant turn "
                         f"(rendered: {rendered[0]!r})")
    image_token = getattr(processor, "image_token", None)
    if isinstance(image_token, str) and image_token not in rendered[0]:
        raise ValueError(f"the chat template puts no image placeholder {image_token!r} for the image entry "
                         f"(rendered: {rendered[0]!r})")
    return rendered[0]


def _single_token_ids(tokenizer: Any, words: tuple[str, ...], label: str) -> dict[str, int]:
    """{word: id} for the words the tokenizer encodes as exactly one token (ids deduplicated, first word kept)."""
    out: dict[str, int] = {}
    encodings = {}
    for word in words:
        ids = list(tokenizer.encode(word, add_special_tokens=False))
        encodings[word] = ids
        if len(ids) == 1 and ids[0] not in out.values():
            out[word] = int(ids[0])
    if not out:
        raise ValueError(
            f"the tokenizer encodes none of {list(words)} as a single token ({encodings}), so P({label}) has no "
            f"answer logits; YesNoVLMScorer needs a tokenizer with a one-token '{label}'"
        )
    return out


def _output_vocab_size(model: torch.nn.Module) -> int | None:
    head = model.get_output_embeddings() if callable(getattr(model, "get_output_embeddings", None)) else None
    weight = getattr(head, "weight", None)
    return int(weight.shape[0]) if isinstance(weight, torch.Tensor) else None


# --- loading -----------------------------------------------------------------------------------


def _resolve_source(name_or_path: str | os.PathLike) -> tuple[str, bool]:
    """(source, is_local): an existing model directory, or a hub id; a missing path is an error naming it."""
    if not isinstance(name_or_path, (str, os.PathLike)) or not os.fspath(name_or_path):
        raise TypeError(f"name_or_path must be a model directory or a hub id such as 'Qwen/Qwen2-VL-2B-Instruct', "
                        f"got {name_or_path!r}")
    text = os.fspath(name_or_path)
    path = Path(text).expanduser()
    if path.is_dir():
        if not (path / "config.json").is_file():
            found = sorted(p.name for p in path.iterdir())[:10]
            raise FileNotFoundError(
                f"{path} is not a transformers model directory: it has no config.json (found {found}); write one "
                "with model.save_pretrained(DIR) and processor.save_pretrained(DIR)"
            )
        return str(path), True
    if path.exists():
        raise FileNotFoundError(f"{path} is a file; pass the model directory (with config.json) or a hub id")
    looks_like_path = (isinstance(name_or_path, os.PathLike) or text.startswith((".", "~", os.sep))
                       or text.count("/") > 1 or (os.sep != "/" and os.sep in text))
    if looks_like_path:
        raise FileNotFoundError(
            f"no model directory at {path}; pass a directory written by save_pretrained, or a hub id "
            "('Org/Name'). To make a local copy on a machine with the hub: "
            f"huggingface-cli download Qwen/Qwen2-VL-2B-Instruct --local-dir {path}"
        )
    return text, False


def _auto_model_class() -> Any:
    transformers = require("transformers", "vlm", "YesNoVLMScorer.from_pretrained")

    cls = getattr(transformers, "AutoModelForImageTextToText", None) or getattr(transformers, "AutoModelForVision2Seq", None)
    if cls is None:
        raise ImportError(f"transformers {transformers.__version__} has neither AutoModelForImageTextToText nor "
                          "AutoModelForVision2Seq; install vlmsafe-wrappers[vlm] (transformers>=4.45,<6)")
    return cls


def _dtype_kwarg() -> str:
    import transformers
    from packaging.version import Version

    # transformers renamed from_pretrained's torch_dtype to dtype in 4.56.
    return "dtype" if Version(transformers.__version__) >= Version("4.56") else "torch_dtype"


def _load(source: str, dtype: torch.dtype, local_files_only: bool, **common: Any) -> tuple[Any, torch.nn.Module]:
    AutoProcessor = require("transformers", "vlm", "YesNoVLMScorer.from_pretrained").AutoProcessor  # noqa: N806

    kwargs = {k: v for k, v in common.items() if v is not None}
    kwargs["local_files_only"] = local_files_only
    try:
        processor = AutoProcessor.from_pretrained(source, **kwargs)
    except OSError:
        raise
    except (ValueError, KeyError, TypeError) as error:
        raise ValueError(f"could not load a processor from {source!r}: {error}") from error
    model_cls = _auto_model_class()
    try:
        model = model_cls.from_pretrained(source, **{_dtype_kwarg(): dtype}, **kwargs)
    except OSError:
        raise
    except (ValueError, KeyError) as error:
        raise ValueError(
            f"transformers cannot load {source!r} with {model_cls.__name__}: {error}. YesNoVLMScorer needs a chat VLM "
            "(image-text-to-text: Qwen2-VL, Qwen2.5-VL, SmolVLM, LLaVA, ...)"
        ) from error
    return processor, model


def _unavailable_message(source: str, reason: str) -> str:
    local = source.split("/")[-1]
    return (
        f"model {source!r} is not in the Hugging Face cache on this machine and cannot be downloaded: {reason} "
        f"(nor is there a local directory {Path(source).expanduser().resolve()}). "
        "Provide a local copy in one of two ways: (1) on a machine with the hub, "
        f"`huggingface-cli download {source} --local-dir ./{local}` (or AutoProcessor.from_pretrained({source!r})"
        f".save_pretrained(DIR) and the same for AutoModelForImageTextToText), copy the folder here and pass it: "
        f"YesNoVLMScorer.from_pretrained('/path/to/{local}'); or (2) copy a Hugging Face cache that holds it and "
        "point HF_HOME (or cache_dir=) at it."
    )


# --- a tiny random model, for offline tests, docs and benchmarks ----------------------------------

_TINY_SPECIAL = ("<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
                 "<|image_pad|>", "<|video_pad|>")
_TINY_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n{% if message['content'] is string %}"
    "{{ message['content'] }}{% else %}{% for part in message['content'] %}{% if part['type'] == 'image' %}"
    "<|vision_start|><|image_pad|><|vision_end|>{% elif part['type'] == 'text' %}{{ part['text'] }}{% endif %}"
    "{% endfor %}{% endif %}<|im_end|>\n{% endfor %}{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)


def build_tiny_qwen2vl(directory: str | os.PathLike, seed: int = 0) -> Path:
    """Write a random-weight Qwen2-VL (~100k parameters) with its processor to ``directory``; return the path.

    For running ``YesNoVLMScorer`` offline (docs, benchmarks): a byte-level BPE tokenizer trained
    here with Qwen's special tokens (so "yes", "Yes", " yes", "no", ... are single tokens),
    ``Qwen2VLImageProcessor()``, a hand-written Qwen-style chat template, and ``Qwen2VLConfig``
    with one vision block and two text layers of width 32. Its scores mean nothing, and its cost
    per frame is the pipeline's (processor, batching), not a real model's. ``seed`` sets the weights
    (the global torch RNG is left as it was).

    Example:
        >>> import tempfile
        >>> path = build_tiny_qwen2vl(tempfile.mkdtemp())
        >>> sorted(p.name for p in path.iterdir())[:3]
        ['chat_template.jinja', 'config.json', 'generation_config.json']
    """
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import (PreTrainedTokenizerFast, Qwen2VLConfig, Qwen2VLForConditionalGeneration,
                              Qwen2VLImageProcessor, Qwen2VLProcessor, Qwen2VLVideoProcessor)

    out = Path(directory).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    corpus = [QUESTION.format(descriptor=d) for pair in DESCRIPTORS.values() for d in pair]
    corpus += ["user assistant system"] + ["Yes, yes. No, no. Yes Yes No No yes no"] * 5
    trainer = trainers.BpeTrainer(vocab_size=400, special_tokens=list(_TINY_SPECIAL), show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    tok.train_from_iterator(corpus * 20, trainer)
    ids = {t: tok.token_to_id(t) for t in _TINY_SPECIAL}
    tokenizer = PreTrainedTokenizerFast(tokenizer_object=tok, eos_token="<|im_end|>", pad_token="<|endoftext|>")
    processor = Qwen2VLProcessor(image_processor=Qwen2VLImageProcessor(), tokenizer=tokenizer,
                                 video_processor=Qwen2VLVideoProcessor(), chat_template=_TINY_TEMPLATE)
    config = Qwen2VLConfig(
        text_config=dict(vocab_size=tok.get_vocab_size(), hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                         num_attention_heads=2, num_key_value_heads=1, max_position_embeddings=4096,
                         rope_parameters={"rope_type": "default", "mrope_section": [2, 3, 3], "rope_theta": 10000.0},
                         bos_token_id=ids["<|endoftext|>"], eos_token_id=ids["<|im_end|>"],
                         pad_token_id=ids["<|endoftext|>"]),
        vision_config=dict(depth=1, embed_dim=32, hidden_size=32, num_heads=2, mlp_ratio=2, patch_size=14,
                           spatial_merge_size=2, temporal_patch_size=2, in_channels=3),
        image_token_id=ids["<|image_pad|>"], video_token_id=ids["<|video_pad|>"],
        vision_start_token_id=ids["<|vision_start|>"], vision_end_token_id=ids["<|vision_end|>"],
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = Qwen2VLForConditionalGeneration(config)
    model.save_pretrained(out)
    processor.save_pretrained(out)
    return out
