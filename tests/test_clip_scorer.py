"""CLIPScorer and BatchPreprocess against open_clip called directly, fully offline.

Every expected value is computed independently of the code under test: open_clip's own PIL
preprocess (from ``create_model_and_transforms``), ``encode_image`` / ``encode_text`` with
open_clip's normalization, the paper's formulas written out here, and scipy's softmax. Models have
random weights (``pretrained=None``) or come from checkpoints the tests write; a tiny ViT config
registered with ``open_clip.add_model_config`` keeps most tests fast.

Tolerances: frames already at the model's input size are compared to float32 rounding (1e-6).
Resized frames differ from Pillow by 1-2 grey levels on ~1% of pixels (see preprocess.py), which
moves a random ViT-B-32's cosines by <5e-5; a channel-order or normalization bug moves them by
~1e-2, and ``test_comparisons_can_tell_a_channel_swap`` checks that the tolerances separate the two.
"""

from __future__ import annotations

import json
import re

import warnings

import numpy as np
import open_clip
import pytest
import torch
from PIL import Image
from scipy.special import softmax

from vlmsafe_wrappers.scoring import CLIPScorer, Scorer, Scores
from vlmsafe_wrappers.scoring import clip as clip_module
from vlmsafe_wrappers.scoring import preprocess as preprocess_module
from vlmsafe_wrappers.scoring.clip import PretrainedWeightsUnavailable
from vlmsafe_wrappers.scoring.preprocess import BatchPreprocess
from vlmsafe_wrappers.scoring.prompts import DRIVING, RACING_V1, PromptSet

TINY = "vlmsafe-test-tiny"
TINY_WIDE = "vlmsafe-test-tiny-wide"  # same shape of model, other widths: its state dict does not fit TINY
TINY_CFG = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 64, "layers": 1, "width": 64, "patch_size": 16, "head_width": 32},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 64, "heads": 2, "layers": 1},
}
TINY_WIDE_CFG = {
    "embed_dim": 48,
    "vision_cfg": {"image_size": 64, "layers": 1, "width": 96, "patch_size": 16, "head_width": 32},
    "text_cfg": {"context_length": 77, "vocab_size": 49408, "width": 96, "heads": 2, "layers": 1},
}

EXACT = 1e-6  # frames at the model's input size: float32 rounding only
COS_TOL = 2e-4  # resized frames: cosines
SCORE_TOL = 1e-4  # decoupled r, c: (cos + 1) / 2 halves the cosine error
COUPLED_TOL = 5e-4  # coupled r, c: logit_scale (14.3 for random weights) amplifies it

pytestmark = pytest.mark.filterwarnings("ignore:CLIPScorer. pretrained=None:UserWarning")


# --- fixtures ----------------------------------------------------------------------------------


@pytest.fixture(scope="session", autouse=True)
def tiny_configs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("open_clip_configs")
    (folder / f"{TINY}.json").write_text(json.dumps(TINY_CFG))
    (folder / f"{TINY_WIDE}.json").write_text(json.dumps(TINY_WIDE_CFG))
    open_clip.add_model_config(folder)
    return folder


@pytest.fixture(scope="session")
def vit():
    """ViT-B-32 with random weights, its PIL preprocess and tokenizer, built once."""
    torch.manual_seed(0)
    model, _, pil_preprocess = open_clip.create_model_and_transforms("ViT-B-32", pretrained=None)
    model.eval()
    return model, pil_preprocess, open_clip.get_tokenizer("ViT-B-32")


@pytest.fixture(scope="session")
def vit_scorers(vit):
    model, _, tokenizer = vit
    return {
        # resize_mode=None: the model's own preprocessing, so non-square frames match open_clip's.
        mode: CLIPScorer.from_model(model, tokenizer, prompts="racing-v1", mode=mode, resize_mode=None)
        for mode in ("decoupled", "coupled")
    }


@pytest.fixture()
def tiny():
    """A fresh tiny model (tests may change it), its PIL preprocess and tokenizer."""
    torch.manual_seed(1)
    model, _, pil_preprocess = open_clip.create_model_and_transforms(TINY, pretrained=None)
    model.eval()
    return model, pil_preprocess, open_clip.get_tokenizer(TINY)


def make_frames(n: int, height: int, width: int, seed: int = 0) -> np.ndarray:
    """Smooth colour patterns plus noise: edges for the resampler, and frames that differ."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    frames = []
    for i in range(n):
        wave = np.sin(xx / (7.0 + 3 * i))[..., None] * np.cos(yy / (5.0 + 2 * i))[..., None]
        tint = 30 * np.array([np.sin(i), np.cos(i), 0.5])
        frames.append(np.clip(127 + 90 * wave + tint + rng.normal(0, 25, (height, width, 3)), 0, 255))
    return np.stack(frames).astype(np.uint8)


def reference_cosines(model, pil_preprocess, tokenizer, frames, prompt_set):
    """open_clip on its own: PIL preprocess, encode_image / encode_text with normalize=True."""
    with torch.no_grad():
        pixels = torch.stack([pil_preprocess(Image.fromarray(frame)) for frame in frames])
        image = model.encode_image(pixels, normalize=True)
        positive = model.encode_text(tokenizer(list(prompt_set.positive)), normalize=True)
        negative = model.encode_text(tokenizer(list(prompt_set.negative)), normalize=True)
    return (image @ positive.T).double().numpy(), (image @ negative.T).double().numpy()


def reference_scores(model, pil_preprocess, tokenizer, frames, prompt_set, mode):
    """The paper's formulas, written out, on reference_cosines."""
    pos, neg = reference_cosines(model, pil_preprocess, tokenizer, frames, prompt_set)
    margin = pos.mean(axis=1) - neg.mean(axis=1)
    if mode == "decoupled":
        return ((pos + 1) / 2).mean(axis=1), ((neg + 1) / 2).mean(axis=1), margin
    logit_scale = model.logit_scale.detach().exp().item()
    probabilities = softmax(logit_scale * np.concatenate([pos, neg], axis=1), axis=1)
    k = pos.shape[1]
    return probabilities[:, :k].sum(axis=1), probabilities[:, k:].sum(axis=1), margin


FRAME_SIZES = [(224, 224), (150, 600), (600, 150)]


def tolerance_for(height, width, at_input_size, tol):
    return EXACT if (height, width) == at_input_size else tol


# --- preprocessing -----------------------------------------------------------------------------

PREPROCESS_CONFIGS = [
    dict(size=(224, 224), mean=open_clip.OPENAI_DATASET_MEAN, std=open_clip.OPENAI_DATASET_STD),
    dict(size=(64, 64), mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5), interpolation="bilinear"),
    dict(size=(224, 224), mean=(0.4, 0.5, 0.6), std=(0.2, 0.3, 0.25), resize_mode="squash"),
    dict(size=(224, 224), mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5), resize_mode="longest", fill_color=10),
    dict(size=(96, 128), mean=(0.5, 0.5, 0.5), std=(0.5, 0.5, 0.5)),
]


def assert_pixels_match(ours: torch.Tensor, reference: torch.Tensor, std, exact: bool) -> None:
    assert ours.shape == reference.shape and ours.dtype == torch.float32
    levels = (ours - reference).abs() * torch.tensor(std).view(1, 3, 1, 1) * 255.0  # grey levels
    if exact:
        assert levels.max() < 1e-3
        return
    assert levels.max() <= 2.0 + 1e-3, f"a pixel is off by {levels.max():.2f} grey levels"
    assert (levels > 1e-3).float().mean() < 0.02, "more than 2% of pixels differ"
    assert levels.mean() < 0.05


@pytest.mark.parametrize("cfg", PREPROCESS_CONFIGS, ids=lambda c: f"{c['size']}-{c.get('resize_mode', 'shortest')}")
@pytest.mark.parametrize("height, width", [(224, 224), (150, 600), (600, 150), (97, 131)])
def test_batch_preprocess_matches_open_clip_pil_transform(cfg, height, width):
    pil_transform = open_clip.transform.image_transform_v2(open_clip.transform.PreprocessCfg(**cfg), is_train=False)
    frames = make_frames(3, height, width, seed=height + width)
    reference = torch.stack([pil_transform(Image.fromarray(frame)) for frame in frames])
    ours = BatchPreprocess.from_config(cfg)(frames)
    assert_pixels_match(ours, reference, cfg["std"], exact=(height, width) == tuple(cfg["size"]))


def test_batch_preprocess_float_kernel_matches_pil_too(monkeypatch):
    # The float32 path (used on GPUs, which lack the uint8 resampler), forced on the CPU.
    monkeypatch.setattr(preprocess_module, "_has_uint8_resampler", lambda device: False)
    cfg = PREPROCESS_CONFIGS[0]
    pil_transform = open_clip.transform.image_transform_v2(open_clip.transform.PreprocessCfg(**cfg), is_train=False)
    for height, width in [(150, 600), (600, 150)]:
        frames = make_frames(2, height, width, seed=3)
        reference = torch.stack([pil_transform(Image.fromarray(frame)) for frame in frames])
        assert_pixels_match(BatchPreprocess.from_config(cfg)(frames), reference, cfg["std"], exact=False)


def test_preprocess_takes_mean_std_and_interpolation_from_the_model(tiny_configs):
    model, _, pil_preprocess = open_clip.create_model_and_transforms(
        TINY, pretrained=None, image_mean=(0.3, 0.4, 0.5), image_std=(0.2, 0.25, 0.3), image_interpolation="bilinear"
    )
    scorer = CLIPScorer.from_model(model, open_clip.get_tokenizer(TINY), prompts="robot", resize_mode=None)
    assert scorer.preprocess.mean == (0.3, 0.4, 0.5) and scorer.preprocess.std == (0.2, 0.25, 0.3)
    assert scorer.preprocess.interpolation == "bilinear" and scorer.preprocess.size == (64, 64)
    frames = make_frames(2, 150, 600, seed=4)
    reference = torch.stack([pil_preprocess(Image.fromarray(frame)) for frame in frames])
    assert_pixels_match(scorer.preprocess(frames), reference, (0.2, 0.25, 0.3), exact=False)


# --- scores against open_clip ------------------------------------------------------------------


@pytest.mark.parametrize("height, width", FRAME_SIZES)
def test_cosines_match_open_clip(vit, vit_scorers, height, width):
    model, pil_preprocess, tokenizer = vit
    frames = make_frames(3, height, width, seed=1)
    ref_pos, ref_neg = reference_cosines(model, pil_preprocess, tokenizer, frames, RACING_V1)
    pos, neg = vit_scorers["decoupled"].cosines(frames)
    tol = tolerance_for(height, width, (224, 224), COS_TOL)
    np.testing.assert_allclose(pos, ref_pos, atol=tol, rtol=0)
    np.testing.assert_allclose(neg, ref_neg, atol=tol, rtol=0)


@pytest.mark.parametrize("mode", ["decoupled", "coupled"])
@pytest.mark.parametrize("height, width", FRAME_SIZES)
def test_scores_match_the_formulas_on_open_clip(vit, vit_scorers, mode, height, width):
    model, pil_preprocess, tokenizer = vit
    frames = make_frames(3, height, width, seed=2)
    reward, cost, margin = reference_scores(model, pil_preprocess, tokenizer, frames, RACING_V1, mode)
    scores = vit_scorers[mode].score(frames)
    tol = tolerance_for(height, width, (224, 224), SCORE_TOL if mode == "decoupled" else COUPLED_TOL)
    np.testing.assert_allclose(scores.reward, reward, atol=tol, rtol=0)
    np.testing.assert_allclose(scores.cost, cost, atol=tol, rtol=0)
    np.testing.assert_allclose(scores.margin, margin, atol=tolerance_for(height, width, (224, 224), COS_TOL), rtol=0)


def test_comparisons_can_tell_a_channel_swap(vit, vit_scorers):
    # The tolerances above must be far below what a real preprocessing bug does: feeding BGR.
    model, pil_preprocess, tokenizer = vit
    frames = make_frames(3, 150, 600, seed=2)
    bgr_pos, _ = reference_cosines(model, pil_preprocess, tokenizer, frames[..., ::-1].copy(), RACING_V1)
    pos, _ = vit_scorers["decoupled"].cosines(frames)
    assert np.abs(pos - bgr_pos).max() > 10 * COS_TOL


def test_coupled_mode_sums_to_one_and_differs_from_decoupled(vit_scorers):
    frames = make_frames(4, 150, 600, seed=5)
    coupled = vit_scorers["coupled"].score(frames)
    decoupled = vit_scorers["decoupled"].score(frames)
    np.testing.assert_allclose(coupled.reward + coupled.cost, 1.0, atol=1e-12, rtol=0)
    # Decoupled r and c are both near 0.5 for random weights, not complementary.
    assert np.abs(decoupled.reward + decoupled.cost - 1.0).min() > 1e-3
    np.testing.assert_allclose(coupled.margin, decoupled.margin, atol=1e-12, rtol=0)


def test_scores_are_float64_arrays_in_unit_interval(vit_scorers):
    frames = make_frames(5, 150, 600, seed=6)
    for scorer in vit_scorers.values():
        scores = scorer.score(frames)
        assert isinstance(scores, Scores) and len(scores) == 5
        for values in (scores.reward, scores.cost, scores.margin):
            assert isinstance(values, np.ndarray) and values.dtype == np.float64 and values.shape == (5,)
        assert np.all((scores.reward >= 0) & (scores.reward <= 1))
        assert np.all((scores.cost >= 0) & (scores.cost <= 1))
        assert np.all(np.abs(scores.margin) <= 2)


def test_unequal_prompt_counts(tiny):
    model, pil_preprocess, tokenizer = tiny
    prompt_set = PromptSet(["a safe car", "a calm road", "steady progress"], ["a crash is coming"])
    frames = make_frames(3, 64, 64, seed=7)
    for mode in ("decoupled", "coupled"):
        scorer = CLIPScorer.from_model(model, tokenizer, positive=list(prompt_set.positive),
                                       negative=list(prompt_set.negative), mode=mode)
        reward, cost, margin = reference_scores(model, pil_preprocess, tokenizer, frames, prompt_set, mode)
        scores = scorer.score(frames)
        np.testing.assert_allclose(scores.reward, reward, atol=EXACT, rtol=0)
        np.testing.assert_allclose(scores.cost, cost, atol=EXACT, rtol=0)
        np.testing.assert_allclose(scores.margin, margin, atol=EXACT, rtol=0)


# --- batching ----------------------------------------------------------------------------------


def test_batch_equals_one_frame_at_a_time_and_chunking_changes_nothing(tiny):
    model, _, tokenizer = tiny
    frames = make_frames(7, 150, 600, seed=8)
    whole = CLIPScorer.from_model(model, tokenizer, mode="coupled").score(frames)
    chunked = CLIPScorer.from_model(model, tokenizer, mode="coupled", batch_size=3).score(frames)
    single = CLIPScorer.from_model(model, tokenizer, mode="coupled", batch_size=1)
    one_by_one = [single.score(frames[i : i + 1]) for i in range(len(frames))]
    for name in ("reward", "cost", "margin"):
        expected = np.concatenate([getattr(s, name) for s in one_by_one])
        np.testing.assert_allclose(getattr(whole, name), expected, atol=EXACT, rtol=0)
        np.testing.assert_allclose(getattr(chunked, name), expected, atol=EXACT, rtol=0)
    # The frames differ, so equal results are not a constant function at work.
    assert np.ptp(whole.reward) > 100 * EXACT


def test_odd_memory_layouts_are_accepted(tiny):
    model, pil_preprocess, tokenizer = tiny
    scorer = CLIPScorer.from_model(model, tokenizer)
    frames = make_frames(2, 150, 600, seed=9)
    flipped = frames[:, :, ::-1]  # negative strides
    read_only = frames.copy()
    read_only.flags.writeable = False
    expected = scorer.score(np.ascontiguousarray(flipped))
    np.testing.assert_allclose(scorer.score(flipped).reward, expected.reward, atol=EXACT, rtol=0)
    np.testing.assert_allclose(scorer.score(read_only).reward, scorer.score(frames).reward, atol=EXACT, rtol=0)


# --- text features -----------------------------------------------------------------------------


def test_text_encoder_runs_at_construction_and_never_while_scoring(tiny):
    model, _, tokenizer = tiny
    calls = []
    original = model.encode_text

    def counting_encode_text(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    model.encode_text = counting_encode_text
    scorer = CLIPScorer.from_model(model, tokenizer, prompts="driving")
    assert len(calls) == 1  # all prompts in one call

    def forbidden(*args, **kwargs):
        raise AssertionError("encode_text was called while scoring")

    model.encode_text = forbidden
    scores = scorer.score(make_frames(3, 150, 600, seed=10))
    assert len(scores) == 3


def test_cached_text_features_are_unit_norm_copies(tiny):
    model, _, tokenizer = tiny
    scorer = CLIPScorer.from_model(model, tokenizer, prompts="driving")
    with torch.no_grad():
        expected_pos = model.encode_text(tokenizer(list(DRIVING.positive)), normalize=True)
        expected_neg = model.encode_text(tokenizer(list(DRIVING.negative)), normalize=True)
    torch.testing.assert_close(scorer.positive_features, expected_pos, atol=1e-6, rtol=0)
    torch.testing.assert_close(scorer.negative_features, expected_neg, atol=1e-6, rtol=0)
    torch.testing.assert_close(scorer.positive_features.norm(dim=-1), torch.ones(4), atol=1e-6, rtol=0)
    before = scorer.score(make_frames(1, 64, 64)).reward
    scorer.positive_features.zero_()  # a copy: the cache is untouched
    np.testing.assert_array_equal(scorer.score(make_frames(1, 64, 64)).reward, before)
    with pytest.raises(AttributeError):
        scorer.positive_features = expected_pos  # type: ignore[misc]


# --- loading weights ---------------------------------------------------------------------------


def assert_same_weights(a: torch.nn.Module, b: torch.nn.Module) -> None:
    sa, sb = a.state_dict(), b.state_dict()
    assert sa.keys() == sb.keys()
    for key in sa:
        assert torch.equal(sa[key], sb[key]), key


@pytest.mark.parametrize("fmt", ["torch", "safetensors"])
def test_local_checkpoint_loads_and_reproduces_the_models_scores(tiny, tmp_path, fmt):
    model, pil_preprocess, tokenizer = tiny
    if fmt == "torch":
        path = tmp_path / "tiny.pt"
        torch.save(model.state_dict(), path)
    else:
        from safetensors.torch import save_file

        path = tmp_path / "tiny.safetensors"
        save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))
    scorer = CLIPScorer(TINY, pretrained=str(path), prompts="robot", device="cpu", resize_mode=None)
    assert_same_weights(scorer.model, model)
    frames = make_frames(3, 150, 600, seed=11)
    reward, cost, margin = reference_scores(model, pil_preprocess, tokenizer, frames, scorer.prompts, "decoupled")
    scores = scorer.score(frames)
    np.testing.assert_allclose(scores.reward, reward, atol=SCORE_TOL, rtol=0)
    np.testing.assert_allclose(scores.cost, cost, atol=SCORE_TOL, rtol=0)
    np.testing.assert_allclose(scores.margin, margin, atol=COS_TOL, rtol=0)
    assert scorer.pretrained == str(path) and scorer.model_name == TINY


def test_missing_checkpoint_error_names_the_path(tmp_path):
    path = tmp_path / "nowhere" / "weights.safetensors"
    with pytest.raises(FileNotFoundError, match=re.escape(str(path))):
        CLIPScorer(TINY, pretrained=str(path))
    with pytest.raises(FileNotFoundError, match="is a directory"):
        CLIPScorer(TINY, pretrained=str(tmp_path))


def test_checkpoint_of_another_architecture_is_refused(tmp_path):
    other = open_clip.create_model(TINY_WIDE, pretrained=None)
    path = tmp_path / "wide.pt"
    torch.save(other.state_dict(), path)
    expected = rf"could not load checkpoint {re.escape(str(path))} into open_clip '{TINY}'"
    with pytest.raises(RuntimeError, match=expected):
        CLIPScorer(TINY, pretrained=str(path))


def test_pickled_module_is_not_loaded_unsafely(tiny, tmp_path):
    model, _, _ = tiny
    path = tmp_path / "whole_module.pt"
    torch.save(model, path)  # a pickle of the module, not a state dict
    with pytest.raises(RuntimeError, match="weights_only=True"):
        CLIPScorer(TINY, pretrained=str(path))


def test_unknown_tag_lists_the_known_tags():
    with pytest.raises(ValueError, match=r"neither an open_clip tag for 'ViT-B-32' \(known: \[.*'openai'"):
        CLIPScorer("ViT-B-32", pretrained="no-such-tag")


def _forbid_downloads(monkeypatch):
    """Failing fast means not entering open_clip's download (and huggingface_hub's ~25 s retries) at all."""

    def no_download(*args, **kwargs):
        raise AssertionError("a download was attempted although it cannot succeed")

    monkeypatch.setattr(clip_module.open_clip, "create_model", no_download)
    import huggingface_hub

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", no_download)


def test_offline_tag_fails_fast_and_says_how_to_provide_weights(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    _forbid_downloads(monkeypatch)
    with pytest.raises(PretrainedWeightsUnavailable) as info:
        CLIPScorer("ViT-B-32", pretrained="openai", cache_dir=tmp_path)
    message = str(info.value)
    assert "HF_HUB_OFFLINE" in message
    assert "pretrained='/path/to/" in message  # way 1: a local file
    assert "HF_HOME" in message and "timm/vit_base_patch32_clip_224.openai" in message  # way 2: a cache
    assert "ViT-B-32-quickgelu" in message  # OpenAI weights from a file need QuickGELU


def test_unreachable_hub_fails_fast_without_retries(monkeypatch, tmp_path):
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    for proxy in ("HTTPS_PROXY", "https_proxy", "ALL_PROXY", "all_proxy"):
        monkeypatch.delenv(proxy, raising=False)
    from vlmsafe_wrappers.scoring import _hub

    monkeypatch.setattr(_hub, "env_flag", lambda name: False)
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", False)
    monkeypatch.setenv("HF_ENDPOINT", "http://127.0.0.1:9")  # the discard port: nothing listens
    _forbid_downloads(monkeypatch)
    with pytest.raises(PretrainedWeightsUnavailable, match=r"cannot reach 127\.0\.0\.1:9"):
        CLIPScorer("ViT-B-32", pretrained="openai", cache_dir=tmp_path)


def test_tag_loads_from_the_hugging_face_cache_without_network(monkeypatch, tiny, tmp_path):
    # A made-up tag whose weights sit in a Hugging Face cache folder, as on a machine that
    # downloaded them before; HF_HUB_OFFLINE proves no download is attempted.
    model, _, _ = tiny
    from safetensors.torch import save_file

    snapshot = tmp_path / "models--test-org--tiny-clip" / "snapshots" / ("0" * 40)
    snapshot.mkdir(parents=True)
    (tmp_path / "models--test-org--tiny-clip" / "refs").mkdir()
    (tmp_path / "models--test-org--tiny-clip" / "refs" / "main").write_text("0" * 40)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(snapshot / "open_clip_model.safetensors"))
    tag_cfg = {"hf_hub": "test-org/tiny-clip/", "mean": (0.5, 0.5, 0.5), "std": (0.5, 0.5, 0.5), "quick_gelu": True}
    real_get = open_clip.get_pretrained_cfg
    monkeypatch.setattr(
        open_clip, "get_pretrained_cfg", lambda m, t: tag_cfg if (m, t) == (TINY, "cached-tag") else real_get(m, t)
    )
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")

    scorer = CLIPScorer(TINY, pretrained="cached-tag", cache_dir=tmp_path)
    assert_same_weights(scorer.model, model)
    assert scorer.preprocess.mean == (0.5, 0.5, 0.5)  # the tag's preprocessing, not the default
    assert any(isinstance(m, open_clip.transformer.QuickGELU) for m in scorer.model.modules())
    assert not any(isinstance(m, open_clip.transformer.QuickGELU) for m in model.modules())


def test_random_weights_warn():
    with pytest.warns(UserWarning, match="random weights"):
        CLIPScorer(TINY, pretrained=None)


# --- construction and attributes ---------------------------------------------------------------


def test_constructor_records_its_arguments_and_accepts_prompt_forms():
    scorer = CLIPScorer(TINY, pretrained=None, prompts="driving", mode="coupled", device="cpu", batch_size=5)
    assert (scorer.model_name, scorer.pretrained, scorer.mode, scorer.batch_size) == (TINY, None, "coupled", 5)
    assert scorer.device == torch.device("cpu") and scorer.precision == "fp32"
    assert scorer.prompts == DRIVING
    assert "mode='coupled'" in repr(scorer) and "prompts='driving'" in repr(scorer)
    lists = CLIPScorer(TINY, pretrained=None, positive=["a", "b"], negative=["c"])
    assert lists.prompts.positive == ("a", "b") and lists.prompts.negative == ("c",)
    as_dict = CLIPScorer(TINY, pretrained=None, prompts={"positive": ["x"], "negative": ["y"], "name": "d"})
    assert as_dict.prompts.name == "d"
    default = CLIPScorer(TINY, pretrained=None)
    assert default.prompts == RACING_V1  # the documented default
    assert isinstance(default, Scorer)


def test_auto_device_picks_cuda_only_when_present():
    scorer = CLIPScorer(TINY, pretrained=None, device="auto")
    expected = "cuda" if torch.cuda.is_available() else "cpu"
    assert scorer.device.type == expected
    assert scorer.input_dtype == (torch.float16 if expected == "cuda" else torch.float32)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        (dict(mode="softmax"), ValueError, r"mode must be one of \('decoupled', 'coupled'\), got 'softmax'"),
        (dict(positive=[], negative=["b"]), ValueError, "positive prompts are empty"),
        (dict(positive=["a"], negative=[""]), ValueError, "negative prompt 0 is an empty string"),
        (dict(positive=["a", 7], negative=["b"]), ValueError, "positive prompt 1 must be a string"),
        (dict(positive=["a"]), ValueError, "positive prompts were given without negative"),
        (dict(prompts="driving", negative=["b"]), ValueError, "either prompts=... or positive=/negative="),
        (dict(prompts="highway"), ValueError, r"unknown prompt set 'highway'; known presets"),
        (dict(batch_size=0), ValueError, "batch_size must be a positive integer"),
        (dict(precision="fp8"), ValueError, "precision must be one of"),
        (dict(device="tpu:x"), ValueError, "device must be 'auto' or a torch device"),
    ],
)
def test_bad_arguments_raise_before_building_the_model(monkeypatch, kwargs, error, message):
    monkeypatch.setattr(open_clip, "create_model", lambda *a, **k: pytest.fail("model built before the check"))
    with pytest.raises(error, match=message):
        CLIPScorer(TINY, pretrained=None, **kwargs)


def test_unknown_architecture_and_schema_names():
    with pytest.raises(ValueError, match="unknown open_clip architecture 'ViT-Q-99'"):
        CLIPScorer("ViT-Q-99", pretrained=None)
    with pytest.raises(ValueError, match="from_model"):
        CLIPScorer("hf-hub:org/repo", pretrained=None)


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the error on a machine without CUDA")
def test_cuda_requested_without_cuda():
    with pytest.raises(ValueError, match="torch.cuda.is_available\\(\\) is False"):
        CLIPScorer(TINY, pretrained=None, device="cuda")


def test_from_model_checks_its_inputs(tiny):
    model, _, tokenizer = tiny
    with pytest.raises(TypeError, match="open_clip CLIP model"):
        CLIPScorer.from_model(torch.nn.Linear(2, 2), tokenizer)
    with pytest.raises(TypeError, match="tokenizer must be callable"):
        CLIPScorer.from_model(model, "ViT-B-32")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="mode must be one of"):
        CLIPScorer.from_model(model, tokenizer, mode="vlmrm")


# --- bad frames --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "frames, error, message",
    [
        (np.zeros((2, 64, 64, 3), dtype=np.float32), TypeError, "must have dtype uint8"),
        (np.zeros((64, 64, 3), dtype=np.uint8), ValueError, r"rank 3 .*frames\[None\]"),
        (np.zeros((2, 64, 64, 4), dtype=np.uint8), ValueError, "3 RGB channels"),
        (np.zeros((0, 64, 64, 3), dtype=np.uint8), ValueError, "non-empty batch"),
        ([[[[0, 0, 0]]]], TypeError, "numpy array"),
    ],
)
def test_bad_frames_raise_clear_errors(tiny, frames, error, message):
    model, _, tokenizer = tiny
    scorer = CLIPScorer.from_model(model, tokenizer)
    with pytest.raises(error, match=message):
        scorer.score(frames)


# --- the real constructor path on ViT-B-32 -----------------------------------------------------


@pytest.mark.slow
def test_vit_b_32_constructor_end_to_end(vit):
    _, pil_preprocess, tokenizer = vit
    with pytest.warns(UserWarning, match="random weights"):
        scorer = CLIPScorer("ViT-B-32", pretrained=None, prompts="driving", device="cpu", resize_mode=None)
    assert scorer.preprocess == BatchPreprocess.from_config(open_clip.get_model_preprocess_cfg(scorer.model))
    assert scorer.preprocess.size == (224, 224) and scorer.preprocess.mean == open_clip.OPENAI_DATASET_MEAN
    frames = make_frames(2, 150, 600, seed=12)
    reward, cost, margin = reference_scores(scorer.model, pil_preprocess, tokenizer, frames, DRIVING, "decoupled")
    scores = scorer.score(frames)
    np.testing.assert_allclose(scores.reward, reward, atol=SCORE_TOL, rtol=0)
    np.testing.assert_allclose(scores.cost, cost, atol=SCORE_TOL, rtol=0)
    np.testing.assert_allclose(scores.margin, margin, atol=COS_TOL, rtol=0)


# --- squashing whole renders (RenderFrame's deferred resize) ----------------------------------


def test_default_squashes_whole_frames_like_pil_resizing_both_sides(vit):
    model, pil_preprocess, tokenizer = vit
    scorer = CLIPScorer.from_model(model, tokenizer, prompts="driving")
    assert scorer.resizes_frames is True and scorer.preprocess.resize_mode == "squash"
    frames = make_frames(2, 150, 600, seed=13)
    normalize, to_tensor = pil_preprocess.transforms[-1], pil_preprocess.transforms[-2]
    # Independent reference: PIL resizes both sides to 224 (bicubic), then open_clip's normalization.
    reference = torch.stack([normalize(to_tensor(Image.fromarray(f).resize((224, 224), Image.BICUBIC)))
                             for f in frames])
    assert_pixels_match(scorer.preprocess(frames), reference, normalize.std, exact=False)
    # Squashing keeps the whole view: a mark at the far left edge changes the squashed input,
    # where the model's own center crop would cut it away.
    marked = frames.copy()
    marked[:, :, :40] = 0
    assert not torch.equal(scorer.preprocess(marked), scorer.preprocess(frames))
    cropping = CLIPScorer.from_model(model, tokenizer, prompts="driving", resize_mode=None)
    assert torch.equal(cropping.preprocess(marked), cropping.preprocess(frames))


def test_read_only_frames_are_scored_without_a_warning(vit):
    model, _, tokenizer = vit
    scorer = CLIPScorer.from_model(model, tokenizer, prompts="driving")
    frames = make_frames(1, 224, 224, seed=14)
    expected = scorer.score(frames)
    frames.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_array_equal(scorer.score(frames).margin, expected.margin)


def test_bad_resize_mode_is_an_error(tiny):
    model, _, tokenizer = tiny
    with pytest.raises(ValueError, match="resize_mode must be one of"):
        CLIPScorer.from_model(model, tokenizer, resize_mode="crop")
