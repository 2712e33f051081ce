"""The confidence gate: how far to trust the VLM on a frame, from its margin (formulas 2 and 3).

``kappa(m) = |2 sigmoid(s (m - c)) - 1|`` is 0 where the VLM cannot tell the positive prompts from
the negative ones (m = c) and tends to 1 where it clearly can. ``ConfidenceGate.calibrate`` picks
(s, c) from a buffer of margins gathered under a random policy, so that the gate is relative to
what this VLM says about this environment; ``collect_margins`` gathers that buffer.
"""

from __future__ import annotations

import json
import copy
import math
import numbers
import os
from dataclasses import asdict, dataclass
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.scoring.base import Scorer, Scores
from vlmsafe_wrappers.validation import check_finite, check_positive_int, check_seed

#: the fewest margins ``ConfidenceGate.calibrate`` accepts. With fewer, the quartiles that set s
#: move a lot from one frame to the next; the paper's default buffer is 500 frames.
MIN_CALIBRATION_MARGINS = 10

#: what ``to_dict`` writes under "format", so ``from_dict`` can refuse some other JSON file.
_FORMAT = "vlmsafe_wrappers.ConfidenceGate"
_FORMAT_VERSION = 1


@dataclass(frozen=True)
class GateCalibration:
    """Where a calibrated gate's (s, c) came from: the margin buffer's size and statistics.

    Attributes:
        n: number of margins in the buffer.
        median: median of the buffer (becomes c).
        q25, q75: 25th and 75th percentiles (numpy's default linear interpolation).
        iqr: q75 - q25.
        kappa_star: the kappa a margin one IQR above the median gets.

    Example:
        >>> gate = ConfidenceGate.calibrate(np.linspace(-0.1, 0.1, 101))
        >>> gate.calibration.n, round(gate.calibration.iqr, 6), gate.calibration.kappa_star
        (101, 0.1, 0.5)
    """

    n: int
    median: float
    q25: float
    q75: float
    iqr: float
    kappa_star: float


class ConfidenceGate:
    """``kappa(m) = |2 sigmoid(s (m - c)) - 1|``: trust in the VLM's verdict on a frame of margin m.

    Args:
        s: the gate's sharpness, finite and > 0. The default 100 is the paper's prior-symmetric
            gate for raw CLIP margins (a few hundredths apart).
        c: the margin the gate treats as "no opinion" (kappa = 0 there), finite.
        calibration: provenance when the gate came from ``calibrate`` (None for a hand-made gate).

    Example:
        >>> gate = ConfidenceGate(s=100.0, c=0.0)
        >>> round(gate.kappa(0.01), 4), gate.kappa(0.0)
        (0.4621, 0.0)
        >>> gate.kappa(np.array([-0.05, 0.05])).round(4)
        array([0.9866, 0.9866])
    """

    def __init__(self, s: float = 100.0, c: float = 0.0, calibration: GateCalibration | None = None) -> None:
        self.s = check_finite(s, "s")
        if self.s <= 0.0:
            raise ValueError(f"s must be > 0 (a gate with s <= 0 never opens or inverts), got {self.s!r}")
        self.c = check_finite(c, "c")
        if calibration is not None and not isinstance(calibration, GateCalibration):
            raise TypeError(f"calibration must be a GateCalibration or None, got {type(calibration).__name__}")
        self.calibration = calibration

    def kappa(self, margin: float | np.ndarray) -> float | np.ndarray:
        """kappa for one margin (returns a float) or an array of margins (returns a float64 array).

        Computed as ``tanh(|s (m - c)| / 2)``, which equals ``|2 sigmoid(s (m - c)) - 1|`` and never
        overflows: exp is never evaluated, and tanh saturates to exactly 1.0 for large arguments.

        Raises ValueError for NaN or infinite margins (a scorer bug upstream; kappa would hide it).

        Example:
            >>> ConfidenceGate(s=2.0).kappa([0.0, 1e308])
            array([0., 1.])
        """
        m = np.asarray(margin, dtype=np.float64)
        if not np.all(np.isfinite(m)):
            bad = m[~np.isfinite(m)] if m.ndim else m
            raise ValueError(f"margins must be finite, got {np.ravel(bad)[:5].tolist()} (check the scorer's output)")
        # s * (m - c) can overflow to inf for huge margins; inf is the right limit (tanh(inf) = 1),
        # so the overflow is expected and its warning would only be noise.
        with np.errstate(over="ignore"):
            x = self.s * (m - self.c)
        k = np.tanh(np.abs(x) / 2.0)
        if np.ndim(margin) == 0:
            return float(k)
        return k

    __call__ = kappa

    @classmethod
    def calibrate(cls, margins, kappa_star: float = 0.5) -> "ConfidenceGate":
        """A gate from a buffer of margins: ``c = median``, ``s = log((1+k*)/(1-k*)) / IQR``.

        A margin one IQR above (or below) the median then gets kappa = k* exactly, and the median
        gets kappa = 0. IQR = q75 - q25 with numpy's default (linear) percentile interpolation.

        Args:
            margins: 1-D array-like of at least ``MIN_CALIBRATION_MARGINS`` (10) finite margins,
                e.g. from ``collect_margins`` (the paper uses 500 under a random policy).
            kappa_star: the kappa one IQR from the median, strictly between 0 and 1.

        Raises ValueError for too few margins, NaN/inf margins, kappa_star outside (0, 1), or a
        degenerate buffer (IQR = 0, usually identical frames).

        Example:
            >>> rng = np.random.default_rng(0)
            >>> gate = ConfidenceGate.calibrate(rng.normal(0.02, 0.01, size=500), kappa_star=0.5)
            >>> m = gate.calibration.median + gate.calibration.iqr
            >>> round(gate.kappa(m), 12)
            0.5
        """
        kappa_star = check_finite(kappa_star, "kappa_star")
        if not 0.0 < kappa_star < 1.0:
            raise ValueError(
                f"kappa_star must be strictly between 0 and 1 (the kappa one IQR from the median), got {kappa_star!r}"
            )
        try:
            buffer = np.asarray(margins, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(f"margins must be a 1-D array of numbers, got {type(margins).__name__}") from None
        if buffer.ndim != 1:
            raise ValueError(f"margins must be a 1-D array (one margin per frame), got shape {buffer.shape}")
        if len(buffer) < MIN_CALIBRATION_MARGINS:
            raise ValueError(
                f"calibration needs at least {MIN_CALIBRATION_MARGINS} margins, got {len(buffer)}; "
                f"gather more frames (collect_margins(env, scorer, n_frames=500) is the paper's default)"
            )
        bad = ~np.isfinite(buffer)
        if bad.any():
            raise ValueError(
                f"margins must be finite, but {int(bad.sum())} of {len(buffer)} are NaN or infinite "
                f"(first at index {int(np.argmax(bad))}); check the scorer's output"
            )
        q25, median, q75 = (float(q) for q in np.percentile(buffer, [25.0, 50.0, 75.0]))
        iqr = q75 - q25
        if not iqr > 0.0:
            raise ValueError(
                f"the margin buffer is degenerate: its interquartile range is 0 (median {median!r}, {len(buffer)} "
                f"margins), so no sharpness s can be derived. The frames are probably all identical (e.g. black "
                f"frames from SDL_VIDEODRIVER=dummy, or an env that does not move under the policy); check a few "
                f"info['frame'] images, or build ConfidenceGate(s, c) by hand"
            )
        s = math.log((1.0 + kappa_star) / (1.0 - kappa_star)) / iqr
        if not math.isfinite(s):
            raise ValueError(
                f"the margin buffer's interquartile range {iqr!r} is too small to give a finite sharpness s; "
                f"the frames are probably near-identical"
            )
        provenance = GateCalibration(n=len(buffer), median=median, q25=q25, q75=q75, iqr=iqr, kappa_star=kappa_star)
        return cls(s=s, c=median, calibration=provenance)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON state: s, c and the calibration provenance (None for a hand-made gate).

        Example:
            >>> ConfidenceGate(s=50.0, c=0.01).to_dict()["s"]
            50.0
        """
        return {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "s": self.s,
            "c": self.c,
            "calibration": None if self.calibration is None else asdict(self.calibration),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ConfidenceGate":
        """Rebuild a gate from ``to_dict``'s output, validating every field.

        Example:
            >>> gate = ConfidenceGate(s=50.0, c=0.01)
            >>> ConfidenceGate.from_dict(gate.to_dict()) == gate
            True
        """
        if not isinstance(data, dict):
            raise TypeError(f"ConfidenceGate.from_dict needs a dict, got {type(data).__name__}")
        if data.get("format") != _FORMAT:
            raise ValueError(
                f"not a saved ConfidenceGate: 'format' is {data.get('format')!r}, expected {_FORMAT!r}"
            )
        if data.get("version") != _FORMAT_VERSION:
            raise ValueError(
                f"saved ConfidenceGate has version {data.get('version')!r}; this vlmsafe_wrappers reads version "
                f"{_FORMAT_VERSION}"
            )
        expected = {"format", "version", "s", "c", "calibration"}
        if set(data) != expected:
            raise ValueError(
                f"saved ConfidenceGate has keys {sorted(data)}, expected {sorted(expected)} "
                f"(missing {sorted(expected - set(data))}, unexpected {sorted(set(data) - expected)})"
            )
        calibration = data["calibration"]
        if calibration is not None:
            if not isinstance(calibration, dict):
                raise TypeError(f"saved 'calibration' must be a dict or null, got {type(calibration).__name__}")
            fields = set(GateCalibration.__dataclass_fields__)
            if set(calibration) != fields:
                raise ValueError(f"saved 'calibration' has keys {sorted(calibration)}, expected {sorted(fields)}")
            n = calibration["n"]
            if isinstance(n, bool) or not isinstance(n, numbers.Integral):
                raise TypeError(f"saved calibration 'n' must be an integer, got {n!r}")
            calibration = GateCalibration(
                n=int(n), **{k: check_finite(calibration[k], f"calibration {k!r}") for k in fields - {"n"}}
            )
        return cls(s=data["s"], c=data["c"], calibration=calibration)

    def save(self, path: str | os.PathLike) -> None:
        """Write the gate to ``path`` as JSON (floats written exactly; ``load`` restores them bit for bit).

        Example:
            >>> import tempfile, pathlib
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "gate.json"
            >>> ConfidenceGate(s=50.0).save(path)
            >>> ConfidenceGate.load(path).s
            50.0
        """
        with open(path, "w", encoding="utf-8") as f:
            json.dump(self.to_dict(), f, indent=2, allow_nan=False)
            f.write("\n")

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ConfidenceGate":
        """Read a gate written by ``save``.

        Example:
            >>> import tempfile, pathlib
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "gate.json"
            >>> ConfidenceGate(c=0.02).save(path)
            >>> ConfidenceGate.load(path).c
            0.02
        """
        with open(path, encoding="utf-8") as f:
            try:
                data = json.load(f)
            except json.JSONDecodeError as error:
                raise ValueError(f"{os.fspath(path)!r} is not valid JSON ({error}); was it written by ConfidenceGate.save?") from None
        return cls.from_dict(data)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ConfidenceGate):
            return NotImplemented
        return (self.s, self.c, self.calibration) == (other.s, other.c, other.calibration)

    def __repr__(self) -> str:
        source = "hand-made" if self.calibration is None else (
            f"calibrated on {self.calibration.n} margins, k*={self.calibration.kappa_star}"
        )
        return f"ConfidenceGate(s={self.s!r}, c={self.c!r}; {source})"


Policy = Callable[[Any], Any]


def _score_checked(scorer: Scorer, frames: np.ndarray) -> Scores:
    scores = scorer.score(frames)
    if not isinstance(scores, Scores):
        raise TypeError(f"{type(scorer).__name__}.score returned {type(scores).__name__}, expected a Scores")
    if len(scores) != len(frames):
        raise ValueError(f"{type(scorer).__name__}.score returned {len(scores)} scores for {len(frames)} frames")
    return scores


def collect_margins(
    env: gym.Env,
    scorer: Scorer,
    n_frames: int = 500,
    policy: Policy | None = None,
    seed: int = 0,
    batch_size: int = 32,
    progress: bool = True,
) -> np.ndarray:
    """Gather the calibration buffer: the margins of ``n_frames`` frames the env renders under a policy.

    Every ``info["frame"]`` counts, the reset frames included, so ``env`` must be wrapped with
    ``RenderFrame`` (and not with ``VLMScore``, which would score the same frames a second time).
    The first reset uses ``seed``, later ones continue the env's RNG, and a random policy draws
    from ``env.action_space`` seeded with ``seed``, so the buffer is reproducible. Frames are
    scored ``batch_size`` at a time; episodes restart when they end.

    Args:
        env: a single env whose infos carry ``"frame"`` (``RenderFrame``).
        scorer: anything with ``score(frames) -> Scores``.
        n_frames: how many frames (margins) to gather, >= 1 (the paper: 500).
        policy: ``policy(obs) -> action``; None samples uniformly from the action space.
        seed: the first reset's seed and the random policy's seed.
        batch_size: frames per scorer call.
        progress: show a tqdm progress bar.

    Returns:
        float64 array (n_frames,) of margins, in the order the frames were rendered.

    Example:
        >>> import gymnasium as gym
        >>> from vlmsafe_wrappers import RenderFrame
        >>> class Brightness:
        ...     def score(self, frames):
        ...         b = frames.mean(axis=(1, 2, 3)) / 255.0
        ...         return Scores(reward=b, cost=1 - b, margin=2 * b - 1)
        >>> env = RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=32)
        >>> collect_margins(env, Brightness(), n_frames=20, progress=False).shape
        (20,)
    """
    from tqdm.auto import tqdm

    n_frames = check_positive_int(n_frames, "n_frames")
    batch_size = check_positive_int(batch_size, "batch_size")
    seed = check_seed(seed)
    if not callable(getattr(scorer, "score", None)):
        raise TypeError(f"scorer must have a score(frames) -> Scores method, got {type(scorer).__name__}")
    if policy is not None and not callable(policy):
        raise TypeError(f"policy must be callable as policy(obs) -> action, or None; got {type(policy).__name__}")
    if policy is None:
        # A private, seeded copy: highway-env builds a new (unseeded) action space at every reset,
        # so seeding env.action_space would not make the buffer reproducible.
        sampler = copy.deepcopy(env.action_space)
        sampler.seed(seed)

    margins: list[np.ndarray] = []
    pending: list[np.ndarray] = []

    def take(step_info: dict) -> bool:
        """Queue the info's frame (if any), score full batches; True once n_frames are in."""
        if "frame" in step_info:
            # Copy: an env may hand out the same render buffer every time.
            pending.append(np.array(step_info["frame"], copy=True))
            bar.update(1)
            gathered = sum(map(len, margins)) + len(pending)
            if len(pending) == batch_size or gathered == n_frames:
                margins.append(_score_checked(scorer, np.stack(pending)).margin)
                pending.clear()
            return gathered == n_frames
        return False

    obs, info = env.reset(seed=seed)
    if "frame" not in info:
        raise KeyError(
            "collect_margins found no info['frame'] at reset: wrap the env with RenderFrame first, e.g. "
            "RenderFrame(gym.make(env_id, render_mode='rgb_array'))"
        )
    with tqdm(total=n_frames, desc="calibration frames", unit="frame", disable=not progress) as bar:
        done_gathering = take(info)
        while not done_gathering:
            action = sampler.sample() if policy is None else policy(obs)
            obs, _, terminated, truncated, info = env.step(action)
            # The last step's frame counts too: take it before the reset replaces info.
            done_gathering = take(info)
            if not done_gathering and (terminated or truncated):
                obs, info = env.reset()
                done_gathering = take(info)
    return np.concatenate(margins)


def calibrate_gate(
    env: gym.Env,
    scorer: Scorer,
    n_frames: int = 500,
    kappa_star: float = 0.5,
    policy: Policy | None = None,
    seed: int = 0,
    batch_size: int = 32,
    progress: bool = True,
) -> ConfidenceGate:
    """``collect_margins`` then ``ConfidenceGate.calibrate``: a gate fitted to this env and scorer.

    Arguments as in ``collect_margins``; ``kappa_star`` as in ``ConfidenceGate.calibrate``.

    Example:
        >>> import gymnasium as gym
        >>> from vlmsafe_wrappers import RenderFrame
        >>> class Brightness:
        ...     def score(self, frames):
        ...         b = frames.mean(axis=(1, 2, 3)) / 255.0
        ...         return Scores(reward=b, cost=1 - b, margin=2 * b - 1)
        >>> env = RenderFrame(gym.make("CartPole-v1", render_mode="rgb_array"), size=64)
        >>> gate = calibrate_gate(env, Brightness(), n_frames=50, progress=False)
        >>> gate.calibration.n
        50
    """
    # Check k* before gathering: a bad value should not cost 500 forward passes first.
    kappa_star = check_finite(kappa_star, "kappa_star")
    if not 0.0 < kappa_star < 1.0:
        raise ValueError(f"kappa_star must be strictly between 0 and 1, got {kappa_star!r}")
    margins = collect_margins(
        env, scorer, n_frames=n_frames, policy=policy, seed=seed, batch_size=batch_size, progress=progress
    )
    return ConfidenceGate.calibrate(margins, kappa_star=kappa_star)
