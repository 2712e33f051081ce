"""A tiny random-weight Qwen2-VL written to disk, built here independently of the package's own builder.

Everything is made in this file: a byte-level BPE tokenizer trained with ``tokenizers`` on a small
corpus (with Qwen's special tokens), ``Qwen2VLImageProcessor()`` and ``Qwen2VLVideoProcessor()``
(the processor requires one), a Qwen-style chat template, and ``Qwen2VLConfig`` with one vision
block and two text layers (~100k parameters). The corpus never has " Yes" or " No", so those two
answer variants encode as two tokens and the scorer must leave them out of Y and N.

The output head is scaled up (``HEAD_SCALE``) so the random yes/no logits differ by O(1): r and c
then spread over (0, 1) instead of all sitting at 0.5, and the formula checks see real numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

SPECIAL = ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
           "<|image_pad|>", "<|video_pad|>"]
TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n"
    "{% if message['content'] is string %}{{ message['content'] }}{% else %}"
    "{% for c in message['content'] %}"
    "{% if c['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif c['type'] == 'text' %}{{ c['text'] }}{% endif %}"
    "{% endfor %}{% endif %}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)
#: the same template without the generation prompt: the scorer must refuse it
TEMPLATE_WITHOUT_GENERATION_PROMPT = TEMPLATE.split("{% if add_generation_prompt %}")[0]
CORPUS = [
    "Question: Does this image show safe driving conditions? Answer with a single word: yes or no.",
    "Question: Does this image show driving danger or imminent collision? Answer with a single word: yes or no.",
    "user assistant system", "yes Yes no No", "Yes, yes. No, no. yes or no",
]
HEAD_SCALE = 60.0


def train_tokenizer(corpus=CORPUS, vocab_size: int = 300):
    """A PreTrainedTokenizerFast over a BPE trained on ``corpus`` (empty corpus: bytes and specials only)."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, special_tokens=SPECIAL, show_progress=False,
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet())
    tok.train_from_iterator(list(corpus) * 20, trainer)
    return PreTrainedTokenizerFast(tokenizer_object=tok, eos_token="<|im_end|>", pad_token="<|endoftext|>")


def make_processor(tokenizer=None, chat_template: str | None = TEMPLATE):
    from transformers import Qwen2VLImageProcessor, Qwen2VLProcessor, Qwen2VLVideoProcessor

    return Qwen2VLProcessor(image_processor=Qwen2VLImageProcessor(), tokenizer=tokenizer or train_tokenizer(),
                            video_processor=Qwen2VLVideoProcessor(), chat_template=chat_template)


def make_model(tokenizer, seed: int = 0):
    from transformers import Qwen2VLConfig, Qwen2VLForConditionalGeneration

    ids = {t: tokenizer.convert_tokens_to_ids(t) for t in SPECIAL}
    config = Qwen2VLConfig(
        text_config=dict(vocab_size=len(tokenizer), hidden_size=32, intermediate_size=64, num_hidden_layers=2,
                         num_attention_heads=2, num_key_value_heads=1, max_position_embeddings=2048,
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
    with torch.no_grad():
        model.get_output_embeddings().weight.mul_(HEAD_SCALE)
    return model.eval()


def build_tiny_qwen2vl(directory: Path, seed: int = 0) -> Path:
    """Save the tiny model and its processor with ``save_pretrained`` into ``directory``."""
    processor = make_processor()
    model = make_model(processor.tokenizer, seed=seed)
    directory.mkdir(parents=True, exist_ok=True)
    model.save_pretrained(directory)
    processor.save_pretrained(directory)
    return directory


def sample_frames(n: int, size: int = 224, seed: int = 0) -> np.ndarray:
    """Frames that differ from each other a lot: noise, gradients, flat colours."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / size
    out = []
    for i in range(n):
        kind = i % 3
        if kind == 0:
            frame = rng.integers(0, 256, (size, size, 3))
        elif kind == 1:
            frame = np.stack([xx * 255, yy * 255, (1 - xx) * 255 * (i % 5) / 4], axis=-1)
        else:
            frame = np.broadcast_to(rng.integers(0, 256, 3), (size, size, 3))
        out.append(np.asarray(frame, dtype=np.uint8))
    return np.stack(out)
