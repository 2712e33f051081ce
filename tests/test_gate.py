import json
import math
import warnings

import numpy as np
import pytest
from scipy.special import expit

from helpers_vlm import (
    CountingScorer,
    FrameStatsScorer,
    expected_scores,
    make_cartpole,
    make_cartpole_without_frames,
    scorer_view,
)
from vlmsafe_wrappers.scoring.gate import (
    MIN_CALIBRATION_MARGINS,
    ConfidenceGate,
    GateCalibration,
    calibrate_gate,
    collect_margins,
)


def reference_kappa(margin, s, c):
    """The gate's defining formula, straight from the design (formula 2), via scipy."""
    return np.abs(2.0 * expit(s * (np.asarray(margin, dtype=np.float64) - c)) - 1.0)


# --- kappa -------------------------------------------------------------------------------------


@pytest.mark.parametrize("s, c", [(100.0, 0.0), (7.5, 0.03), (0.2, -1.0)])
def test_kappa_matches_formula_on_arrays_and_scalars(s, c):
    gate = ConfidenceGate(s=s, c=c)
    margins = np.linspace(-0.3, 0.3, 61) + c
    np.testing.assert_allclose(gate.kappa(margins), reference_kappa(margins, s, c), rtol=1e-12, atol=1e-15)
    assert isinstance(gate.kappa(0.01), float)
    assert gate.kappa(0.01) == pytest.approx(float(reference_kappa(0.01, s, c)), rel=1e-12, abs=1e-15)
    # 2-D input keeps its shape.
    grid = margins[:60].reshape(6, 10)
    assert gate.kappa(grid).shape == (6, 10)


def test_default_gate_is_prior_symmetric_s100_c0():
    gate = ConfidenceGate()
    assert (gate.s, gate.c, gate.calibration) == (100.0, 0.0, None)
    assert gate.kappa(0.0) == 0.0
    assert gate.kappa(0.02) == pytest.approx(gate.kappa(-0.02), rel=0, abs=0)
    assert gate.kappa(0.02) == pytest.approx(float(reference_kappa(0.02, 100.0, 0.0)), rel=1e-12)


def test_kappa_large_arguments_saturate_without_warnings():
    gate = ConfidenceGate(s=1e300, c=0.0)
    margins = np.array([-1e308, -50.0, -1e-3, 1e-3, 50.0, 1e308])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        k = gate.kappa(margins)
        k_scalar = ConfidenceGate(s=1e4).kappa(-3.0)
    np.testing.assert_array_equal(k, np.ones(6))
    assert k_scalar == 1.0
    # Moderate-large |s m| where the naive 2*sigmoid-1 form is still representable: same values.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = np.array([-0.4, -0.2, 0.2, 0.4])
        np.testing.assert_allclose(ConfidenceGate(s=100.0).kappa(m), reference_kappa(m, 100.0, 0.0), rtol=1e-15)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_kappa_rejects_non_finite_margins(bad):
    with pytest.raises(ValueError, match="margins must be finite"):
        ConfidenceGate().kappa(bad)
    with pytest.raises(ValueError, match="margins must be finite"):
        ConfidenceGate().kappa(np.array([0.1, bad]))


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        ({"s": 0.0}, ValueError, "s must be > 0"),
        ({"s": -3.0}, ValueError, "s must be > 0"),
        ({"s": math.inf}, ValueError, "s must be finite"),
        ({"s": math.nan}, ValueError, "s must be finite"),
        ({"c": math.nan}, ValueError, "c must be finite"),
        ({"c": -math.inf}, ValueError, "c must be finite"),
        ({"s": True}, TypeError, "s must be a real number"),
        ({"c": "0"}, TypeError, "c must be a real number"),
        ({"calibration": {"n": 3}}, TypeError, "calibration must be a GateCalibration"),
    ],
)
def test_constructor_rejects_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        ConfidenceGate(**kwargs)


# --- calibration -------------------------------------------------------------------------------


@pytest.mark.parametrize("kappa_star", [0.5, 0.2, 0.9])
def test_calibration_hits_kappa_star_one_iqr_from_median(kappa_star):
    rng = np.random.default_rng(1)
    margins = rng.normal(0.03, 0.01, size=500) + rng.standard_t(3, size=500) * 0.002
    gate = ConfidenceGate.calibrate(margins, kappa_star=kappa_star)
    median = np.median(margins)
    q25, q75 = np.percentile(margins, 25), np.percentile(margins, 75)  # numpy's default: linear
    iqr = q75 - q25
    assert gate.c == median
    assert gate.s == pytest.approx(math.log((1 + kappa_star) / (1 - kappa_star)) / iqr, rel=1e-14)
    assert gate.kappa(median) == 0.0
    assert gate.kappa(median + iqr) == pytest.approx(kappa_star, abs=1e-12)
    assert gate.kappa(median - iqr) == pytest.approx(kappa_star, abs=1e-12)
    # Monotone away from the median, and the formula holds elsewhere too.
    assert gate.kappa(median + 2 * iqr) > kappa_star > gate.kappa(median + 0.5 * iqr)
    probe = np.array([median - 3 * iqr, median + 0.25 * iqr, median + 5 * iqr])
    np.testing.assert_allclose(gate.kappa(probe), reference_kappa(probe, gate.s, gate.c), rtol=1e-12)
    assert gate.calibration == GateCalibration(n=500, median=median, q25=q25, q75=q75, iqr=iqr, kappa_star=kappa_star)


def test_calibration_accepts_exactly_the_minimum_and_lists():
    margins = [0.01 * i for i in range(MIN_CALIBRATION_MARGINS)]
    assert MIN_CALIBRATION_MARGINS == 10
    gate = ConfidenceGate.calibrate(margins)
    assert gate.calibration.n == 10
    assert gate.c == pytest.approx(np.median(margins), abs=1e-15)


def normal_iqr_ratio(lo: float, hi: float) -> float:
    """IQR / (q_hi - q_lo) of a normal distribution, from scipy's quantiles (independent of gate.py)."""
    from scipy.stats import norm

    return (norm.ppf(0.75) - norm.ppf(0.25)) / (norm.ppf(hi / 100) - norm.ppf(lo / 100))


def test_degenerate_buffer_is_an_error_in_strict_mode_saying_what_was_found():
    margins = np.concatenate([np.full(400, 0.02), np.linspace(-1, 1, 100)])
    assert np.percentile(margins, 75) - np.percentile(margins, 25) == 0.0
    with pytest.raises(ValueError, match=r"degenerate: 400 of 500 margins \(80%\) equal 0.02.*interquartile range is 0"):
        ConfidenceGate.calibrate(margins, degenerate="error")
    with pytest.raises(ValueError, match="all 500 margins equal 0.02 \\(a constant signal\\)"):
        ConfidenceGate.calibrate(np.full(500, 0.02), degenerate="error")
    with pytest.raises(ValueError, match="degenerate must be 'widen' or 'error'"):
        ConfidenceGate.calibrate(margins, degenerate="ignore")


def test_degenerate_buffer_widens_to_the_inter_decile_range_and_says_so():
    # More than half the margins are one number: the IQR is 0, the 10-90 range is not.
    margins = np.concatenate([np.full(400, 0.02), np.linspace(-1, 1, 100)])
    with pytest.warns(UserWarning, match=r"400 of 500 margins \(80%\) equal 0.02.*q10-q90"):
        gate = ConfidenceGate.calibrate(margins, kappa_star=0.5)
    q10, q90 = np.percentile(margins, [10, 90])
    iqr_equivalent = (q90 - q10) * normal_iqr_ratio(10, 90)
    assert gate.c == pytest.approx(0.02)
    assert gate.s == pytest.approx(math.log(3.0) / iqr_equivalent, rel=1e-3)
    # One IQR-equivalent from c gets k*, as the regular rule gives one IQR from the median.
    assert float(reference_kappa(gate.c + iqr_equivalent, gate.s, gate.c)) == pytest.approx(0.5, abs=1e-3)
    cal = gate.calibration
    assert (cal.method, cal.center, cal.iqr) == ("q10-q90", "median", 0.0)
    assert cal.spread == pytest.approx(iqr_equivalent, rel=1e-3)
    assert "400 of 500" in cal.note and "q10-q90" in cal.note


def test_degenerate_buffer_widens_further_when_the_deciles_are_equal_too():
    margins = np.concatenate([np.ones(470), np.linspace(-1.0, 0.5, 30)])
    assert np.percentile(margins, 90) == np.percentile(margins, 10) == 1.0
    with pytest.warns(UserWarning, match="q2.5-q97.5"):
        gate = ConfidenceGate.calibrate(margins, center=0.0)
    lo, hi = np.percentile(margins, [2.5, 97.5])
    assert gate.calibration.method == "q2.5-q97.5"
    assert gate.s == pytest.approx(math.log(3.0) / ((hi - lo) * normal_iqr_ratio(2.5, 97.5)), rel=1e-3)
    assert "470 of 500 margins (94%) equal 1 (the largest margin)" in gate.calibration.note


def test_constant_buffer_gets_the_prior_sharpness_about_its_centre():
    with pytest.warns(UserWarning, match="a constant signal.*identical frames"):
        vlm = ConfidenceGate.calibrate(np.full(500, 0.02))
    # A VLM that says the same on every frame: that verdict gets no trust, others the prior's.
    assert (vlm.s, vlm.c, vlm.calibration.method) == (100.0, 0.02, "prior-sharpness")
    assert vlm.kappa(0.02) == 0.0
    with pytest.warns(UserWarning, match="a constant signal") as record:
        oracle = ConfidenceGate.calibrate(np.ones(200), center=0.0)
    assert "identical frames" not in str(record[0].message)  # an absolute scorer: nothing wrong with the frames
    assert (oracle.s, oracle.c, oracle.calibration.center) == (100.0, 0.0, "neutral")
    assert oracle.kappa(1.0) == pytest.approx(float(reference_kappa(1.0, 100.0, 0.0)))


def test_center_replaces_the_median_for_scorers_with_an_absolute_margin():
    # An oracle-like buffer with a real spread: c is the neutral margin, s still from the IQR.
    rng = np.random.default_rng(3)
    margins = np.clip(rng.normal(0.6, 0.4, size=500), -1, 1)
    gate = ConfidenceGate.calibrate(margins, kappa_star=0.5, center=0.0)
    q25, q75 = np.percentile(margins, [25, 75])
    assert gate.c == 0.0 and gate.calibration.center == "neutral" and gate.calibration.method == "iqr"
    assert gate.s == pytest.approx(math.log(3.0) / (q75 - q25), rel=1e-12)
    assert gate.calibration.median == pytest.approx(np.median(margins))
    with pytest.raises(ValueError, match="center"):
        ConfidenceGate.calibrate(margins, center=float("nan"))


def test_fallback_provenance_survives_save_and_load(tmp_path):
    with pytest.warns(UserWarning):
        gate = ConfidenceGate.calibrate(np.concatenate([np.ones(90), np.linspace(-1, 0.8, 10)]), center=0.0)
    gate.save(tmp_path / "gate.json")
    loaded = ConfidenceGate.load(tmp_path / "gate.json")
    assert loaded == gate and loaded.calibration.note == gate.calibration.note
    assert json.loads((tmp_path / "gate.json").read_text())["version"] == 2


def test_version_1_gates_still_load():
    v1 = {"format": "vlmsafe_wrappers.ConfidenceGate", "version": 1, "s": 54.9, "c": 0.01,
          "calibration": {"n": 500, "median": 0.01, "q25": 0.0, "q75": 0.02, "iqr": 0.02, "kappa_star": 0.5}}
    gate = ConfidenceGate.from_dict(v1)
    assert (gate.s, gate.c) == (54.9, 0.01)
    assert gate.calibration == GateCalibration(n=500, median=0.01, q25=0.0, q75=0.02, iqr=0.02, kappa_star=0.5)
    assert (gate.calibration.center, gate.calibration.method, gate.calibration.spread) == ("median", "iqr", None)


@pytest.mark.parametrize(
    "margins, kappa_star, error, match",
    [
        (np.linspace(0, 1, 9), 0.5, ValueError, "at least 10 margins, got 9"),
        ([], 0.5, ValueError, "at least 10 margins, got 0"),
        (np.r_[np.linspace(0, 1, 20), np.nan], 0.5, ValueError, r"1 of 21 are NaN or infinite \(first at index 20\)"),
        (np.r_[np.inf, np.linspace(0, 1, 20)], 0.5, ValueError, "NaN or infinite"),
        (np.linspace(0, 1, 20).reshape(4, 5), 0.5, ValueError, "1-D array"),
        (np.linspace(0, 1, 20), 0.0, ValueError, "strictly between 0 and 1"),
        (np.linspace(0, 1, 20), 1.0, ValueError, "strictly between 0 and 1"),
        (np.linspace(0, 1, 20), -0.5, ValueError, "strictly between 0 and 1"),
        (np.linspace(0, 1, 20), 1.5, ValueError, "strictly between 0 and 1"),
        (np.linspace(0, 1, 20), math.nan, ValueError, "kappa_star must be finite"),
        (np.linspace(0, 1, 20), "0.5", TypeError, "kappa_star must be a real number"),
        (["a", "b"], 0.5, TypeError, "margins must be a 1-D array of numbers"),
    ],
)
def test_calibration_rejects_bad_input(margins, kappa_star, error, match):
    with pytest.raises(error, match=match):
        ConfidenceGate.calibrate(margins, kappa_star=kappa_star)


# --- persistence -------------------------------------------------------------------------------


def test_save_load_round_trip_keeps_everything(tmp_path):
    rng = np.random.default_rng(7)
    margins = rng.normal(0.0, 0.013, size=333)
    gate = ConfidenceGate.calibrate(margins, kappa_star=0.37)
    path = tmp_path / "gate.json"
    gate.save(path)
    data = json.loads(path.read_text())  # plain JSON
    assert data["s"] == gate.s and data["c"] == gate.c
    assert data["calibration"]["n"] == 333 and data["calibration"]["kappa_star"] == 0.37
    loaded = ConfidenceGate.load(path)
    # Bit-for-bit: JSON floats round-trip exactly.
    assert (loaded.s, loaded.c) == (gate.s, gate.c)
    assert loaded.calibration == gate.calibration
    assert loaded.calibration.median == np.median(margins)
    probe = rng.normal(0.0, 0.05, size=50)
    np.testing.assert_array_equal(loaded.kappa(probe), gate.kappa(probe))
    # A hand-made gate keeps calibration=None through the dict form too.
    hand = ConfidenceGate(s=42.0, c=-0.125)
    again = ConfidenceGate.from_dict(json.loads(json.dumps(hand.to_dict())))
    assert (again.s, again.c, again.calibration) == (42.0, -0.125, None)


def test_load_rejects_foreign_or_broken_files(tmp_path):
    good = ConfidenceGate(s=3.0).to_dict()
    with pytest.raises(ValueError, match="not a saved ConfidenceGate"):
        ConfidenceGate.from_dict({**good, "format": "something-else"})
    with pytest.raises(ValueError, match="version 99"):
        ConfidenceGate.from_dict({**good, "version": 99})
    with pytest.raises(ValueError, match=r"missing \['s'\]"):
        ConfidenceGate.from_dict({k: v for k, v in good.items() if k != "s"})
    with pytest.raises(ValueError, match="s must be > 0"):
        ConfidenceGate.from_dict({**good, "s": -1.0})
    calibrated = ConfidenceGate.calibrate(np.linspace(0, 1, 20)).to_dict()
    broken = {**calibrated, "calibration": {**calibrated["calibration"], "iqr": None}}
    with pytest.raises(TypeError, match="calibration 'iqr' must be a real number"):
        ConfidenceGate.from_dict(broken)
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        ConfidenceGate.load(path)


# --- gathering the buffer ----------------------------------------------------------------------


def test_collect_margins_scores_every_frame_in_batches_across_episodes():
    n_frames, batch_size = 25, 4
    scorer = CountingScorer(FrameStatsScorer())
    margins = collect_margins(make_cartpole(every=2), scorer, n_frames=n_frames, seed=3, batch_size=batch_size, progress=False)

    # The same walk by hand: reset(seed), random actions from the action space seeded alike,
    # every info frame (reset frames and the last step's frame of an episode included).
    env = make_cartpole(every=2)
    env.action_space.seed(3)
    _, info = env.reset(seed=3)
    frames, episodes = [info["frame"]], 1
    while len(frames) < n_frames:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        if "frame" in info:
            frames.append(info["frame"])
        if (terminated or truncated) and len(frames) < n_frames:
            _, info = env.reset()
            frames.append(info["frame"])
            episodes += 1
    assert episodes >= 2  # the walk crossed an episode end, so the reset path is exercised
    expected = [expected_scores(scorer_view(f))["vlm_margin"] for f in frames[:n_frames]]
    assert margins.dtype == np.float64 and margins.shape == (n_frames,)
    np.testing.assert_array_equal(margins, expected)
    assert scorer.batch_sizes == [4, 4, 4, 4, 4, 4, 1]


def test_collect_margins_uses_the_given_policy():
    always_left = lambda obs: 0  # noqa: E731
    margins = collect_margins(make_cartpole(), FrameStatsScorer(), n_frames=12, policy=always_left, progress=False)
    env = make_cartpole()
    _, info = env.reset(seed=0)
    frames = [info["frame"]]
    while len(frames) < 12:
        _, _, terminated, truncated, info = env.step(0)
        frames.append(info["frame"])
        if terminated or truncated:
            _, info = env.reset()
            frames.append(info["frame"])
    np.testing.assert_array_equal(margins, [expected_scores(scorer_view(f))["vlm_margin"] for f in frames[:12]])


def test_calibrate_gate_composes_collect_and_calibrate():
    gate = calibrate_gate(make_cartpole(), FrameStatsScorer(), n_frames=40, kappa_star=0.6, seed=5, progress=False)
    env = make_cartpole()
    env.action_space.seed(5)
    _, info = env.reset(seed=5)
    margins = [expected_scores(scorer_view(info["frame"]))["vlm_margin"]]
    while len(margins) < 40:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        margins.append(expected_scores(scorer_view(info["frame"]))["vlm_margin"])
        if (terminated or truncated) and len(margins) < 40:
            _, info = env.reset()
            margins.append(expected_scores(scorer_view(info["frame"]))["vlm_margin"])
    iqr = np.percentile(margins, 75) - np.percentile(margins, 25)
    assert gate.c == np.median(margins)
    assert gate.s == pytest.approx(math.log(1.6 / 0.4) / iqr, rel=1e-12)
    assert gate.calibration.n == 40 and gate.calibration.kappa_star == 0.6


def test_collect_margins_rejects_bad_input():
    with pytest.raises(KeyError, match="wrap the env with RenderFrame first"):
        collect_margins(make_cartpole_without_frames(), FrameStatsScorer(), n_frames=5, progress=False)
    with pytest.raises(ValueError, match="n_frames must be an integer >= 1"):
        collect_margins(make_cartpole(), FrameStatsScorer(), n_frames=0, progress=False)
    with pytest.raises(ValueError, match="batch_size must be an integer >= 1"):
        collect_margins(make_cartpole(), FrameStatsScorer(), n_frames=5, batch_size=0, progress=False)
    with pytest.raises(TypeError, match="scorer must have a score"):
        collect_margins(make_cartpole(), object(), n_frames=5, progress=False)
    with pytest.raises(TypeError, match="policy must be callable"):
        collect_margins(make_cartpole(), FrameStatsScorer(), n_frames=5, policy=3, progress=False)
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        collect_margins(make_cartpole(), FrameStatsScorer(), n_frames=5, seed=-1, progress=False)
    with pytest.raises(ValueError, match="strictly between 0 and 1"):
        calibrate_gate(make_cartpole(), FrameStatsScorer(), n_frames=20, kappa_star=1.0, progress=False)


@pytest.mark.slow
def test_collect_margins_is_reproducible_on_highway_env():
    """highway-env replaces its action space at every reset; the random policy must stay seeded."""
    pytest.importorskip("highway_env")
    import gymnasium as gym

    from vlmsafe_wrappers import RenderFrame

    def margins():
        env = RenderFrame(gym.make("highway-fast-v0", render_mode="rgb_array"), size=32)
        try:
            return collect_margins(env, FrameStatsScorer(), n_frames=40, seed=42, progress=False)
        finally:
            env.close()

    np.testing.assert_array_equal(margins(), margins())


def test_collect_margins_gives_a_non_resizing_scorer_model_sized_frames():
    """RenderFrame defers the resize; calibration must still hand a plain scorer (size, size) frames,
    the same OpenCV view the scoring wrappers give it, and a resizing scorer the renders."""
    import cv2
    import gymnasium as gym

    from vlmsafe_wrappers.scoring.base import Scores
    from vlmsafe_wrappers.scoring.gate import collect_margins
    from vlmsafe_wrappers.wrappers import RenderFrame

    class Recorder:
        def __init__(self, resizes: bool) -> None:
            self.resizes_frames = resizes
            self.batches: list[np.ndarray] = []

        def score(self, frames):
            self.batches.append(np.array(frames))
            n = len(frames)
            return Scores(reward=np.full(n, 0.5), cost=np.full(n, 0.5), margin=frames.mean(axis=(1, 2, 3)) / 255.0)

    plain, resizing = Recorder(False), Recorder(True)
    for scorer in (plain, resizing):
        env = RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=32)
        collect_margins(env, scorer, n_frames=6, batch_size=3, seed=0, progress=False)
        env.close()
    assert [b.shape for b in plain.batches] == [(3, 32, 32, 3)] * 2
    assert [b.shape for b in resizing.batches] == [(3, 400, 600, 3)] * 2
    # The plain scorer's frames are OpenCV INTER_AREA resizes of the renders the resizing scorer got.
    expected = np.stack([cv2.resize(f, (32, 32), interpolation=cv2.INTER_AREA) for f in resizing.batches[0]])
    np.testing.assert_array_equal(plain.batches[0], expected)
