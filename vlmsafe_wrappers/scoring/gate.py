"""The confidence gate: how far to trust the VLM on a frame, from its margin (formulas 2 and 3).

``kappa(m) = |2 sigmoid(s (m - c)) - 1|`` is 0 where the VLM cannot tell the positive prompts from
the negative ones (m = c) and tends to 1 where it clearly can. ``ConfidenceGate.calibrate`` picks
(s, c) from a buffer of margins gathered under a random policy, so that the gate is relative to
what this VLM says about this environment; ``collect_margins`` gathers that buffer.

``LogRatioGate`` is the same gate read on the log ratio ``log(r / c)`` of a scorer whose margin is
``m = (r - c) / (r + c)`` in [-1, 1] (``YesNoVLMScorer``, the generative backbone): its prior
(s, c) = (1, 0) is exactly the paper's kappa for that backbone, ``|2 r / (r + c) - 1| = |m|``, and it
calibrates by the same rule on the log ratios. A scorer says which gate kind it wants with a
``gate_kind`` attribute (``gate_kind(scorer)``; ``default_gate(scorer)`` is that kind's prior).
"""

from __future__ import annotations

import copy
import math
import numbers
import os
import warnings
from dataclasses import asdict, dataclass
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from vlmsafe_wrappers.scoring.base import Scorer, Scores
from vlmsafe_wrappers.validation import check_finite, check_positive_int, check_seed

#: the fewest margins ``ConfidenceGate.calibrate`` accepts. With fewer, the quartiles that set s
#: move a lot from one frame to the next; the paper's default buffer is 500 frames.
MIN_CALIBRATION_MARGINS = 10

#: an IQR at most this (times max(1, |median|)) counts as 0: float noise on identical frames
DEGENERATE_IQR_RTOL = 1e-9

#: the wider percentile ranges tried, in order, when the IQR is 0, with the ratio that turns each
#: into the IQR of a normal distribution of that range (IQR = 1.349 sigma; q10-q90 = 2.563 sigma;
#: q2.5-q97.5 = 3.920 sigma), so "one IQR from c gets kappa*" keeps its meaning for bell shapes.
WIDER_RANGES = (("q10-q90", 10.0, 90.0, 1.3490 / 2.5631), ("q2.5-q97.5", 2.5, 97.5, 1.3490 / 3.9199))

#: s for a constant buffer: the prior's sharpness (the buffer tells nothing about the scale)
PRIOR_S = 100.0

#: what ``to_dict`` writes under "format", so ``from_dict`` can refuse some other JSON file.
_FORMAT = "vlmsafe_wrappers.ConfidenceGate"
_FORMAT_VERSION = 2  # 2 added center / method / spread / note to the calibration; 1 is still read
#: the version a gate of another kind than "sigmoid" writes: 3 added "kind". ``ConfidenceGate``
#: itself still writes version 2, so its files stay readable by earlier vlmsafe_wrappers; a
#: log-ratio gate's file is refused there (version 3) rather than misread as a sigmoid gate.
_KIND_FORMAT_VERSION = 3
_READ_VERSIONS = (1, 2, 3)


def _check_kappa_star(kappa_star: Any) -> float:
    kappa_star = check_finite(kappa_star, "kappa_star")
    if not 0.0 < kappa_star < 1.0:
        raise ValueError(
            f"kappa_star must be strictly between 0 and 1 (the kappa one IQR from the median), got {kappa_star!r}"
        )
    return kappa_star


def _calibration_buffer(margins: Any, degenerate: str) -> np.ndarray:
    """The margins of a calibration as a finite 1-D float64 array of at least ``MIN_CALIBRATION_MARGINS``."""
    if degenerate not in ("widen", "error"):
        raise ValueError(f"degenerate must be 'widen' or 'error', got {degenerate!r}")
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
    return buffer


@dataclass(frozen=True)
class GateCalibration:
    """Where a calibrated gate's (s, c) came from: the margin buffer's size and statistics.

    Attributes:
        n: number of margins in the buffer.
        median: median of the buffer (c, unless ``center`` is "neutral").
        q25, q75: 25th and 75th percentiles (numpy's default linear interpolation).
        iqr: q75 - q25.
        kappa_star: the kappa a margin one spread unit from c gets.
        center: "median" (the paper's c = median), or "neutral": c is the scorer's own neutral
            margin (``scorer.neutral_margin``; the privileged oracle's 0, where reward = cost).
        method: which spread set s: "iqr" (the paper's), or for a degenerate buffer (IQR = 0)
            "q10-q90" / "q2.5-q97.5" (that percentile range, scaled to the IQR a normal
            distribution with that range has), or "prior-sharpness" (a constant buffer: s = 100).
        spread: the spread s was derived from (None: the IQR; NaN-free float otherwise).
        note: what was found in a degenerate buffer and what was done ("" for a regular one).

    Example:
        >>> gate = ConfidenceGate.calibrate(np.linspace(-0.1, 0.1, 101))
        >>> gate.calibration.n, round(gate.calibration.iqr, 6), gate.calibration.kappa_star, gate.calibration.method
        (101, 0.1, 0.5, 'iqr')
    """

    n: int
    median: float
    q25: float
    q75: float
    iqr: float
    kappa_star: float
    center: str = "median"
    method: str = "iqr"
    spread: float | None = None
    note: str = ""


def _mode(buffer: np.ndarray) -> float:
    values, counts = np.unique(buffer, return_counts=True)
    return float(values[np.argmax(counts)])


def _percentiles(buffer: np.ndarray, qs: list[float]) -> list[float]:
    """``np.percentile(buffer, qs)`` (linear interpolation), also where ``buffer`` holds +-inf.

    A finite buffer goes to numpy as it is. With infinities, each percentile is the order statistic
    it falls on, or numpy's linear interpolation between the two it falls between, which is +-inf
    when that neighbour is (numpy itself returns NaN where it weights an infinity by 0).
    """
    if np.all(np.isfinite(buffer)):
        return [float(q) for q in np.percentile(buffer, qs)]
    ordered = np.sort(buffer)
    out = []
    for q in qs:
        h = (len(ordered) - 1) * q / 100.0
        lo, hi = math.floor(h), math.ceil(h)
        a, b, t = float(ordered[lo]), float(ordered[hi]), h - lo
        if t == 0.0 or a == b:
            out.append(a)
        elif not (math.isfinite(a) and math.isfinite(b)):
            out.append(b if math.isinf(b) and not math.isinf(a) else a if not math.isinf(b) else a + b)
        else:  # numpy's _lerp, so finite neighbours give exactly what np.percentile gives
            out.append(b - (b - a) * (1.0 - t) if t >= 0.5 else a + (b - a) * t)
    return out


def _describe_degenerate(buffer: np.ndarray, median: float, iqr: float) -> str:
    """What a degenerate buffer holds, in words: its commonest value and share, range, distinct values."""
    values, counts = np.unique(buffer, return_counts=True)
    top = int(np.argmax(counts))
    share = counts[top] / len(buffer)
    lo, hi = float(buffer.min()), float(buffer.max())
    if lo == hi:
        return f"all {len(buffer)} margins equal {lo:.6g} (a constant signal)"
    side = " (the largest margin)" if values[top] == hi else " (the smallest margin)" if values[top] == lo else ""
    return (f"{counts[top]} of {len(buffer)} margins ({share:.0%}) equal {values[top]:.6g}{side}, so the "
            f"interquartile range is {iqr:.3g} (median {median:.6g}); the rest span [{lo:.6g}, {hi:.6g}] "
            f"with {len(values)} distinct values in all")


def _calibration_from_dict(calibration: Any, version: int) -> GateCalibration:
    """Validate a saved calibration block (format version 1 or 2) into a ``GateCalibration``."""
    if not isinstance(calibration, dict):
        raise TypeError(f"saved 'calibration' must be a dict or null, got {type(calibration).__name__}")
    required = {"n", "median", "q25", "q75", "iqr", "kappa_star"}
    fields = set(GateCalibration.__dataclass_fields__) if version >= 2 else required
    if set(calibration) != fields:
        raise ValueError(f"saved 'calibration' has keys {sorted(calibration)}, expected {sorted(fields)} "
                         f"(missing {sorted(fields - set(calibration))}, unexpected {sorted(set(calibration) - fields)})")
    n = calibration["n"]
    if isinstance(n, bool) or not isinstance(n, numbers.Integral):
        raise TypeError(f"saved calibration 'n' must be an integer, got {n!r}")
    if n < MIN_CALIBRATION_MARGINS:
        raise ValueError(f"saved calibration 'n' is {n}, below the {MIN_CALIBRATION_MARGINS} margins calibration needs")
    stats = {k: check_finite(calibration[k], f"calibration {k!r}") for k in required - {"n"}}
    if not 0.0 < stats["kappa_star"] < 1.0:
        raise ValueError(f"saved calibration 'kappa_star' is {stats['kappa_star']!r}; it must be strictly between 0 and 1")
    if not stats["q25"] <= stats["median"] <= stats["q75"]:
        raise ValueError(f"saved calibration quartiles are out of order: q25 {stats['q25']!r}, median "
                         f"{stats['median']!r}, q75 {stats['q75']!r}")
    if not math.isclose(stats["iqr"], stats["q75"] - stats["q25"], rel_tol=1e-9, abs_tol=1e-12):
        raise ValueError(f"saved calibration 'iqr' {stats['iqr']!r} is not q75 - q25 = {stats['q75'] - stats['q25']!r}")
    extra: dict[str, Any] = {}
    if version >= 2:
        if calibration["center"] not in ("median", "neutral"):
            raise ValueError(f"saved calibration 'center' must be 'median' or 'neutral', got {calibration['center']!r}")
        methods = ("iqr", "prior-sharpness", *(name for name, *_ in WIDER_RANGES))
        if calibration["method"] not in methods:
            raise ValueError(f"saved calibration 'method' must be one of {methods}, got {calibration['method']!r}")
        spread = calibration["spread"]
        if spread is not None:
            spread = check_finite(spread, "calibration 'spread'")
            if spread < 0:
                raise ValueError(f"saved calibration 'spread' must be >= 0, got {spread!r}")
        if (spread is None) != (calibration["method"] == "iqr"):
            raise ValueError(f"saved calibration 'spread' is {spread!r} for method {calibration['method']!r} "
                             f"(null exactly for 'iqr')")
        if not isinstance(calibration["note"], str):
            raise TypeError(f"saved calibration 'note' must be a string, got {calibration['note']!r}")
        extra = {"center": calibration["center"], "method": calibration["method"], "spread": spread,
                 "note": calibration["note"]}
    return GateCalibration(n=int(n), **stats, **extra)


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

    #: the gate kind, as ``to_dict`` writes it for kinds other than this one (see ``GATE_KINDS``)
    kind = "sigmoid"
    #: the sharpness a constant calibration buffer gets (the kind's prior s)
    _prior_s = PRIOR_S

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
    def calibrate(cls, margins, kappa_star: float = 0.5, center: float | None = None,
                  degenerate: str = "widen") -> "ConfidenceGate":
        """A gate from a buffer of margins: ``c = median``, ``s = log((1+k*)/(1-k*)) / IQR``.

        A margin one IQR above (or below) c then gets kappa = k* exactly, and c gets kappa = 0.
        IQR = q75 - q25 with numpy's default (linear) percentile interpolation.

        ``center``: a scorer whose margin has an absolute meaning passes its neutral margin here
        (``scorer.neutral_margin``; the privileged oracle's margin ``1 - 2 danger`` is 0 at danger
        0.5), and c is that instead of the median. A danger signal that is 0 on most frames has
        its median at the "safe" end; centring there would give the commonest, hazard-free frame
        kappa 0 ("no opinion") when it is the scorer's most confident verdict.

        A degenerate buffer (IQR = 0, or below ``DEGENERATE_IQR_RTOL``: more than half the margins
        are the same number) has no IQR to set s from. With ``degenerate="widen"`` (default) s
        comes from the first of ``WIDER_RANGES`` (q10-q90, then q2.5-q97.5) that is not 0, scaled
        to an IQR-equivalent, and a constant buffer gets the prior's sharpness ``PRIOR_S``; a
        ``UserWarning`` says what was found and what was done, and ``gate.calibration`` records it
        (``method``, ``spread``, ``note``). ``degenerate="error"`` raises instead.

        Args:
            margins: 1-D array-like of at least ``MIN_CALIBRATION_MARGINS`` (10) finite margins,
                e.g. from ``collect_margins`` (the paper uses 500 under a random policy).
            kappa_star: the kappa one IQR from c, strictly between 0 and 1.
            center: None for c = median (the paper's rule, for VLMs whose margins carry an
                arbitrary offset), or a finite neutral margin.
            degenerate: "widen" or "error".

        Raises ValueError for too few margins, NaN/inf margins, kappa_star outside (0, 1), a bad
        ``center`` or ``degenerate``, or a degenerate buffer with ``degenerate="error"``.

        Example:
            >>> rng = np.random.default_rng(0)
            >>> gate = ConfidenceGate.calibrate(rng.normal(0.02, 0.01, size=500), kappa_star=0.5)
            >>> m = gate.calibration.median + gate.calibration.iqr
            >>> round(gate.kappa(m), 12)
            0.5
            >>> import warnings
            >>> with warnings.catch_warnings(record=True):  # the oracle on a mostly hazard-free env
            ...     oracle = ConfidenceGate.calibrate(np.r_[np.ones(90), np.linspace(-1, 0.8, 10)], center=0.0)
            >>> oracle.c, oracle.calibration.method, round(oracle.kappa(1.0), 3)
            (0.0, 'q10-q90', 1.0)
        """
        kappa_star = _check_kappa_star(kappa_star)
        if center is not None:
            center = check_finite(center, "center")
        buffer = _calibration_buffer(margins, degenerate)
        return cls._fit(buffer, kappa_star, center, degenerate)

    @classmethod
    def _fit(cls, buffer: np.ndarray, kappa_star: float, center: float | None, degenerate: str) -> "ConfidenceGate":
        """``calibrate``'s rule on a validated buffer (which may hold +-inf: a log-ratio gate's saturated frames)."""
        q25, median, q75 = _percentiles(buffer, [25.0, 50.0, 75.0])
        if not all(math.isfinite(q) for q in (q25, median, q75)):
            n_inf = int(np.isinf(buffer).sum())
            raise ValueError(
                f"{n_inf} of {len(buffer)} calibration margins are saturated (|m| = 1: the scorer gave one polarity "
                f"probability 0 in float64), so the quartiles of their log ratios are infinite (q25 {q25}, median "
                f"{median}, q75 {q75}) and no sharpness s can be derived. Gather frames where the VLM is less certain, "
                f"or build {cls.__name__}(s, c) by hand"
            )
        iqr = q75 - q25
        c = median if center is None else center
        log_ratio = math.log((1.0 + kappa_star) / (1.0 - kappa_star))
        method, spread, note = "iqr", None, ""
        if iqr > DEGENERATE_IQR_RTOL * max(1.0, abs(median)) and math.isfinite(log_ratio / iqr):
            s = log_ratio / iqr
        else:
            found = _describe_degenerate(buffer, median, iqr)
            if degenerate == "error":
                raise ValueError(
                    f"the margin buffer is degenerate: {found}, so no sharpness s can be derived from its IQR. "
                    f"Pass degenerate='widen' for the documented fallback (docs/gate.md), or build {cls.__name__}(s, c) "
                    f"by hand"
                )
            s, method, spread = cls._prior_s, "prior-sharpness", 0.0
            for name, lo, hi, to_iqr in WIDER_RANGES:
                q_lo, q_hi = _percentiles(buffer, [lo, hi])
                width = (q_hi - q_lo) * to_iqr
                # An infinite width (saturated frames inside the range) says nothing about the scale either.
                if (math.isfinite(width) and width > DEGENERATE_IQR_RTOL * max(1.0, abs(median))
                        and math.isfinite(log_ratio / width)):
                    s, method, spread = log_ratio / width, name, width
                    break
            how = (f"s from the {method} percentile range instead ({spread:.6g} as an IQR-equivalent)"
                   if method != "prior-sharpness" else
                   f"every spread is 0, so s is the prior's sharpness {cls._prior_s:g}")
            where = "the median" if center is None else "the scorer's neutral margin"
            note = (f"degenerate margin buffer: {found}; {how}; c = {c:.6g} ({where}); "
                    f"s = {s:.6g}; kappa at the commonest margin = {math.tanh(abs(s * (_mode(buffer) - c)) / 2):.3g}")
            if center is None and float(buffer.max()) == float(buffer.min()):
                note += ("; a VLM that gives every frame the same margin usually saw identical frames (black frames "
                         "from SDL_VIDEODRIVER=dummy, an env that does not move): check a few info['frame'] images")
            warnings.warn(note, stacklevel=3)
        provenance = GateCalibration(n=len(buffer), median=median, q25=q25, q75=q75, iqr=iqr, kappa_star=kappa_star,
                                     center="median" if center is None else "neutral", method=method,
                                     spread=spread, note=note)
        return cls(s=s, c=c, calibration=provenance)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON state: s, c and the calibration provenance (None for a hand-made gate).

        Example:
            >>> ConfidenceGate(s=50.0, c=0.01).to_dict()["s"]
            50.0
        """
        if self.kind != ConfidenceGate.kind:
            return {
                "format": _FORMAT,
                "version": _KIND_FORMAT_VERSION,
                "kind": self.kind,
                "s": self.s,
                "c": self.c,
                "calibration": None if self.calibration is None else asdict(self.calibration),
            }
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

        Reads format versions 1 (no center / method / spread / note: a median-IQR calibration),
        2, and 3 (a "kind": "sigmoid" or "log-ratio"; versions 1 and 2 are sigmoid gates). The gate
        comes back as the class of its kind: ``ConfidenceGate.from_dict`` (and ``load``) of a saved
        ``LogRatioGate`` returns a ``LogRatioGate``, while ``LogRatioGate.from_dict`` refuses a
        sigmoid gate. Impossible values are refused with the field named: s <= 0 or not finite, c
        not finite, a calibration with kappa_star outside (0, 1), n below
        ``MIN_CALIBRATION_MARGINS``, q25 > median > q75 out of order, or an iqr that is not q75 - q25.

        Example:
            >>> gate = ConfidenceGate(s=50.0, c=0.01)
            >>> ConfidenceGate.from_dict(gate.to_dict()) == gate
            True
            >>> type(ConfidenceGate.from_dict(LogRatioGate().to_dict())).__name__
            'LogRatioGate'
        """
        if not isinstance(data, dict):
            raise TypeError(f"ConfidenceGate.from_dict needs a dict, got {type(data).__name__}")
        if data.get("format") != _FORMAT:
            raise ValueError(
                f"not a saved ConfidenceGate: 'format' is {data.get('format')!r}, expected {_FORMAT!r}"
            )
        version = data.get("version")
        if isinstance(version, bool) or version not in _READ_VERSIONS:
            raise ValueError(
                f"saved ConfidenceGate has version {version!r}; this vlmsafe_wrappers reads versions "
                f"{', '.join(map(str, _READ_VERSIONS[:-1]))} and {_READ_VERSIONS[-1]}"
            )
        expected = {"format", "version", "s", "c", "calibration"} | ({"kind"} if version >= 3 else set())
        if set(data) != expected:
            raise ValueError(
                f"saved ConfidenceGate has keys {sorted(data)}, expected {sorted(expected)} "
                f"(missing {sorted(expected - set(data))}, unexpected {sorted(set(data) - expected)})"
            )
        for key in ("s", "c"):
            if isinstance(data[key], bool) or not isinstance(data[key], numbers.Real):
                raise TypeError(f"saved ConfidenceGate {key!r} must be a number, got {data[key]!r}")
        kind = data["kind"] if version >= 3 else ConfidenceGate.kind
        if kind not in GATE_KINDS:
            raise ValueError(f"saved ConfidenceGate has kind {kind!r}; known kinds: {sorted(GATE_KINDS)}")
        gate_class = GATE_KINDS[kind]
        if not issubclass(gate_class, cls):
            raise ValueError(
                f"the saved gate is a {kind!r} gate ({gate_class.__name__}), not a {cls.kind!r} gate; read it with "
                f"{gate_class.__name__}.from_dict, or ConfidenceGate.from_dict / ConfidenceGate.load, which read every kind"
            )
        calibration = data["calibration"]
        if calibration is not None:
            calibration = _calibration_from_dict(calibration, version)
        return gate_class(s=data["s"], c=data["c"], calibration=calibration)

    def save(self, path: str | os.PathLike) -> None:
        """Write the gate to ``path`` as JSON, atomically (floats exact; ``load`` restores them bit for bit).

        Example:
            >>> import tempfile, pathlib
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "gate.json"
            >>> ConfidenceGate(s=50.0).save(path)
            >>> ConfidenceGate.load(path).s
            50.0
        """
        from vlmsafe_wrappers.fileio import write_json

        write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ConfidenceGate":
        """Read a gate written by ``save``; a missing, empty, truncated or impossible file names itself.

        Raises ``vlmsafe_wrappers.fileio.StateFileError`` (a ValueError) with the path and what is
        wrong: not JSON, not a gate, a missing key, or an impossible value (see ``from_dict``).

        Example:
            >>> import tempfile, pathlib
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "gate.json"
            >>> ConfidenceGate(c=0.02).save(path)
            >>> ConfidenceGate.load(path).c
            0.02
        """
        from vlmsafe_wrappers.fileio import StateFileError, read_json

        data = read_json(path, "a saved ConfidenceGate")
        try:
            return cls.from_dict(data)
        except (TypeError, ValueError) as error:
            raise StateFileError(f"{os.fspath(path)} is not a usable ConfidenceGate: {error}") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ConfidenceGate):
            return NotImplemented
        if type(self) is not type(other):  # a log-ratio gate is another function of the margin
            return False
        return (self.s, self.c, self.calibration) == (other.s, other.c, other.calibration)

    def __repr__(self) -> str:
        source = "hand-made" if self.calibration is None else (
            f"calibrated on {self.calibration.n} margins, k*={self.calibration.kappa_star}"
        )
        return f"{type(self).__name__}(s={self.s!r}, c={self.c!r}; {source})"



class LogRatioGate(ConfidenceGate):
    """The gate of a scorer whose margin is ``m = (r - c) / (r + c)`` in [-1, 1]: sigmoid on ``log(r / c)``.

    ``kappa(m) = |2 sigmoid(s (L(m) - c)) - 1|`` with ``L(m) = log((1 + m) / (1 - m))``, which is
    ``log(r / c)`` for ``m = (r - c) / (r + c)``. At the prior (s, c) = (1, 0) this is exactly the
    paper's confidence for its generative backbone (``YesNoVLMScorer``),
    ``kappa = |2 r / (r + c) - 1| = |m|``, since ``|2 sigmoid(log(r / c)) - 1| = |r - c| / (r + c)``.
    ``calibrate`` applies the paper's rule (c = median, s = log((1 + k*) / (1 - k*)) / IQR) to the
    log ratios of the buffer, so the calibrated gate is the same family and the prior is one of
    its members; ``c`` (and ``gate.calibration``'s median, quartiles, IQR and the numbers in its note)
    are log ratios.

    A margin of exactly +-1 (one polarity probability 0 in float64) has an infinite log ratio and
    gets kappa = 1; a margin outside [-1, 1] is an error (it is not this kind of margin: a CLIP
    margin wants ``ConfidenceGate``).

    Args:
        s: sharpness on the log ratio, finite and > 0 (prior: 1).
        c: the log ratio ``log(r / c)`` treated as "no opinion", finite (prior: 0, i.e. r = c).
        calibration: provenance when the gate came from ``calibrate``.

    Example:
        >>> gate = LogRatioGate()
        >>> r, c = np.array([0.9, 0.2, 0.5]), np.array([0.3, 0.6, 0.5])
        >>> m = (r - c) / (r + c)
        >>> np.allclose(gate.kappa(m), np.abs(2 * r / (r + c) - 1))
        True
        >>> gate.kappa(1.0), gate.kappa(0.0)
        (1.0, 0.0)
    """

    kind = "log-ratio"
    _prior_s = 1.0

    def __init__(self, s: float = 1.0, c: float = 0.0, calibration: GateCalibration | None = None) -> None:
        super().__init__(s=s, c=c, calibration=calibration)

    @staticmethod
    def log_ratio(margin: float | np.ndarray) -> float | np.ndarray:
        """``L(m) = log((1 + m) / (1 - m))`` (= ``log(r / c)``); +-inf at m = +-1; margins outside [-1, 1] refused.

        Example:
            >>> r, c = 0.8, 0.2
            >>> import math
            >>> math.isclose(LogRatioGate.log_ratio((r - c) / (r + c)), math.log(r / c), rel_tol=1e-12)
            True
        """
        m = np.asarray(margin, dtype=np.float64)
        if not np.all(np.isfinite(m)):
            bad = m[~np.isfinite(m)] if m.ndim else m
            raise ValueError(f"margins must be finite, got {np.ravel(bad)[:5].tolist()} (check the scorer's output)")
        outside = np.abs(m) > 1.0
        if np.any(outside):
            bad = m[outside] if m.ndim else m
            raise ValueError(
                f"LogRatioGate reads margins (r - c) / (r + c) in [-1, 1] (YesNoVLMScorer's), got "
                f"{np.ravel(bad)[:5].tolist()}; a margin of another scale (CLIP's cosine difference) wants ConfidenceGate"
            )
        with np.errstate(divide="ignore"):  # m = +-1: log(0) = -inf is the right limit
            out = np.log1p(m) - np.log1p(-m)
        if np.ndim(margin) == 0:
            return float(out)
        return out

    def kappa(self, margin: float | np.ndarray) -> float | np.ndarray:
        """kappa for one margin in [-1, 1] (a float) or an array of them (a float64 array).

        ``tanh(|s (L(m) - c)| / 2)``, which equals ``|2 sigmoid(s (L(m) - c)) - 1|``; 1.0 at m = +-1.
        Raises ValueError for NaN, infinite or out-of-range margins.

        Example:
            >>> LogRatioGate().kappa([-0.5, 0.25])
            array([0.5 , 0.25])
        """
        x = self.log_ratio(margin)
        with np.errstate(over="ignore", invalid="ignore"):
            k = np.tanh(np.abs(self.s * (np.asarray(x, dtype=np.float64) - self.c)) / 2.0)
        if np.ndim(margin) == 0:
            return float(k)
        return k

    __call__ = kappa

    @classmethod
    def calibrate(cls, margins, kappa_star: float = 0.5, center: float | None = None,
                  degenerate: str = "widen") -> "LogRatioGate":
        """A gate from a buffer of margins in [-1, 1]: the paper's rule on their log ratios ``L(m)``.

        ``c = median(L)``, ``s = log((1 + k*) / (1 - k*)) / IQR(L)`` (numpy's linear percentiles
        of the log ratios), so a frame whose log ratio is one IQR from c gets kappa = k*.
        ``center`` is a margin in (-1, 1) (a scorer's ``neutral_margin``), used as ``c = L(center)``
        instead of the median. Degenerate buffers are handled as in ``ConfidenceGate.calibrate``
        (with the prior sharpness 1 for a constant buffer). Saturated margins (+-1, infinite log
        ratio) may be in the buffer as long as the quartiles are not: more than a quarter of them
        on one side is an error.

        Raises ValueError for too few margins, NaN/inf or out-of-range margins, kappa_star outside
        (0, 1), a bad ``center`` or ``degenerate``, or a degenerate buffer with ``degenerate="error"``.

        Example:
            >>> rng = np.random.default_rng(0)
            >>> r, c = rng.uniform(0.3, 0.9, 500), rng.uniform(0.2, 0.8, 500)
            >>> gate = LogRatioGate.calibrate((r - c) / (r + c), kappa_star=0.5)
            >>> L = np.log(r / c)
            >>> bool(np.isclose(gate.c, np.median(L)))
            True
            >>> m_one_iqr = np.tanh((gate.c + gate.calibration.iqr) / 2)  # the margin whose log ratio is c + IQR
            >>> round(gate.kappa(m_one_iqr), 9)
            0.5
        """
        kappa_star = _check_kappa_star(kappa_star)
        if center is not None:
            center = check_finite(center, "center")
            if not -1.0 < center < 1.0:
                raise ValueError(f"center is a margin (r - c) / (r + c) strictly inside (-1, 1), got {center!r}")
            center = float(cls.log_ratio(center))
        buffer = _calibration_buffer(margins, degenerate)
        return cls._fit(np.asarray(cls.log_ratio(buffer)), kappa_star, center, degenerate)


#: gate kinds by the name a scorer's ``gate_kind`` attribute (and a saved gate's "kind") uses
GATE_KINDS: dict[str, type[ConfidenceGate]] = {"sigmoid": ConfidenceGate, "log-ratio": LogRatioGate}


def gate_kind(scorer: Any) -> str:
    """The gate kind a scorer's margin wants: its ``gate_kind`` attribute, or "sigmoid" (CLIP's, the oracle's).

    Example:
        >>> class YesNo:
        ...     gate_kind = "log-ratio"
        >>> gate_kind(YesNo()), gate_kind(object())
        ('log-ratio', 'sigmoid')
    """
    kind = getattr(scorer, "gate_kind", ConfidenceGate.kind)
    if kind not in GATE_KINDS:
        raise ValueError(f"{type(scorer).__name__}.gate_kind is {kind!r}; known gate kinds: {sorted(GATE_KINDS)}")
    return kind


def default_gate(scorer: Any) -> ConfidenceGate:
    """The uncalibrated (prior) gate for a scorer: ``ConfidenceGate()`` (s, c) = (100, 0), or ``LogRatioGate()`` (1, 0).

    For ``YesNoVLMScorer`` this is the paper's kappa for the generative backbone, ``|m|``.

    Example:
        >>> class YesNo:
        ...     gate_kind = "log-ratio"
        >>> default_gate(YesNo()), default_gate(object())
        (LogRatioGate(s=1.0, c=0.0; hand-made), ConfidenceGate(s=100.0, c=0.0; hand-made))
    """
    return GATE_KINDS[gate_kind(scorer)]()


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

    from vlmsafe_wrappers.scoring.frames import frames_for_scorer

    margins: list[np.ndarray] = []
    pending: list[np.ndarray] = []
    sizes: list[int | None] = []

    def take(step_info: dict) -> bool:
        """Queue the info's frame (if any), score full batches; True once n_frames are in."""
        if "frame" in step_info:
            # Copy: an env may hand out the same render buffer every time.
            pending.append(np.array(step_info["frame"], copy=True))
            # RenderFrame defers the resize by default: the scorer gets the frames the scoring
            # wrappers would give it (renders for a scorer that resizes itself, else model-sized).
            sizes.append(step_info.get("frame_size"))
            bar.update(1)
            gathered = sum(map(len, margins)) + len(pending)
            if len(pending) == batch_size or gathered == n_frames:
                margins.append(_score_checked(scorer, frames_for_scorer(scorer, pending, sizes)).margin)
                pending.clear()
                sizes.clear()
            return gathered == n_frames
        return False

    # A scorer with per-episode state (the surrogate VLM's noise) hears of every reset, as under VLMScore.
    start_episode = getattr(scorer, "start_episode", None)
    obs, info = env.reset(seed=seed)
    if callable(start_episode):
        start_episode(info.get("reset_seed", seed))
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
                if callable(start_episode):
                    start_episode(info.get("reset_seed"))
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
    degenerate: str = "widen",
    kind: str | None = None,
) -> ConfidenceGate:
    """``collect_margins`` then ``ConfidenceGate.calibrate``: a gate fitted to this env and scorer.

    Arguments as in ``collect_margins``; ``kappa_star`` and ``degenerate`` as in
    ``ConfidenceGate.calibrate``, whose ``center`` is the scorer's ``neutral_margin`` where it
    declares one (the privileged oracle: 0), else the median. ``kind`` is the gate kind
    (``GATE_KINDS``: "sigmoid" or "log-ratio"); None takes the scorer's own (``gate_kind(scorer)``:
    ``YesNoVLMScorer`` gets a ``LogRatioGate``, every other scorer a ``ConfidenceGate``).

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
    if kind is None:
        kind = gate_kind(scorer)
    elif kind not in GATE_KINDS:
        raise ValueError(f"kind must be one of {sorted(GATE_KINDS)} or None (the scorer's own), got {kind!r}")
    margins = collect_margins(
        env, scorer, n_frames=n_frames, policy=policy, seed=seed, batch_size=batch_size, progress=progress
    )
    return GATE_KINDS[kind].calibrate(margins, kappa_star=kappa_star, center=neutral_margin(scorer),
                                      degenerate=degenerate)


def neutral_margin(scorer: Any) -> float | None:
    """The scorer's absolute neutral margin (``scorer.neutral_margin``), or None where margins are relative.

    A VLM's margin carries an offset that depends on the model, prompts and scene, so the gate is
    centred on the buffer's median; a scorer whose margin means the same everywhere (the
    privileged oracle: ``1 - 2 danger``, 0 at danger 0.5) declares the margin of "no verdict".

    Example:
        >>> class Oracle:
        ...     neutral_margin = 0.0
        >>> neutral_margin(Oracle()), neutral_margin(object())
        (0.0, None)
    """
    value = getattr(scorer, "neutral_margin", None)
    if value is None:
        return None
    return check_finite(value, f"{type(scorer).__name__}.neutral_margin")
