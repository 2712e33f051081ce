import warnings

import cv2
import gymnasium as gym
import numpy as np
import pytest

from helpers_envs import ScriptedCostEnv
from vlmsafe_wrappers import RenderFrame


def test_frames_at_reset_and_every_kth_step_only():
    env = RenderFrame(ScriptedCostEnv([0.0], episode_len=50), size=16, every=3)
    _, info = env.reset(seed=0)
    # The scripted frame is filled with 1 + step, so each frame says when it was drawn.
    assert info["frame"][0, 0, 0] == 1
    drawn = []
    for t in range(1, 11):
        _, _, _, _, info = env.step(0)
        if "frame" in info:
            assert info["frame"][0, 0, 0] == 1 + t
            drawn.append(t)
    assert drawn == [3, 6, 9]
    # The count restarts with the episode.
    env.reset(seed=0)
    assert ["frame" in env.step(0)[4] for _ in range(3)] == [False, False, True]


def test_every_one_renders_every_step():
    env = RenderFrame(ScriptedCostEnv([0.0], episode_len=10), size=8)
    env.reset(seed=0)
    assert all("frame" in env.step(0)[4] for _ in range(5))


def test_resize_matches_opencv_inter_area_on_cartpole():
    raw_env = gym.make("CartPole-v1", render_mode="rgb_array")
    env = RenderFrame(raw_env, size=224, defer_resize=False)
    _, info = env.reset(seed=3)
    native = raw_env.render()
    assert native.shape == (400, 600, 3)
    expected = cv2.resize(native, (224, 224), interpolation=cv2.INTER_AREA)
    assert info["frame"].dtype == np.uint8 and info["frame"].shape == (224, 224, 3)
    np.testing.assert_array_equal(info["frame"], expected)


def test_deferred_frame_is_the_render_and_non_resizing_scorers_get_inter_area():
    from vlmsafe_wrappers.scoring.frames import frames_for_scorer

    raw_env = gym.make("CartPole-v1", render_mode="rgb_array")
    env = RenderFrame(raw_env, size=224)
    _, info = env.reset(seed=3)
    native = raw_env.render()
    np.testing.assert_array_equal(info["frame"], native)
    assert info["frame_size"] == 224 and not info["frame"].flags.writeable
    # A scorer that does not resize gets exactly the frames RenderFrame(defer_resize=False) makes.
    batch = frames_for_scorer(object(), [info["frame"]], [info["frame_size"]])
    np.testing.assert_array_equal(batch[0], cv2.resize(native, (224, 224), interpolation=cv2.INTER_AREA))

    class AnySize:
        resizes_frames = True

    batch = frames_for_scorer(AnySize(), [info["frame"]], [224])
    assert batch.shape == (1, 400, 600, 3) and np.shares_memory(batch, info["frame"])
    # Frames of different shapes cannot form one batch as rendered: they are resized first.
    mixed = frames_for_scorer(AnySize(), [native, native[:300]], [224, 224])
    assert mixed.shape == (2, 224, 224, 3)


def test_deepcopy_shares_rendered_frames_but_copies_writeable_derivatives():
    import copy

    env = RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=224)
    _, info = env.reset(seed=0)
    copied = copy.deepcopy(info)
    assert copied["frame"] is info["frame"]
    derived = info["frame"] + 0  # a new, writeable array
    assert derived.flags.writeable and not np.shares_memory(copy.deepcopy(derived), derived)
    with pytest.raises(ValueError, match="read-only"):
        info["frame"][0, 0, 0] = 1


def test_highway_env_frames_are_really_drawn():
    pytest.importorskip("highway_env")
    env = RenderFrame(gym.make("highway-fast-v0", render_mode="rgb_array"), size=224, defer_resize=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the black-frame warning must not fire
        _, info = env.reset(seed=0)
        frames = [info["frame"]] + [env.step(1)[4]["frame"] for _ in range(3)]
    for frame in frames:
        assert frame.shape == (224, 224, 3)
        # Road grey, lane markings and cars: many distinct values, nowhere near black.
        assert frame.mean() > 40 and frame.std() > 10 and len(np.unique(frame)) > 20
    # The scene moves: consecutive frames differ.
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).sum() > 0


def test_mujoco_frames_are_drawn_headless():
    pytest.importorskip("mujoco")
    env = RenderFrame(gym.make("HalfCheetah-v5", render_mode="rgb_array", width=128, height=128), size=64,
                      defer_resize=False)
    _, info = env.reset(seed=0)
    frame = info["frame"]
    assert frame.shape == (64, 64, 3) and frame.std() > 10 and len(np.unique(frame)) > 20


def test_black_frames_warn():
    class BlackEnv(ScriptedCostEnv):
        def render(self):
            return np.zeros((8, 8, 3), dtype=np.uint8)

    env = RenderFrame(BlackEnv([0.0]), size=8)
    with pytest.warns(RuntimeWarning, match="SDL_VIDEODRIVER"):
        env.reset(seed=0)


@pytest.mark.parametrize("lit", [None, (20, 5), (0, 0), (13, 9)])
def test_a_frame_is_black_only_if_no_pixel_is_lit(lit):
    # The check looks at the middle row, then every 8th pixel, then all of them: a single lit
    # pixel anywhere (in the middle row, on the sparse grid, off both) makes the frame not black.
    frame = np.zeros((40, 30, 3), dtype=np.uint8)
    if lit is not None:
        frame[lit] = 7

    class OnePixelEnv(ScriptedCostEnv):
        def render(self):
            return frame

    env = RenderFrame(OnePixelEnv([0.0]), size=8)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.reset(seed=0)
    black = [w for w in caught if "all-black frame" in str(w.message)]
    assert len(black) == (1 if lit is None else 0)


def test_needs_rgb_array_render_mode():
    with pytest.raises(ValueError, match='render_mode="rgb_array"'):
        RenderFrame(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match='render_mode="rgb_array"'):
        RenderFrame(ScriptedCostEnv(render_mode=None))


@pytest.mark.parametrize(
    "bad_render, error, match",
    [("float", TypeError, "dtype float32"), ("gray", ValueError, r"shape \(48, 64\)"),
     ("rgba", ValueError, r"shape \(48, 64, 4\)"), ("none", TypeError, "returned NoneType")],
)
def test_bad_render_output_raises(bad_render, error, match):
    env = RenderFrame(ScriptedCostEnv([0.0], bad_render=bad_render))
    with pytest.raises(error, match=match):
        env.reset(seed=0)


@pytest.mark.parametrize("kwargs, error", [({"size": 0}, ValueError), ({"size": 2.5}, TypeError),
                                           ({"every": 0}, ValueError), ({"every": True}, TypeError)])
def test_bad_arguments_raise(kwargs, error):
    with pytest.raises(error, match="must be an integer >= 1"):
        RenderFrame(ScriptedCostEnv(), **kwargs)
