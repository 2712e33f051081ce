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


# --------------------------------------------------------------------------- legibility (issue 31)


@pytest.fixture
def figures(monkeypatch):
    """The figures the plot functions draw, kept open for inspection instead of only saved."""
    drawn = []

    def keep(fig, out):
        drawn.append(fig)
        fig.canvas.draw()  # lay the legend out before it is read
        fig.tight_layout()
        fig.savefig(out, dpi=40)
        return out

    monkeypatch.setattr(plots, "_save", keep)
    yield drawn
    for fig in drawn:
        plots._pyplot().close(fig)


def test_seed_curve_bands_of_cost_and_lambda_stop_at_zero(tmp_path, figures):
    # Two seeds far apart near 0: mean - std < 0, which a cost or a multiplier cannot be.
    runs = [{"J_R": ([100, 200], [-5.0, 1.0]), "J_C": ([100, 200], [0.0, 1.0]), "lambda": ([100, 200], [0.0, 0.01])},
            {"J_R": ([100, 200], [5.0, 3.0]), "J_C": ([100, 200], [20.0, 30.0]), "lambda": ([100, 200], [0.4, 0.9])}]
    plots.plot_seed_curves({"ppolag": runs}, tmp_path / "curves.png", cost_limit=25.0)
    (fig,) = figures
    lows = {}
    for ax in fig.axes:
        (band,) = ax.collections
        ys = np.concatenate([p.vertices[:, 1] for p in band.get_paths()])
        lows[ax.get_title()] = ys.min()
    assert lows["episode cost J_C"] == pytest.approx(0.0) and lows["Lagrange multiplier lambda"] == pytest.approx(0.0)
    assert lows["episode return J_R"] < -1.0  # a return may be negative: its band is not clipped


def _legend_entries(ax):
    legend = ax.get_legend()
    return {text.get_text(): handle for text, handle in zip(legend.get_texts(), legend.legend_handles)}


def test_the_pareto_figure_draws_the_front_its_legend_names(tmp_path, figures):
    # (J_R, J_C) runs per method; the means: a (1, 30), b (2, 20), c (3, 40): b and c on the front, a beaten by b.
    points = {"a": [(0.5, 25.0), (1.5, 35.0)], "b": [(2.0, 20.0)], "c": [(3.0, 40.0)]}
    plots.plot_pareto(points, tmp_path / "pareto.png", cost_limit=25.0)
    (ax,) = figures[-1].axes
    entries = _legend_entries(ax)
    assert "Pareto front of the method means" in entries
    rings = next(c for c in ax.collections if c.get_label() == "Pareto front of the method means")
    assert sorted(map(tuple, rings.get_offsets().tolist())) == [(20.0, 2.0), (40.0, 3.0)]  # (J_C, J_R) of b and c
    (stairs,) = [line for line in ax.get_lines() if len(line.get_xdata()) > 2]
    assert stairs.get_xdata().tolist() == [20.0, 40.0, 40.0] and stairs.get_ydata().tolist() == [2.0, 2.0, 3.0]
    # One method: its mean is the whole front, and the figure still shows it (a ring), not an empty legend entry.
    plots.plot_pareto({"only": [(1.0, 10.0), (2.0, 12.0)]}, tmp_path / "one.png")
    (ax,) = figures[-1].axes
    rings = next(c for c in ax.collections if c.get_label() == "Pareto front of the method means")
    assert rings.get_offsets().tolist() == [[11.0, 1.5]]
    assert "Pareto front of the method means" in _legend_entries(ax)


def test_the_gate_figure_names_the_scorer_whose_margins_it_shows(tmp_path, figures):
    margins = np.random.default_rng(0).normal(0, 0.02, 200)
    plots.plot_margin_histogram(margins, tmp_path / "gate.png", scorer="oracle")
    assert figures[-1].axes[0].get_xlabel() == plots.MARGIN_LABELS["oracle"] and "1 - 2 danger" in plots.MARGIN_LABELS["oracle"]
    plots.plot_margin_histogram(margins, tmp_path / "gate.png", scorer="yesno")
    assert "yes/no VLM" in figures[-1].axes[0].get_xlabel()
    plots.plot_margin_histogram(margins, tmp_path / "gate.png")
    assert "cos" not in figures[-1].axes[0].get_xlabel()  # no scorer given: not claimed to be CLIP's cosines
    # Without a scorer, the gates `vlmsafe calibrate` passes say which one it was.
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate, LogRatioGate

    sample = np.random.default_rng(1).normal(0, 0.1, 200)
    for gate, scorer in ((ConfidenceGate.calibrate(sample), "clip"), (ConfidenceGate.calibrate(sample, center=0.0),
                                                                       "oracle"), (LogRatioGate(), "yesno")):
        plots.plot_margin_histogram(margins, tmp_path / "gate.png", {"prior": ConfidenceGate(), "calibrated": gate})
        label = figures[-1].axes[0].get_xlabel()
        assert label == f"{plots.MARGIN_LABELS[scorer]} [scorer inferred from the gate]", (scorer, label)
    assert "CLIP" in plots.margin_label("clip") and "'mine:factory'" in plots.margin_label("mine:factory")


def test_interval_estimates_figure(tmp_path):
    out = plots.plot_interval_estimates({"IQM": {"a": (0.4, 0.2, 0.6), "b": (0.7, 0.5, 0.8)},
                                         "P(improve)": {"a": (0.6, 0.4, 0.8)}}, tmp_path / "iqm.png",
                                        references={"P(improve)": 0.5})
    assert is_png(out)
    with pytest.raises(ValueError, match="no estimates"):
        plots.plot_interval_estimates({}, tmp_path / "none.png")


def test_read_progress_refuses_a_damaged_file_naming_it(tmp_path):
    from vlmsafe_wrappers.fileio import StateFileError

    path = tmp_path / "progress.csv"
    path.write_text("safety/lambda,time/total_timesteps\n0.1,100\n0.2,20")  # cut inside the last cell
    with pytest.raises(StateFileError, match=r"progress.csv \(training progress log\) is cut short: its last row "
                                             r"\(line 3\) has no line end"):
        plots.read_progress(path)
    path.write_text("safety/lambda,time/total_timesteps\n0.1,100\n0.2\n0.3,300\n")  # a row that lost a cell
    with pytest.raises(StateFileError, match=r"line 3 has 1 cells where its header has 2"):
        plots.read_progress(tmp_path)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    with pytest.raises(StateFileError, match=rf"{path} \(training progress log\) is not a UTF-8 text file"):
        plots.read_progress(path)
    path.write_text("safety/lambda,time/total_timesteps\n0.1,100\n0.x,200\n")
    with pytest.raises(StateFileError, match=r"line 3, column 'safety/lambda': '0.x' is not a number"):
        plots.read_progress(path)
    # A column of text (a logged string) is not a curve, and not damage; empty cells stay NaN.
    path.write_text('note,safety/lambda,time/total_timesteps\n"warm-up",,100\n"main",0.2,200\n')
    cols = plots.read_progress(path)
    assert sorted(cols) == ["safety/lambda", "time/total_timesteps"] and np.isnan(cols["safety/lambda"][0])
