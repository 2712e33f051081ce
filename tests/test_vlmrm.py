"""VLMRMScorer against VLM-RM's reward written out here, with open_clip called directly.

The reference path is open_clip's own: its PIL eval transform with ``resize_mode="squash"``,
``encode_image`` / ``encode_text`` on the same random-weight ViT-B-32 (no weights can be
downloaded here), unit-normalized embeddings, and VLM-RM's
``R = 1 - |(x - t) P|^2 / 2``, ``P = alpha d d^T / |d|^2 + (1 - alpha) I``, ``d = t - b``.
"""

from __future__ import annotations

import numpy as np
import open_clip
import pytest
import torch
from PIL import Image

from vlmsafe_wrappers.scoring import Scorer
from vlmsafe_wrappers.scoring.vlmrm import VLMRMScorer, projection_matrix

GOAL = ["a car driving safely in its lane", "a car making steady progress on the road"]
BASELINE = ["a car on a road"]

pytestmark = pytest.mark.filterwarnings("ignore:CLIPScorer. pretrained=None:UserWarning")


@pytest.fixture(scope="module")
def vit():
    torch.manual_seed(0)
    model = open_clip.create_model("ViT-B-32", pretrained=None)
    model.eval()
    return model, open_clip.get_tokenizer("ViT-B-32")


def frames(n, height, width, seed):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width]
    out = []
    for i in range(n):
        wave = (np.sin(xx / (6.0 + 2 * i)) * np.cos(yy / (4.0 + i)))[..., None] * np.array([90, 60, 120])
        out.append(np.clip(128 + wave + rng.normal(0, 20, (height, width, 3)), 0, 255).astype(np.uint8))
    return np.stack(out)


def reference_embeddings(model, tokenizer, batch, goal, baseline):
    """x (unit image embeddings through open_clip's PIL pipeline, squashed to 224 x 224), t and b."""
    cfg = open_clip.get_model_preprocess_cfg(model)
    transform = open_clip.transform.image_transform_v2(
        open_clip.transform.PreprocessCfg(**{**cfg, "resize_mode": "squash"}), is_train=False)
    with torch.no_grad():
        pixels = torch.stack([transform(Image.fromarray(f)) for f in batch])
        x = model.encode_image(pixels).double()
        x = x / x.norm(dim=-1, keepdim=True)

        def embed(prompts):
            e = model.encode_text(tokenizer(prompts)).double()
            return (e / e.norm(dim=-1, keepdim=True)).mean(dim=0, keepdim=True)

        return x, embed(goal), embed(baseline)


def vlmrm_reward(x, target, baseline, alpha, anchor=None):
    """VLM-RM's reward model, written out: R = 1 - |(x - t) P|^2 / 2 (``anchor`` replaces t in x - t)."""
    direction = target - baseline
    projection = direction.T @ direction / torch.norm(direction) ** 2
    projection = alpha * projection + (1 - alpha) * torch.eye(projection.shape[0], dtype=torch.float64)
    anchor = target if anchor is None else anchor
    return (1 - torch.norm((x - anchor) @ projection, dim=-1) ** 2 / 2).numpy()


@pytest.mark.slow
@pytest.mark.parametrize("height, width, tol", [(224, 224, 1e-5), (150, 600, 2e-3)])
def test_scores_match_vlmrm_formula_on_the_same_model(vit, height, width, tol):
    model, tokenizer = vit
    batch = frames(2, height, width, seed=height)
    x, target, base = reference_embeddings(model, tokenizer, batch, GOAL, BASELINE)
    for alpha in (0.0, 0.5, 1.0):
        scorer = VLMRMScorer.from_model(model, tokenizer, GOAL, BASELINE, alpha=alpha)
        scores = scorer.score(batch)
        reward, to_base = vlmrm_reward(x, target, base, alpha), vlmrm_reward(x, target, base, alpha, anchor=base)
        np.testing.assert_allclose(scores.reward, (reward + 1) / 2, atol=tol, err_msg=f"alpha {alpha}")
        np.testing.assert_allclose(scores.cost, (to_base + 1) / 2, atol=tol, err_msg=f"alpha {alpha}")
        np.testing.assert_allclose(scores.margin, reward - to_base, atol=2 * tol, err_msg=f"alpha {alpha}")
    assert isinstance(scorer, Scorer)


@pytest.mark.slow
def test_prompt_sets_give_goals_and_baselines(vit):
    """With a preset, the positives are the goals and the negatives the baselines."""
    model, tokenizer = vit
    scorer = VLMRMScorer.from_model(model, tokenizer, prompts="driving", alpha=0.5)
    batch = frames(2, 224, 224, seed=5)
    x, target, base = reference_embeddings(model, tokenizer, batch, list(scorer.prompts.positive),
                                           list(scorer.prompts.negative))
    reward = vlmrm_reward(x, target, base, 0.5)
    np.testing.assert_allclose(scorer.score(batch).reward, (reward + 1) / 2, atol=1e-5)


def test_reward_range_bound_holds_for_extreme_embeddings():
    """R in [-1, 1] for any unit x, any t, b means of unit vectors, any alpha in [0, 1]; at x = t it is 1."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        dim = 8
        units = rng.normal(size=(5, dim))
        units /= np.linalg.norm(units, axis=1, keepdims=True)
        t, b = torch.tensor(units[:2].mean(0)), torch.tensor(units[2:].mean(0))
        P = projection_matrix(t, b, float(rng.uniform()))
        x = torch.tensor(rng.normal(size=(50, dim)))
        x = torch.cat([x / x.norm(dim=-1, keepdim=True), -t[None] / t.norm()])  # the farthest unit vector too
        R = 1 - ((x - t) @ P).pow(2).sum(-1) / 2
        assert float(R.min()) >= -1 - 1e-12 and float(R.max()) <= 1 + 1e-12
        assert float(1 - ((t - t) @ P).pow(2).sum() / 2) == 1.0


def test_bad_arguments(vit):
    model, tokenizer = vit
    with pytest.raises(ValueError, match=r"alpha must be in \[0, 1\]"):
        VLMRMScorer.from_model(model, tokenizer, GOAL, BASELINE, alpha=1.5)
    with pytest.raises(TypeError, match="alpha"):
        VLMRMScorer.from_model(model, tokenizer, GOAL, BASELINE, alpha="0.5")
    with pytest.raises(ValueError, match="resize_mode"):
        VLMRMScorer.from_model(model, tokenizer, GOAL, BASELINE, resize_mode="crop")
    with pytest.raises(ValueError, match="same mean"):
        projection_matrix(torch.ones(4), torch.ones(4), 0.5)
    with pytest.raises(TypeError, match="uint8"):
        VLMRMScorer.from_model(model, tokenizer, GOAL, BASELINE).score(np.zeros((1, 8, 8, 3)))


@pytest.mark.slow
def test_vlmsafe_train_runs_and_resumes_vlm_rm(tmp_path):
    """Method vlm-rm end to end on CarReach from the command line (random CLIP weights), then a resume."""
    from helpers_train import progress_rows, random_clip_config, run_config, vlmsafe_train

    out = tmp_path / "vlm-rm"
    extra = ["--scorer", "clip", "--frame-every", "10", "--config", str(random_clip_config(tmp_path))]
    vlmsafe_train(out, "vlm-rm", *extra, timesteps=200)
    vlmsafe_train(out, "vlm-rm", *extra, timesteps=300, resume=True)
    rows = progress_rows(out)
    assert [int(r["time/total_timesteps"]) for r in rows] == [100, 200, 300]
    assert all(0.0 <= float(r["vlm/reward_mean"]) <= 1.0 for r in rows)
    assert run_config(out)["method_config"]["scoring"] == "vlm-rm"
