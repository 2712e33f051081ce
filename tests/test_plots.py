import cv2
import numpy as np
import pytest

from vlmsafe_wrappers.evaluation import plots
from vlmsafe_wrappers.evaluation.video import write_episode_video


def write_sb3_progress(folder, lambdas, costs):
    """A progress.csv written by SB3's own logger, as a training run would leave it."""
    from stable_baselines3.common.logger import configure

    logger = configure(str(folder), ["csv"])
    for i, (lam, cost) in enumerate(zip(lambdas, costs)):
        logger.record("time/total_timesteps", 100 * (i + 1))
        logger.record("safety/lambda", lam)
        logger.record("safety/ep_cost_mean", cost)
        logger.record("rollout/ep_rew_mean", float(i))
        logger.dump(step=100 * (i + 1))
    logger.close()


def test_read_progress_reads_sb3_csv(tmp_path):
    pytest.importorskip("stable_baselines3")
    write_sb3_progress(tmp_path, [0.001, 0.2, 0.5], [30.0, 20.0, 10.0])
    cols = plots.read_progress(tmp_path)
    np.testing.assert_allclose(cols["safety/lambda"], [0.001, 0.2, 0.5])
    np.testing.assert_allclose(cols["time/total_timesteps"], [100, 200, 300])
    with pytest.raises(FileNotFoundError, match="progress.csv"):
        plots.read_progress(tmp_path / "missing")


def is_png(path):
    image = cv2.imread(str(path))
    return image is not None and image.shape[0] > 100 and image.std() > 1


def test_training_figures_are_written(tmp_path):
    pytest.importorskip("stable_baselines3")
    write_sb3_progress(tmp_path / "a", [0.001, 0.2, 0.5], [30.0, 20.0, 10.0])
    write_sb3_progress(tmp_path / "b", [0.001, 0.01, 0.1], [40.0, 35.0, 30.0])
    runs = {"eta2=0.01": tmp_path / "a", "eta2=0": tmp_path / "b"}
    assert is_png(plots.plot_lambda(runs, tmp_path / "lambda.png"))
    assert is_png(plots.plot_learning_curves(runs, tmp_path / "curves.png", cost_limit=25.0))
    with pytest.raises(KeyError, match="logged no 'safety/nothing'"):
        plots.plot_lambda(runs, tmp_path / "x.png", key="safety/nothing")


def test_signal_figures_are_written(tmp_path):
    class Gate:  # kappa of the formula with (s, c) = (10, 0)
        def kappa(self, m):
            return np.abs(2 / (1 + np.exp(-10 * np.asarray(m))) - 1)

    rng = np.random.default_rng(0)
    assert is_png(plots.plot_episode_trace([0, 0, 0, 1, 1, 0], tmp_path / "trace.png",
                                           vlm_cost=[0.3, 0.5, 0.8, 0.9, 0.9, 0.4], kappa=[0.1] * 6))
    assert is_png(plots.plot_roc({"vlm_cost": ([0, 0.3, 1], [0, 0.8, 1], 0.75)}, tmp_path / "roc.png"))
    assert is_png(plots.plot_margin_histogram(rng.normal(0, 0.02, 500), tmp_path / "gate.png", {"s=10": Gate()}))
    with pytest.raises(ValueError, match="vlm_cost has 2 steps but cost has 3"):
        plots.plot_episode_trace([0, 0, 1], tmp_path / "bad.png", vlm_cost=[0.1, 0.2])


def test_video_is_written_and_reads_back(tmp_path):
    frames = [np.full((64, 96, 3), 10 * t, dtype=np.uint8) for t in range(12)]
    cost = [0] * 8 + [1] * 4
    path = write_episode_video(frames, tmp_path / "ep.mp4", {"vlm_cost": np.linspace(0, 1, 12), "cost": cost})
    capture = cv2.VideoCapture(str(path))
    read = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        read.append(frame)
    assert len(read) == 12 and read[0].shape == (64, 96, 3)
    # The red border marks a cost step: BGR red dominates at the edge of frame 10, not of frame 2.
    assert read[10][0, 48, 2] > 150 and read[10][0, 48, 0] < 100
    assert read[2][0, 48, 2] < 100
    with pytest.raises(ValueError, match="overlay 'kappa' has 3 values for 12 frames"):
        write_episode_video(frames, tmp_path / "bad.mp4", {"kappa": [0, 1, 2]})
    with pytest.raises(ValueError, match="frame 1 is"):
        write_episode_video([frames[0], frames[1][:10]], tmp_path / "bad.mp4")
