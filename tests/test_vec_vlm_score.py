"""The vector forms of VLMScore against the single-env one: same seeds, same actions, same scores.

Each reference below runs independent single-env ``VLMScore`` stacks (itself checked against
hand-computed scores in test_vlm_score.py) through the auto-reset semantics of the vector API
under test, so the vector wrapper must reproduce them env by env and step by step.
"""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecMonitor

from helpers_vlm import (  # noqa: I001
    scorer_view,
    CountingScorer,
    FrameStatsScorer,
    cartpole_factory,
    expected_scores,
    make_cartpole,
    make_cartpole_without_frames,
)
from vlmsafe_wrappers.sb3.vec_score import VecVLMScore
from vlmsafe_wrappers.scoring import Scores
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.wrappers.vector_vlm_score import VectorVLMScore
from vlmsafe_wrappers.wrappers.vlm_score import SCORE_KEYS, VLMScore

GATE = ConfidenceGate(s=50.0, c=0.49)
EVERY = 3
# Env 1 truncates at 13 steps, env 0 runs to termination: both kinds of episode end occur.
FACTORIES = [cartpole_factory(every=EVERY), cartpole_factory(every=EVERY, max_episode_steps=13)]
SEED = 20


def scores_of(info):
    return {key: info[key] for key in SCORE_KEYS}, info["vlm_fresh"]


def vector_entry(infos, i):
    return {key: float(infos[key][i]) for key in SCORE_KEYS}, bool(infos["vlm_fresh"][i])


def random_actions(steps, n, seed=0):
    return np.random.default_rng(seed).integers(0, 2, size=(steps, n))


# --- Stable-Baselines3 VecEnv -------------------------------------------------------------------


def sb3_reference(actions):
    """Per env and step: the step info's scores, and (after a done) the next episode's reset scores."""
    n = actions.shape[1]
    envs = [VLMScore(FACTORIES[i](), FrameStatsScorer(), gate=GATE) for i in range(n)]
    first = [scores_of(env.reset(seed=SEED + i)[1]) for i, env in enumerate(envs)]
    steps, resets, dones = [], [], []
    for row in actions:
        step_row, reset_row, done_row = [], [], []
        for env, action in zip(envs, row):
            _, _, terminated, truncated, info = env.step(int(action))
            step_row.append(scores_of(info))
            done_row.append(terminated or truncated)
            # SB3 auto-reset: reset() with no seed right after the episode ends.
            reset_row.append(scores_of(env.reset()[1]) if done_row[-1] else None)
        steps.append(step_row)
        resets.append(reset_row)
        dones.append(done_row)
    return first, steps, resets, np.array(dones)


def check_sb3_against_reference(venv_cls, steps=45):
    actions = random_actions(steps, 2)
    first, ref_steps, ref_resets, ref_dones = sb3_reference(actions)
    scorer = CountingScorer(FrameStatsScorer())
    venv = VecVLMScore(venv_cls(FACTORIES), scorer, gate=GATE)
    try:
        venv.seed(SEED)
        venv.reset()
        assert scorer.batch_sizes == [2]  # both reset frames in one call
        assert [scores_of(venv.reset_infos[i]) for i in range(2)] == first
        expected_batches = [2]
        done_fresh = done_held = 0
        for t, row in enumerate(actions):
            _, _, dones, infos = venv.step(row)
            np.testing.assert_array_equal(dones, ref_dones[t])
            for i in range(2):
                assert scores_of(infos[i]) == ref_steps[t][i], (t, i)
                assert ("frame" in infos[i]) == ref_steps[t][i][1]  # frames stay in the infos
                if dones[i]:
                    assert "terminal_observation" in infos[i]
                    assert scores_of(venv.reset_infos[i]) == ref_resets[t][i], (t, i)
                    done_fresh += ref_steps[t][i][1]
                    done_held += not ref_steps[t][i][1]
            n_fresh = sum(fresh for _, fresh in ref_steps[t])
            if n_fresh + dones.sum():
                expected_batches.append(int(n_fresh + dones.sum()))
            assert scorer.batch_sizes == expected_batches, t  # ONE call per step, with every new frame
        # Both kinds of episode end were seen: on a rendered step and between renders.
        assert done_fresh >= 1 and done_held >= 1
    finally:
        venv.close()


def test_dummy_vec_env_matches_single_env_scoring():
    check_sb3_against_reference(DummyVecEnv)


@pytest.mark.slow
def test_subproc_vec_env_matches_single_env_scoring():
    check_sb3_against_reference(SubprocVecEnv, steps=30)


def test_reset_scores_reset_frames_by_hand():
    venv = VecVLMScore(DummyVecEnv(FACTORIES), FrameStatsScorer(), gate=GATE)
    venv.seed(3)
    venv.reset()
    for i in range(2):
        info = venv.reset_infos[i]
        by_hand = expected_scores(scorer_view(info["frame"]), s=GATE.s, c=GATE.c)
        for key in SCORE_KEYS:
            assert info[key] == pytest.approx(by_hand[key], rel=1e-12)
        assert info["vlm_fresh"] is True
    # The first step (not a render step with every=3) holds the reset scores.
    _, _, _, infos = venv.step(np.array([0, 1]))
    for i in range(2):
        assert infos[i]["vlm_fresh"] is False
        assert infos[i]["vlm_margin"] == venv.reset_infos[i]["vlm_margin"]


def test_reset_frames_are_read_below_other_vec_wrappers():
    # VecMonitor has its own, never-filled reset_infos; the frames come from the DummyVecEnv below.
    venv = VecVLMScore(VecMonitor(DummyVecEnv(FACTORIES)), FrameStatsScorer())
    venv.seed(0)
    venv.reset()
    assert all(venv.reset_infos[i]["vlm_fresh"] for i in range(2))
    for _ in range(30):
        _, _, dones, infos = venv.step(np.array([1, 1]))
        for i in np.flatnonzero(dones):
            assert "episode" in infos[i]  # VecMonitor's keys survive
            info = venv.reset_infos[i]
            assert info["vlm_margin"] == pytest.approx(expected_scores(scorer_view(info["frame"]))["vlm_margin"], rel=1e-12)


def test_missing_frames_say_to_wrap_with_render_frame():
    venv = VecVLMScore(DummyVecEnv([make_cartpole_without_frames] * 2), FrameStatsScorer())
    with pytest.raises(KeyError, match=r"no 'frame' in reset_infos\[0\].*wrap the env with RenderFrame first"):
        venv.reset()


def test_vec_step_before_reset_and_double_scoring_are_errors():
    venv = VecVLMScore(DummyVecEnv(FACTORIES), FrameStatsScorer())
    with pytest.raises(RuntimeError, match="before VecVLMScore.reset"):
        venv.step(np.array([0, 0]))
    scored_inside = lambda: VLMScore(make_cartpole(), FrameStatsScorer())  # noqa: E731
    venv = VecVLMScore(DummyVecEnv([scored_inside, scored_inside]), FrameStatsScorer())
    with pytest.raises(ValueError, match="wrapped with VLMScore too"):
        venv.reset()
    with pytest.raises(TypeError, match="scorer must have a score"):
        VecVLMScore(DummyVecEnv(FACTORIES), scorer=None)


# --- Gymnasium vector envs ----------------------------------------------------------------------


def gymnasium_reference(actions, mode):
    """Per step: expected (scores, fresh) per env at the top level, and in final_info (SAME_STEP)."""
    n = actions.shape[1]
    envs = [VLMScore(FACTORIES[i](), FrameStatsScorer(), gate=GATE) for i in range(n)]
    first = [scores_of(env.reset(seed=SEED + i)[1]) for i, env in enumerate(envs)]
    resets_next = [False] * n
    top, final = [], []
    for row in actions:
        top_row, final_row = [], [None] * n
        for i, (env, action) in enumerate(zip(envs, row)):
            if mode == AutoresetMode.NEXT_STEP and resets_next[i]:
                # NEXT_STEP: this step is the reset (the action is ignored); its info is the reset info.
                top_row.append(scores_of(env.reset()[1]))
                resets_next[i] = False
                continue
            _, _, terminated, truncated, info = env.step(int(action))
            if terminated or truncated:
                if mode == AutoresetMode.NEXT_STEP:
                    top_row.append(scores_of(info))
                    resets_next[i] = True
                else:  # SAME_STEP: the ended step goes to final_info, the reset info is the top level
                    final_row[i] = scores_of(info)
                    top_row.append(scores_of(env.reset()[1]))
            else:
                top_row.append(scores_of(info))
        top.append(top_row)
        final.append(final_row)
    return first, top, final


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_sync_vector_env_matches_single_env_scoring(mode):
    actions = random_actions(45, 2, seed=0)
    first, ref_top, ref_final = gymnasium_reference(actions, mode)
    scorer = CountingScorer(FrameStatsScorer())
    envs = VectorVLMScore(SyncVectorEnv(FACTORIES, autoreset_mode=mode), scorer, gate=GATE)
    assert envs.autoreset_mode == mode
    _, infos = envs.reset(seed=SEED)
    assert [vector_entry(infos, i) for i in range(2)] == first
    assert scorer.batch_sizes == [2]
    expected_batches = [2]
    ends, ended_fresh = 0, set()
    for t, row in enumerate(actions):
        _, _, terminated, truncated, infos = envs.step(row)
        for i in range(2):
            assert vector_entry(infos, i) == ref_top[t][i], (t, i)
            assert infos["_vlm_reward"][i] and infos["_vlm_fresh"][i]
        n_frames = sum(fresh for _, fresh in ref_top[t])
        ended = np.logical_or(terminated, truncated)
        if mode == AutoresetMode.SAME_STEP and ended.any():
            final_info = infos["final_info"]
            for i in range(2):
                assert final_info["_vlm_margin"][i] == ended[i]
                if ended[i]:
                    assert vector_entry(final_info, i) == ref_final[t][i], (t, i)
                    n_frames += ref_final[t][i][1]
                    ended_fresh.add(ref_final[t][i][1])
        elif ended.any():
            ended_fresh.update(ref_top[t][i][1] for i in np.flatnonzero(ended))
        ends += ended.sum()
        if n_frames:
            expected_batches.append(int(n_frames))
        assert scorer.batch_sizes == expected_batches, t  # ONE call per step, with every new frame
    assert ends >= 3
    assert ended_fresh == {True, False}  # episodes ended both on a rendered step and between renders


def test_disabled_autoreset_resets_only_the_masked_sub_envs():
    envs = VectorVLMScore(SyncVectorEnv(FACTORIES, autoreset_mode=AutoresetMode.DISABLED), FrameStatsScorer())
    envs.reset(seed=0)
    ended = np.zeros(2, dtype=bool)
    for _ in range(40):
        _, _, terminated, truncated, infos = envs.step(np.array([1, 1]))
        ended = np.logical_or(terminated, truncated)
        if ended.any():
            break
    assert ended.any()
    held_before = {key: envs.held_scores[key].copy() for key in SCORE_KEYS}
    mask = ended.copy()
    _, infos = envs.reset(options={"reset_mask": mask})
    np.testing.assert_array_equal(infos["_vlm_margin"], mask)
    np.testing.assert_array_equal(infos["vlm_fresh"], mask)
    for i in range(2):
        if mask[i]:
            assert infos["vlm_margin"][i] == pytest.approx(expected_scores(scorer_view(infos["frame"][i]))["vlm_margin"], rel=1e-12)
        else:
            assert envs.held_scores["vlm_margin"][i] == held_before["vlm_margin"][i]


def test_vector_missing_frames_and_metadata_are_errors():
    envs = VectorVLMScore(SyncVectorEnv([make_cartpole_without_frames] * 2), FrameStatsScorer())
    with pytest.raises(KeyError, match=r"sub-env\(s\) \[0, 1\] at reset; wrap the env with RenderFrame first"):
        envs.reset(seed=0)
    base = SyncVectorEnv(FACTORIES)
    del base.metadata["autoreset_mode"]
    with pytest.raises(ValueError, match=r"needs env.metadata\['autoreset_mode'\]"):
        VectorVLMScore(base, FrameStatsScorer())
    with pytest.raises(TypeError, match="gate must be a ConfidenceGate"):
        VectorVLMScore(SyncVectorEnv(FACTORIES), FrameStatsScorer(), gate="s=100")


@pytest.mark.slow
def test_async_vector_env_matches_sync():
    actions = random_actions(20, 2, seed=2)
    sync = VectorVLMScore(SyncVectorEnv(FACTORIES), FrameStatsScorer(), gate=GATE)
    scorer = CountingScorer(FrameStatsScorer())
    asynchronous = VectorVLMScore(gym.vector.AsyncVectorEnv(FACTORIES), scorer, gate=GATE)
    try:
        _, a = sync.reset(seed=SEED)
        _, b = asynchronous.reset(seed=SEED)
        assert [vector_entry(a, i) for i in range(2)] == [vector_entry(b, i) for i in range(2)]
        for row in actions:
            a, b = sync.step(row)[4], asynchronous.step(row)[4]
            assert [vector_entry(a, i) for i in range(2)] == [vector_entry(b, i) for i in range(2)]
        assert all(size <= 2 for size in scorer.batch_sizes)
    finally:
        asynchronous.close()
        sync.close()


class OutOfRange:
    """A broken backend: one score outside [0, 1] (or not finite) in an otherwise valid batch."""

    def __init__(self, field, value):
        self.field, self.value = field, value

    def score(self, frames):
        n = len(frames)
        values = {"reward": np.full(n, 0.5), "cost": np.full(n, 0.5), "margin": np.zeros(n)}
        values[self.field][-1] = self.value
        return Scores(**values)


@pytest.mark.parametrize("field, value, match", [
    ("reward", 1.5, r"OutOfRange.score returned reward values outside \[0, 1\]"),
    ("cost", -0.25, r"OutOfRange.score returned cost values outside \[0, 1\]"),
    ("reward", np.nan, "OutOfRange.score returned non-finite reward"),
    ("margin", np.inf, "OutOfRange.score returned non-finite margin"),
])
def test_out_of_range_scores_are_errors_naming_the_scorer_in_every_wrapper(field, value, match):
    scorer = OutOfRange(field, value)
    with pytest.raises(ValueError, match=match):
        VLMScore(make_cartpole(), scorer).reset(seed=0)
    with pytest.raises(ValueError, match=match):
        VecVLMScore(DummyVecEnv(FACTORIES), scorer).reset()
    with pytest.raises(ValueError, match=match):
        VectorVLMScore(SyncVectorEnv(FACTORIES), scorer).reset(seed=0)


def test_scores_at_the_bounds_are_accepted():
    class Bounds:
        def score(self, frames):
            n = len(frames)
            return Scores(reward=np.ones(n), cost=np.zeros(n), margin=np.full(n, -2.0))

    _, info = VLMScore(make_cartpole(), Bounds()).reset(seed=0)
    assert (info["vlm_reward"], info["vlm_cost"], info["vlm_margin"]) == (1.0, 0.0, -2.0)
