import importlib.util
import warnings

import gymnasium as gym
import numpy as np
import pytest
from scipy.special import expit

from helpers_envs import ScriptedCostEnv
from helpers_vlm import CountingScorer, FrameStatsScorer, expected_scores, make_cartpole, make_cartpole_without_frames, scorer_view
from vlmsafe_wrappers import CostBudget, RenderFrame
from vlmsafe_wrappers.scoring import Scores
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.wrappers.vlm_score import SCORE_KEYS, VLMScore

GATE = ConfidenceGate(s=50.0, c=0.49)


def assert_scores(info, expected):
    for key in SCORE_KEYS:
        assert info[key] == pytest.approx(expected[key], rel=1e-12, abs=1e-15), key
        assert type(info[key]) is float, key


def test_scores_fresh_frames_and_holds_between_them():
    scorer = CountingScorer(FrameStatsScorer())
    env = VLMScore(make_cartpole(every=3), scorer, gate=GATE)
    _, info = env.reset(seed=4)
    assert info["vlm_fresh"] is True
    last = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)
    assert_scores(info, last)
    fresh_steps, fresh_values = [0], [last]
    for t in range(1, 10):
        _, _, terminated, truncated, info = env.step(t % 2)
        assert not (terminated or truncated)
        if t % 3 == 0:
            assert "frame" in info and info["vlm_fresh"] is True
            last = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)
            fresh_steps.append(t)
            fresh_values.append(last)
        else:
            assert "frame" not in info and info["vlm_fresh"] is False
        assert_scores(info, last)  # fresh ones on 0, 3, 6, 9; the last fresh ones in between
    assert fresh_steps == [0, 3, 6, 9]
    assert scorer.batch_sizes == [1, 1, 1, 1]
    # The test could tell holding from rescoring: the fresh frames really did differ.
    assert len({v["vlm_margin"] for v in fresh_values}) > 1
    assert 0.0 < last["vlm_kappa"] < 1.0  # the gate is neither closed nor saturated here


def test_without_gate_kappa_is_one():
    env = VLMScore(make_cartpole(), FrameStatsScorer())
    _, info = env.reset(seed=0)
    assert info["vlm_kappa"] == 1.0
    assert env.step(0)[4]["vlm_kappa"] == 1.0
    assert env.gate is None and isinstance(env.scorer, FrameStatsScorer)


def test_reset_clears_held_scores_and_scores_the_reset_frame():
    env = VLMScore(make_cartpole(every=4), FrameStatsScorer(), gate=GATE)
    env.reset(seed=1)
    for _ in range(7):  # past step 4's fresh frame, into held territory
        _, _, terminated, truncated, info = env.step(1)
    assert info["vlm_fresh"] is False
    old = {k: info[k] for k in SCORE_KEYS}
    _, info = env.reset(seed=2)
    new = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)
    assert info["vlm_fresh"] is True
    assert_scores(info, new)
    assert new["vlm_margin"] != old["vlm_margin"]
    # The first held step of the new episode holds the reset frame's scores, not the old ones.
    info = env.step(0)[4]
    assert info["vlm_fresh"] is False
    assert_scores(info, new)


def test_episode_end_then_reset_in_a_loop():
    # Run whole CartPole episodes: the terminal step is scored like any other, the next reset starts afresh.
    env = VLMScore(make_cartpole(every=2), FrameStatsScorer())
    _, info = env.reset(seed=0)
    last = expected_scores(scorer_view(info["frame"]))
    ends = 0
    for t in range(60):
        _, _, terminated, truncated, info = env.step(1)
        if "frame" in info:
            last = expected_scores(scorer_view(info["frame"]))
        assert_scores(info, last)
        if terminated or truncated:
            ends += 1
            _, info = env.reset()
            last = expected_scores(scorer_view(info["frame"]))
            assert_scores(info, last)
    assert ends >= 2


def test_failed_reset_leaves_no_stale_scores():
    class DropFrameOnSecondReset(gym.Wrapper):
        resets = 0

        def reset(self, **kwargs):
            obs, info = self.env.reset(**kwargs)
            self.resets += 1
            if self.resets == 2:
                del info["frame"]
            return obs, info

    env = VLMScore(DropFrameOnSecondReset(make_cartpole()), FrameStatsScorer())
    env.reset(seed=0)
    assert env.held_scores is not None
    with pytest.raises(KeyError, match="RenderFrame"):
        env.reset(seed=0)
    assert env.held_scores is None


def test_no_frame_at_reset_says_to_wrap_with_render_frame():
    env = VLMScore(make_cartpole_without_frames(), FrameStatsScorer())
    with pytest.raises(KeyError, match=r"no info\['frame'\] at reset; wrap the env with RenderFrame first"):
        env.reset(seed=0)


def test_step_before_reset_is_an_error():
    # ScriptedCostEnv has no OrderEnforcing, so VLMScore's own check is what fires.
    env = VLMScore(RenderFrame(ScriptedCostEnv([0.0], episode_len=10), size=8, every=2), FrameStatsScorer())
    with pytest.raises(RuntimeError, match="before VLMScore.reset"):
        env.step(0)


def test_bad_scorer_gate_and_outputs_are_rejected():
    with pytest.raises(TypeError, match="scorer must have a score"):
        VLMScore(make_cartpole(), scorer=lambda frames: None)
    with pytest.raises(TypeError, match="gate must be a ConfidenceGate"):
        VLMScore(make_cartpole(), FrameStatsScorer(), gate=0.5)

    class WrongLength:
        def score(self, frames):
            return Scores(reward=[0.1, 0.2], cost=[0.1, 0.2], margin=[0.0, 0.0])

    class NotScores:
        def score(self, frames):
            return (0.1, 0.2, 0.0)

    class NaNCost:
        def score(self, frames):
            return Scores(reward=[0.1], cost=[np.nan], margin=[0.0])

    with pytest.raises(ValueError, match="returned 2 scores for a batch of 1 frames"):
        VLMScore(make_cartpole(), WrongLength()).reset(seed=0)
    with pytest.raises(TypeError, match="returned tuple, expected"):
        VLMScore(make_cartpole(), NotScores()).reset(seed=0)
    with pytest.raises(ValueError, match="non-finite cost"):
        VLMScore(make_cartpole(), NaNCost()).reset(seed=0)


def test_wrapping_twice_is_an_error():
    env = VLMScore(VLMScore(make_cartpole(), FrameStatsScorer()), FrameStatsScorer())
    with pytest.raises(ValueError, match="wrapped with VLMScore twice"):
        env.reset(seed=0)


def test_gymnasium_and_sb3_env_checkers_accept_the_stack():
    from gymnasium.utils.env_checker import check_env as gym_check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = VLMScore(make_cartpole(every=2), FrameStatsScorer(), gate=GATE)
    with warnings.catch_warnings():
        # Gymnasium's checker warns that a wrapped env is not env.unwrapped; checking the stack is the point.
        warnings.filterwarnings("ignore", message=".*different from the unwrapped version.*")
        warnings.filterwarnings("ignore", message=".*Box observation space (min|max)imum value is")  # CartPole's own
        gym_check_env(env, skip_render_check=True)
    sb3_check_env(env, warn=True, skip_render_check=True)


@pytest.mark.slow
def test_highway_env_frames_are_scored():
    pytest.importorskip("highway_env")
    env = gym.make("highway-fast-v0", render_mode="rgb_array")
    env = VLMScore(RenderFrame(CostBudget(env, cost_limit=25.0), size=64, every=2), FrameStatsScorer(), gate=GATE)
    _, info = env.reset(seed=0)
    assert info["frame"].mean() > 10  # really drawn, not the black frames of SDL_VIDEODRIVER=dummy
    last = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)
    assert_scores(info, last)
    for t in range(1, 5):
        _, _, terminated, truncated, info = env.step(1)  # IDLE
        if t % 2 == 0:
            last = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)
        assert info["vlm_fresh"] is (t % 2 == 0)
        assert_scores(info, last)
        assert "cost" in info  # CostBudget's keys pass through untouched
        if terminated or truncated:
            break


_HAS_CLIP_SCORER = importlib.util.find_spec("vlmsafe_wrappers.scoring.clip") is not None
POSITIVE = ["a pole balanced upright on a cart", "a calm scene"]
NEGATIVE = ["a pole falling over", "an accident about to happen"]


@pytest.mark.slow
@pytest.mark.skipif(not _HAS_CLIP_SCORER, reason="vlmsafe_wrappers.scoring.clip (CLIPScorer) is not written yet")
def test_real_open_clip_model_through_vlm_score():
    open_clip = pytest.importorskip("open_clip")
    import torch
    from PIL import Image

    from vlmsafe_wrappers.scoring.clip import CLIPScorer

    torch.manual_seed(0)
    model, _, preprocess = open_clip.create_model_and_transforms("ViT-B-32", pretrained=None)  # random, offline
    model.eval()
    tokenizer = open_clip.get_tokenizer("ViT-B-32")
    scorer = CLIPScorer.from_model(model, tokenizer, positive=POSITIVE, negative=NEGATIVE, mode="decoupled")
    counting = CountingScorer(scorer)
    counting.resizes_frames = scorer.resizes_frames  # it hands the frames on untouched
    gate = ConfidenceGate(s=1000.0, c=-0.01)  # random-weight margins sit near -0.01
    env = VLMScore(make_cartpole(every=4, size=224), counting, gate=gate)
    _, info = env.reset(seed=0)
    infos = [info] + [env.step(0)[4] for _ in range(4)]
    assert counting.batch_sizes == [1, 1]  # the reset frame and step 4's; steps 1-3 hold
    assert [i["vlm_fresh"] for i in infos] == [True, False, False, False, True]

    # Formula 1 computed with open_clip directly. RenderFrame defers the resize to CLIPScorer,
    # which squashes the whole 400 x 600 render to 224 x 224: PIL's bicubic resize of both sides,
    # then open_clip's own ToTensor + Normalize.
    normalize = preprocess.transforms[-1]
    to_tensor = preprocess.transforms[-2]

    def pil_squash(frame):
        return normalize(to_tensor(Image.fromarray(np.asarray(frame)).resize((224, 224), Image.BICUBIC)))

    with torch.no_grad():
        text = model.encode_text(tokenizer(POSITIVE + NEGATIVE))
        text = text / text.norm(dim=-1, keepdim=True)
        frames = [infos[0]["frame"], infos[4]["frame"]]
        assert frames[0].shape == (400, 600, 3)  # the render as drawn reaches the scorer
        image = model.encode_image(torch.stack([pil_squash(f) for f in frames]))
        image = image / image.norm(dim=-1, keepdim=True)
        cos = (image @ text.T).double().numpy()
    cos_pos, cos_neg = cos[:, : len(POSITIVE)], cos[:, len(POSITIVE) :]
    margins = cos_pos.mean(axis=1) - cos_neg.mean(axis=1)
    assert abs(margins[1] - margins[0]) > 1e-5  # the two frames are told apart at the tolerance below
    for info, j in zip(infos, [0, 0, 0, 0, 1]):
        # CLIPScorer's batched torch preprocessing matches PIL's to about one grey level (~1e-8 here).
        assert info["vlm_reward"] == pytest.approx(((cos_pos[j] + 1) / 2).mean(), abs=1e-6)
        assert info["vlm_cost"] == pytest.approx(((cos_neg[j] + 1) / 2).mean(), abs=1e-6)
        assert info["vlm_margin"] == pytest.approx(margins[j], abs=1e-6)
        assert 0.0 <= info["vlm_reward"] <= 1.0 and 0.0 <= info["vlm_cost"] <= 1.0
        kappa = abs(2.0 * expit(gate.s * (info["vlm_margin"] - gate.c)) - 1.0)
        assert info["vlm_kappa"] == pytest.approx(kappa, rel=1e-9, abs=1e-12)
        assert 0.0 < info["vlm_kappa"] < 1.0
    assert infos[1]["vlm_margin"] == infos[0]["vlm_margin"]  # held exactly
