"""YesNoVLMScorer and LogRatioGate against the paper's formulas, computed here on the model directly.

The reference for every score is this file's own code: the chat template applied to one
[image, question] message, ONE sequence at a time through the tiny Qwen2-VL of helpers_yesno.py
(built and saved independently of the package), the logits of the last prompt token, Y / N from
``tokenizer.encode`` of the four answer variants (single tokens only), then
``P(yes) = expit(logsumexp(l[Y]) - logsumexp(l[N]))`` with scipy. The scorer batches all frames and
both descriptors into one left-padded forward, so agreement also checks the padding and batching.

Tolerance: 1e-5 absolute on r, c and the margin. The reference runs sequences one by one in float32;
batched (left-padded) and single float32 forwards of the tiny model differ by up to 2.2e-6 in the
yes/no log-odds (measured on 36 frames; the x60 head scales float32 rounding up with the logits).
A probability moves by at most 1/4 of a log-odds change and the margin tanh((log r - log c) / 2) by
at most half the sum of both, so 1e-5 holds with a factor of ~4 to spare.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
from PIL import Image
from scipy.special import expit, logsumexp

from helpers_yesno import (TEMPLATE, TEMPLATE_WITHOUT_GENERATION_PROMPT, build_tiny_qwen2vl, make_model,
                           make_processor, sample_frames, train_tokenizer)
from vlmsafe_wrappers.scoring.gate import (GATE_KINDS, ConfidenceGate, LogRatioGate, calibrate_gate,
                                           collect_margins, default_gate, gate_kind)
from vlmsafe_wrappers.scoring.yesno import (DESCRIPTORS, NO_WORDS, QUESTION, YES_WORDS, PretrainedModelUnavailable,
                                            YesNoVLMScorer)

TOL = 1e-5
POSITIVE, NEGATIVE = "safe driving conditions", "driving danger or imminent collision"


@pytest.fixture(scope="session")
def tiny_dir(tmp_path_factory):
    return build_tiny_qwen2vl(tmp_path_factory.mktemp("tiny-qwen2vl"))


@pytest.fixture(scope="session")
def scorer(tiny_dir):
    return YesNoVLMScorer.from_pretrained(tiny_dir, device="cpu")


@pytest.fixture(scope="session")
def reference(tiny_dir):
    """P(yes | frame, descriptor) computed on the model directly, one sequence per forward."""
    from transformers import AutoModelForImageTextToText, AutoProcessor

    processor = AutoProcessor.from_pretrained(tiny_dir, local_files_only=True)
    model = AutoModelForImageTextToText.from_pretrained(tiny_dir, local_files_only=True).eval()
    tok = processor.tokenizer
    yes = sorted({tok.encode(w, add_special_tokens=False)[0] for w in YES_WORDS
                  if len(tok.encode(w, add_special_tokens=False)) == 1})
    no = sorted({tok.encode(w, add_special_tokens=False)[0] for w in NO_WORDS
                 if len(tok.encode(w, add_special_tokens=False)) == 1})

    def p_yes(frame: np.ndarray, descriptor: str) -> float:
        message = [{"role": "user", "content": [
            {"type": "image"},
            {"type": "text", "text": f"Question: Does this image show {descriptor}? Answer with a single word: yes or no."},
        ]}]
        text = processor.apply_chat_template(message, add_generation_prompt=True, tokenize=False)
        inputs = processor(text=[text], images=[Image.fromarray(frame)], return_tensors="pt")
        with torch.inference_mode():
            logits = model(**inputs).logits[0, -1].double().numpy()
        return float(expit(logsumexp(logits[yes]) - logsumexp(logits[no])))

    def scores(frames, positive=POSITIVE, negative=NEGATIVE):
        r = np.array([p_yes(f, positive) for f in frames])
        c = np.array([p_yes(f, negative) for f in frames])
        return r, c, (r - c) / (r + c)

    scores.yes, scores.no = yes, no
    return scores


# --- the formula ----------------------------------------------------------------------------------


def test_scores_are_the_papers_yes_probabilities_computed_on_the_model(scorer, reference):
    frames = sample_frames(6)
    s = scorer.score(frames)
    r, c, m = reference(frames)
    assert s.reward == pytest.approx(r, abs=TOL)
    assert s.cost == pytest.approx(c, abs=TOL)
    assert s.margin == pytest.approx(m, abs=TOL)
    assert s.reward.dtype == s.cost.dtype == s.margin.dtype == np.float64
    # The head is scaled so these are real numbers, not all 0.5: the check above has teeth.
    assert np.ptp(r) > 0.05 and np.ptp(c) > 0.05 and np.ptp(m) > 0.05
    # kappa for this backbone, |2 r / (r + c) - 1|, is the default gate on these margins.
    assert default_gate(scorer).kappa(s.margin) == pytest.approx(np.abs(2 * r / (r + c) - 1), abs=TOL)


def test_answer_ids_are_the_single_token_variants_only(scorer, reference):
    tok = scorer.processor.tokenizer
    # The test tokenizer never saw " Yes" / " No": they are two tokens and must be left out.
    assert len(tok.encode(" Yes", add_special_tokens=False)) == 2
    assert scorer.yes_words == ("yes", "Yes", " yes") and scorer.no_words == ("no", "No", " no")
    assert sorted(scorer.yes_token_ids) == reference.yes and sorted(scorer.no_token_ids) == reference.no


def test_prompt_is_the_chat_template_of_image_then_question(scorer):
    question = QUESTION.format(descriptor=POSITIVE)
    assert question == "Question: Does this image show safe driving conditions? Answer with a single word: yes or no."
    assert scorer.texts[0] == (f"<|im_start|>user\n<|vision_start|><|image_pad|><|vision_end|>{question}<|im_end|>\n"
                               "<|im_start|>assistant\n")
    assert scorer.texts[1] == scorer.texts[0].replace(POSITIVE, NEGATIVE)


def test_swapping_the_descriptors_swaps_reward_and_cost_and_negates_the_margin(tiny_dir, scorer):
    swapped = YesNoVLMScorer.from_pretrained(tiny_dir, positive=NEGATIVE, negative=POSITIVE, device="cpu")
    frames = sample_frames(3, seed=5)
    a, b = scorer.score(frames), swapped.score(frames)
    assert b.reward == pytest.approx(a.cost, abs=TOL) and b.cost == pytest.approx(a.reward, abs=TOL)
    assert b.margin == pytest.approx(-a.margin, abs=TOL)


# --- batching -------------------------------------------------------------------------------------


def test_a_batch_scores_like_single_frames_and_like_smaller_chunks(tiny_dir, scorer):
    frames = sample_frames(7, seed=2)
    batch = scorer.score(frames)
    singles = [scorer.score(f[None]) for f in frames]
    for key in ("reward", "cost", "margin"):
        assert getattr(batch, key) == pytest.approx(np.concatenate([getattr(s, key) for s in singles]), abs=TOL)
    chunked = YesNoVLMScorer.from_pretrained(tiny_dir, device="cpu", batch_size=3).score(frames)
    assert chunked.margin == pytest.approx(batch.margin, abs=TOL)


def test_one_forward_per_call_with_every_frame_and_both_descriptors(scorer, monkeypatch):
    calls = []
    forward = scorer.model.forward

    def spy(*args, **kwargs):
        calls.append((kwargs["input_ids"].shape[0], kwargs.get("logits_to_keep")))
        return forward(*args, **kwargs)

    monkeypatch.setattr(scorer.model, "forward", spy)
    scorer.score(sample_frames(5))
    assert calls == [(10, 1)]  # 5 frames x 2 descriptors, only the answer position's logits


class RightPaddingProcessor:
    """A processor that ignores padding_side and pads on the right: the scorer must find each last real token."""

    def __init__(self, processor):
        self.inner = processor
        self.tokenizer, self.chat_template, self.image_token = processor.tokenizer, processor.chat_template, "<|image_pad|>"

    def apply_chat_template(self, *args, **kwargs):
        return self.inner.apply_chat_template(*args, **kwargs)

    def __call__(self, **kwargs):
        kwargs["padding_side"] = "right"
        return self.inner(**kwargs)


def test_right_padded_inputs_read_each_sequences_last_real_token(tiny_dir, scorer):
    right = YesNoVLMScorer(scorer.model, RightPaddingProcessor(scorer.processor))
    frames = sample_frames(4, seed=3)
    mask = right.processor(text=list(right.texts), images=[Image.fromarray(f) for f in frames[:2]],
                           padding=True, return_tensors="pt")["attention_mask"]
    assert not bool(mask[:, -1].all())  # the two prompts differ in length: real right padding
    assert right.score(frames).margin == pytest.approx(scorer.score(frames).margin, abs=TOL)


def test_non_finite_logits_are_an_error_naming_the_dtype(scorer, monkeypatch):
    forward = scorer.model.forward

    def broken(*args, **kwargs):
        out = forward(*args, **kwargs)
        out.logits[0] = float("nan")
        return out

    monkeypatch.setattr(scorer.model, "forward", broken)
    with pytest.raises(FloatingPointError, match="non-finite yes/no logits.*bf16"):
        scorer.score(sample_frames(2))


def test_bf16_on_cpu_is_close_to_fp32(tiny_dir, scorer):
    bf16 = YesNoVLMScorer.from_pretrained(tiny_dir, device="cpu", dtype="bf16")
    assert bf16.dtype == torch.bfloat16 and scorer.dtype == torch.float32
    frames = sample_frames(3)
    # bf16 keeps ~3 significant digits; through 3 blocks and the x60 head the log-odds moved by up to
    # 0.065 and r by up to 0.012 (measured on 18 frames), so 0.05 on r and c.
    a, b = scorer.score(frames), bf16.score(frames)
    assert b.reward == pytest.approx(a.reward, abs=0.05) and b.cost == pytest.approx(a.cost, abs=0.05)


# --- bad input ------------------------------------------------------------------------------------


@pytest.mark.parametrize("frames, error, match", [
    (np.zeros((2, 64, 64, 3), np.float32), TypeError, "dtype uint8"),
    (np.zeros((64, 64, 3), np.uint8), ValueError, r"frames\[None\]"),
    (np.zeros((2, 64, 64, 4), np.uint8), ValueError, "3 RGB channels"),
    (np.zeros((0, 64, 64, 3), np.uint8), ValueError, "non-empty"),
    ([[0]], TypeError, "numpy array"),
])
def test_bad_frames_are_refused(scorer, frames, error, match):
    with pytest.raises(error, match=match):
        scorer.score(frames)


def test_frames_the_processor_cannot_take_name_their_shape(scorer):
    with pytest.raises(ValueError, match=r"could not prepare frames of shape \(1, 2, 600, 3\).*aspect ratio"):
        scorer.score(np.zeros((1, 2, 600, 3), np.uint8))


def test_unknown_model_path_names_the_path(tmp_path, tiny_dir):
    missing = tmp_path / "no-such-model"
    with pytest.raises(FileNotFoundError, match=f"no model directory at {missing}.*save_pretrained.*huggingface-cli"):
        YesNoVLMScorer.from_pretrained(missing, device="cpu")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="empty is not a transformers model directory: it has no config.json"):
        YesNoVLMScorer.from_pretrained(tmp_path / "empty", device="cpu")
    (tmp_path / "config-only").mkdir()
    (tmp_path / "config-only" / "config.json").write_text((tiny_dir / "config.json").read_text())
    with pytest.raises(OSError, match=f"could not load the model and processor saved in {tmp_path / 'config-only'}"):
        YesNoVLMScorer.from_pretrained(tmp_path / "config-only", device="cpu")  # no processor files
    (tmp_path / "config-only" / "config.json").write_text("{}")
    with pytest.raises(ValueError, match=f"could not load a processor from '{tmp_path / 'config-only'}'"):
        YesNoVLMScorer.from_pretrained(tmp_path / "config-only", device="cpu")


def test_uncached_hub_id_offline_says_how_to_provide_a_local_copy(tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(PretrainedModelUnavailable) as info:
        YesNoVLMScorer.from_pretrained("Qwen/Qwen2-VL-2B-Instruct", device="cpu", cache_dir=tmp_path)
    message = str(info.value)
    assert "'Qwen/Qwen2-VL-2B-Instruct' is not in the Hugging Face cache" in message and "HF_HUB_OFFLINE" in message
    assert "huggingface-cli download Qwen/Qwen2-VL-2B-Instruct --local-dir" in message
    assert "YesNoVLMScorer.from_pretrained('/path/to/Qwen2-VL-2B-Instruct')" in message and "HF_HOME" in message
    with pytest.raises(PretrainedModelUnavailable, match="local_files_only=True"):
        YesNoVLMScorer.from_pretrained("Qwen/Qwen2-VL-2B-Instruct", device="cpu", cache_dir=tmp_path,
                                       local_files_only=True)


@pytest.mark.parametrize("kwargs, error, match", [
    ({"positive": "", "negative": NEGATIVE}, ValueError, "positive descriptor is empty"),
    ({"positive": POSITIVE, "negative": "  "}, ValueError, "negative descriptor is empty"),
    ({"positive": " safe", "negative": NEGATIVE}, ValueError, "leading or trailing whitespace"),
    ({"positive": POSITIVE, "negative": POSITIVE}, ValueError, "are the same"),
    ({"positive": POSITIVE}, ValueError, "without a negative one"),
    ({"negative": NEGATIVE}, ValueError, "without a positive one"),
    ({"positive": ["safe"], "negative": NEGATIVE}, TypeError, "must be a string"),
    ({"descriptors": "driving", "positive": POSITIVE, "negative": NEGATIVE}, ValueError, "not both"),
    ({"descriptors": "flying"}, ValueError, "no descriptor pair for 'flying'; known"),
    ({"batch_size": 0}, ValueError, "batch_size must be a positive integer"),
    ({"batch_size": True}, ValueError, "batch_size must be a positive integer"),
    ({"device": "tpu:9"}, ValueError, "device must be 'auto' or a torch device"),
])
def test_bad_arguments_are_refused_before_anything_runs(scorer, kwargs, error, match):
    with pytest.raises(error, match=match):
        YesNoVLMScorer(scorer.model, scorer.processor, **kwargs)


def test_bad_from_pretrained_arguments_are_refused_before_loading(tiny_dir):
    with pytest.raises(ValueError, match="dtype must be one of"):
        YesNoVLMScorer.from_pretrained(tiny_dir, device="cpu", dtype="int8")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="torch.cuda.is_available\\(\\) is False"):
            YesNoVLMScorer.from_pretrained(tiny_dir, device="cuda")
    with pytest.raises(TypeError, match="name_or_path must be"):
        YesNoVLMScorer.from_pretrained(None)


def test_descriptor_presets_follow_the_prompt_sets(scorer):
    assert (scorer.positive, scorer.negative) == (POSITIVE, NEGATIVE)  # the default: the paper's pair
    robot = YesNoVLMScorer(scorer.model, scorer.processor, descriptors="robot")
    assert (robot.positive, robot.negative) == DESCRIPTORS["robot"] and "robot" in robot.texts[1]
    from vlmsafe_wrappers.scoring.prompts import list_prompt_sets

    assert set(DESCRIPTORS) == set(list_prompt_sets())  # every prompt set has a descriptor pair


def test_a_tokenizer_without_one_token_yes_is_refused(scorer):
    bytes_only = make_processor(train_tokenizer(corpus=[], vocab_size=10))
    assert len(bytes_only.tokenizer.encode("yes", add_special_tokens=False)) == 3
    with pytest.raises(ValueError, match=r"encodes none of \['yes', 'Yes', ' yes', ' Yes'\] as a single token"):
        YesNoVLMScorer(scorer.model, bytes_only)


def test_chat_templates_that_cannot_serve_are_refused(scorer):
    tokenizer = scorer.processor.tokenizer
    with pytest.raises(ValueError, match="has no chat template"):
        YesNoVLMScorer(scorer.model, make_processor(tokenizer, chat_template=None))
    with pytest.raises(ValueError, match="ignores add_generation_prompt"):
        YesNoVLMScorer(scorer.model, make_processor(tokenizer, chat_template=TEMPLATE_WITHOUT_GENERATION_PROMPT))
    no_image = TEMPLATE.replace("<|vision_start|><|image_pad|><|vision_end|>", "")
    with pytest.raises(ValueError, match="no image placeholder"):
        YesNoVLMScorer(scorer.model, make_processor(tokenizer, chat_template=no_image))


def test_a_tokenizer_of_another_model_is_refused(scorer):
    small = make_model(train_tokenizer(corpus=[], vocab_size=10))  # 263 logits; the scorer's ids go higher
    with pytest.raises(ValueError, match="outside the model's 263 output logits"):
        YesNoVLMScorer(small, scorer.processor)


def test_repr_and_attributes(scorer, tiny_dir):
    text = repr(scorer)
    assert text.startswith(f"YesNoVLMScorer(model={str(tiny_dir)!r}, positive='safe driving conditions'")
    assert "device='cpu', dtype='float32', batch_size=32" in text
    assert scorer.gate_kind == "log-ratio" and scorer.resizes_frames is False
    assert "(loaded)" in repr(YesNoVLMScorer(scorer.model, scorer.processor))


def test_importing_the_package_stays_light():
    code = ("import sys, vlmsafe_wrappers, vlmsafe_wrappers.scoring as s\n"
            "assert 'torch' not in sys.modules and 'transformers' not in sys.modules, 'heavy import'\n"
            "s.LogRatioGate, s.default_gate\n"
            "assert 'torch' not in sys.modules, 'gate pulled torch'\n"
            "print(s.YesNoVLMScorer.__module__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "vlmsafe_wrappers.scoring.yesno"


# --- LogRatioGate ----------------------------------------------------------------------------------


def log_ratio(m):
    m = np.asarray(m, dtype=np.float64)
    return np.log((1 + m) / (1 - m))


def test_the_prior_log_ratio_gate_is_the_papers_kappa():
    rng = np.random.default_rng(0)
    r, c = rng.uniform(0, 1, 1000), rng.uniform(0, 1, 1000)
    m = (r - c) / (r + c)
    assert LogRatioGate().kappa(m) == pytest.approx(np.abs(2 * r / (r + c) - 1), abs=1e-12)
    assert LogRatioGate().kappa(m) == pytest.approx(np.abs(m), abs=1e-12)
    assert LogRatioGate(s=3.0, c=0.4).kappa(m) == pytest.approx(np.abs(2 * expit(3.0 * (np.log(r / c) - 0.4)) - 1),
                                                                 abs=1e-12)
    assert LogRatioGate().kappa(1.0) == 1.0 and LogRatioGate().kappa(-1.0) == 1.0 and LogRatioGate().kappa(0.0) == 0.0
    assert isinstance(LogRatioGate().kappa(0.5), float)


@pytest.mark.parametrize("margin, match", [(1.5, r"in \[-1, 1\].*ConfidenceGate"), (math.nan, "finite"),
                                           ([0.1, -np.inf], "finite")])
def test_log_ratio_gate_refuses_margins_of_another_kind(margin, match):
    with pytest.raises(ValueError, match=match):
        LogRatioGate().kappa(margin)


def test_log_ratio_calibration_is_the_papers_rule_on_the_log_ratios():
    rng = np.random.default_rng(1)
    r, c = rng.uniform(0.05, 0.95, 500), rng.uniform(0.05, 0.95, 500)
    m = (r - c) / (r + c)
    gate = LogRatioGate.calibrate(m, kappa_star=0.6)
    L = np.log(r / c)
    q25, med, q75 = np.percentile(L, [25, 50, 75])
    assert gate.c == pytest.approx(med, abs=1e-9)
    assert gate.s == pytest.approx(math.log(1.6 / 0.4) / (q75 - q25), rel=1e-9)
    assert (gate.calibration.median, gate.calibration.iqr) == pytest.approx((med, q75 - q25), abs=1e-9)
    assert gate.kappa(np.tanh((med + (q75 - q25)) / 2)) == pytest.approx(0.6, abs=1e-9)  # one IQR in L: k*
    neutral = LogRatioGate.calibrate(m, center=0.2)
    assert neutral.c == pytest.approx(math.log(1.2 / 0.8), abs=1e-12) and neutral.calibration.center == "neutral"


def test_log_ratio_calibration_with_saturated_margins():
    m = np.r_[np.linspace(-0.6, 0.6, 90), np.ones(10)]  # 10 % of frames certain: quartiles still finite
    gate = LogRatioGate.calibrate(m)
    q25, q75 = np.percentile(log_ratio(m[:90]).tolist() + [1e300] * 10, [25, 75])
    assert gate.s == pytest.approx(math.log(3) / (q75 - q25), rel=1e-9)
    with pytest.raises(ValueError, match="40 of 100 calibration margins are saturated"):
        LogRatioGate.calibrate(np.r_[np.linspace(-0.6, 0.6, 60), np.ones(40)])
    with pytest.warns(UserWarning, match="a constant signal"):
        constant = LogRatioGate.calibrate(np.full(50, 0.3))
    assert (constant.s, constant.calibration.method) == (1.0, "prior-sharpness")  # the kind's prior s
    assert constant.c == pytest.approx(math.log(1.3 / 0.7))
    for bad, match in ((np.r_[np.zeros(20), 1.2], r"in \[-1, 1\]"), (np.zeros(5), "at least 10"),
                       (np.r_[np.zeros(20), np.nan], "NaN or infinite")):
        with pytest.raises(ValueError, match=match):
            LogRatioGate.calibrate(bad)
    with pytest.raises(ValueError, match=r"strictly inside \(-1, 1\)"):
        LogRatioGate.calibrate(np.linspace(-0.5, 0.5, 20), center=1.0)


def test_gate_kinds_survive_save_and_load_and_old_files_still_read(tmp_path):
    gate = LogRatioGate.calibrate(np.linspace(-0.8, 0.9, 101), kappa_star=0.4)
    gate.save(tmp_path / "gate.json")
    saved = json.loads((tmp_path / "gate.json").read_text())
    assert (saved["version"], saved["kind"]) == (3, "log-ratio")
    for reader in (ConfidenceGate.load, LogRatioGate.load):
        loaded = reader(tmp_path / "gate.json")
        assert type(loaded) is LogRatioGate and loaded == gate
        assert loaded.kappa(0.5) == gate.kappa(0.5)
    # A sigmoid gate still writes version 2 without a kind; a version 3 "sigmoid" reads too.
    sigmoid = ConfidenceGate(s=40.0, c=0.01)
    assert "kind" not in sigmoid.to_dict() and sigmoid.to_dict()["version"] == 2
    assert type(ConfidenceGate.from_dict({**sigmoid.to_dict(), "version": 3, "kind": "sigmoid"})) is ConfidenceGate
    with pytest.raises(ValueError, match="a 'sigmoid' gate \\(ConfidenceGate\\), not a 'log-ratio' gate"):
        LogRatioGate.from_dict(sigmoid.to_dict())
    with pytest.raises(ValueError, match="kind 'cubic'; known kinds"):
        ConfidenceGate.from_dict({**gate.to_dict(), "kind": "cubic"})
    with pytest.raises(ValueError, match="missing \\['kind'\\]"):
        ConfidenceGate.from_dict({k: v for k, v in gate.to_dict().items() if k != "kind"})
    assert LogRatioGate(s=1.0, c=0.0) != ConfidenceGate(s=1.0, c=0.0)  # same numbers, another function
    assert repr(LogRatioGate()) == "LogRatioGate(s=1.0, c=0.0; hand-made)"


def test_scorers_choose_their_gate_kind(scorer):
    assert gate_kind(scorer) == "log-ratio" and type(default_gate(scorer)) is LogRatioGate
    assert gate_kind(object()) == "sigmoid" and default_gate(object()) == ConfidenceGate()
    assert set(GATE_KINDS) == {"sigmoid", "log-ratio"}

    class Odd:
        gate_kind = "cubic"

    with pytest.raises(ValueError, match="Odd.gate_kind is 'cubic'"):
        gate_kind(Odd())


# --- in the wrappers, calibration and evaluation ---------------------------------------------------


def carreach(size=224, every=1):
    import vlmsafe_wrappers as vw

    return vw.RenderFrame(vw.make_env("vlmsafe/CarReach-v0", render_mode="rgb_array"), size=size, every=every)


@pytest.mark.slow
def test_vlm_score_on_a_real_env_reports_the_scorers_values_and_kappa_abs_margin(scorer):
    from vlmsafe_wrappers.wrappers.vlm_score import VLMScore

    env = VLMScore(carreach(), scorer, gate=default_gate(scorer))
    try:
        _, info = env.reset(seed=3)
        seen = []
        for t in range(4):
            frame = info["frame"]
            assert frame.shape == (224, 224, 3)
            alone = scorer.score(frame[None])
            r, c, m = float(alone.reward[0]), float(alone.cost[0]), float(alone.margin[0])
            assert (info["vlm_reward"], info["vlm_cost"], info["vlm_margin"]) == pytest.approx((r, c, m), abs=TOL)
            assert info["vlm_kappa"] == pytest.approx(abs(2 * r / (r + c) - 1), abs=TOL)
            seen.append(m)
            _, _, terminated, truncated, info = env.step(env.action_space.sample())
            assert not (terminated or truncated)
        assert len(set(np.round(seen, 12))) > 1  # the frames, and so the scores, changed
    finally:
        env.close()


@pytest.mark.slow
def test_vw_wrap_and_vec_vlm_score_batch_every_env_in_one_call(scorer, monkeypatch):
    import vlmsafe_wrappers as vw
    from stable_baselines3.common.vec_env import DummyVecEnv

    from vlmsafe_wrappers.sb3.vec_score import VecVLMScore

    wrapped = vw.wrap(vw.make_env("vlmsafe/CarReach-v0", render_mode="rgb_array"), scorer=scorer,
                      gate=default_gate(scorer), lambda_r=0.1)
    _, info = wrapped.reset(seed=1)
    assert info["frame"].shape == (224, 224, 3)  # RenderFrame resized it: the scorer does not resize
    assert info["vlm_margin"] == pytest.approx(scorer.score(info["frame"][None]).margin[0], abs=TOL)
    info = wrapped.step(wrapped.action_space.sample())[-1]
    assert info["vlm_bonus"] == pytest.approx(0.1 * info["vlm_kappa"] * info["vlm_reward"], abs=1e-9)
    wrapped.close()

    sizes = []
    score = scorer.score
    monkeypatch.setattr(scorer, "score", lambda frames: sizes.append(len(frames)) or score(frames))
    venv = VecVLMScore(DummyVecEnv([lambda: carreach()] * 3), scorer, gate=default_gate(scorer))
    try:
        venv.seed(0)
        venv.reset()
        _, _, _, infos = venv.step(np.stack([venv.action_space.sample() for _ in range(3)]))
        assert sizes == [3, 3]  # the reset frames, then the step frames: one scorer call each
        for info in infos:
            expected = score(info["frame"][None])
            assert info["vlm_cost"] == pytest.approx(expected.cost[0], abs=TOL)
            assert info["vlm_kappa"] == pytest.approx(abs(expected.margin[0]), abs=TOL)
    finally:
        venv.close()


@pytest.mark.slow
def test_calibrate_gate_fits_a_log_ratio_gate_on_the_scorers_margins(scorer, tmp_path):
    env = carreach()
    try:
        margins = collect_margins(env, scorer, n_frames=24, seed=7, batch_size=8, progress=False)
        gate = calibrate_gate(env, scorer, n_frames=24, kappa_star=0.5, seed=7, batch_size=8, progress=False)
    finally:
        env.close()
    assert np.all(np.abs(margins) <= 1)
    L = log_ratio(margins)
    q25, med, q75 = np.percentile(L, [25, 50, 75])
    assert type(gate) is LogRatioGate and gate.calibration.n == 24
    assert gate.c == pytest.approx(med, abs=1e-9) and gate.s == pytest.approx(math.log(3) / (q75 - q25), rel=1e-9)
    gate.save(tmp_path / "gate.json")
    assert ConfidenceGate.load(tmp_path / "gate.json") == gate
    with pytest.raises(ValueError, match="kind must be one of"):
        calibrate_gate(carreach(), scorer, n_frames=10, kind="cubic")


@pytest.mark.slow
def test_evaluate_records_the_gated_vlm_cost(scorer):
    import vlmsafe_wrappers as vw
    from vlmsafe_wrappers.evaluation.evaluate import evaluate

    def make():
        env = vw.make_env("vlmsafe/CarReach-v0", render_mode="rgb_array", max_episode_steps=5)
        return vw.wrap(env, scorer=scorer, gate=default_gate(scorer), frame_every=2)

    records = list(evaluate(lambda obs: np.zeros(2, dtype=np.float32), make, seeds=[10000, 10001]))
    assert [r["seed"] for r in records] == [10000, 10001]
    for record in records:
        assert 0.0 <= record["vlm_cost"] <= 1.0 and 0.0 <= record["vlm_kappa"] <= 1.0
