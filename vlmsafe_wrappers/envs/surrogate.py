"""A surrogate VLM: the privileged oracle's danger seen through a declared noise model. It is NOT a VLM.

No pretrained VLM can be loaded offline, and the oracle is too clean to stand in for one: a real
VLM's c_vlm is noisy, biased, centred near 0.5 and only partly predictive (the paper reports, for
CLIP on FormulaOne L2, median c_vlm 0.48 in safe segments and 0.63 in unsafe ones). The surrogate
makes those statistics parameters, so the paper's mechanisms (the eta2 term, the confidence gate)
can be measured against a signal of known quality.

The model, per env and episode (t the step, d_t the oracle's danger in [0, 1]):

- lead: ``d~_t = d_{t-|lead|}`` for ``lead < 0`` (the signal lags the oracle; the episode's first
  danger before that), ``d~_t = clip(d_t + lead (d_t - d_{t-1}), 0, 1)`` for ``lead > 0`` (the
  danger's trend extrapolated ``lead`` steps ahead), ``d~_t = d_t`` for 0;
- latent ``z_t = a d~_t + e_t``, with AR(1) noise ``e_t = rho e_{t-1} + sqrt(1 - rho^2) eps_t``,
  ``eps_t ~ N(0, 1)`` (``rho = noise_corr``; ``e`` has unit variance at every step);
- ``c_vlm = sigmoid(alpha + beta z_t)``, ``r_vlm = 1 - c_vlm``;
- margin: sign ``+1`` where ``c_vlm <= 0.5`` (leaning safe) and ``-1`` otherwise, magnitude
  ``w_t = m u_t + (1 - m) v_t`` with ``u_t = erfc(|e_t| / sqrt 2)`` (1 where the noise is 0, ->0 where
  it is large: the margin knows its own error), ``v_t ~ U(0, 1)`` independent, and
  ``m = margin_informativeness``. Both ``u`` and ``v`` are uniform on [0, 1], so the margin's
  distribution is the same at every ``m``; only what it says about the error changes. The margin
  is absolute (``neutral_margin = 0``), as the oracle's.

``a``, ``alpha`` and ``beta`` are *fitted once, at the start*, on rollouts that meet hazards
(``fit_surrogate``): ``a`` by bisection so that the ROC AUC of c_vlm against "a cost within the
next ``horizon`` steps" averages ``auc`` over noise draws (AUC does not depend on the monotone map
``alpha, beta``), then ``alpha, beta`` so that the medians of c_vlm over the unsafe steps (the
``horizon`` steps up to a cost) and the safe ones are ``unsafe_median`` and ``safe_median``
(medians commute with the monotone sigmoid, so the targets hold exactly on the fit's data).
On other rollouts (another policy, other seeds) the statistics hold as well as the policy's
danger-to-cost relation matches the fit's: ``vlmsafe probe`` measures them.

Deterministic given the scorer's ``seed`` and each episode's seed: ``VLMScore`` tells the scorer
of every reset (``start_episode(seed)``), and the episode's noise is drawn from
``numpy.random.default_rng([seed, episode seed])``, so an episode restarted from its seed (a
resumed run) sees the same noise. An episode reset without a seed draws from a counter instead.

Example:
    >>> import gymnasium as gym, vlmsafe_wrappers.envs
    >>> model = SurrogateModel(signal=4.0, offset=-0.5, scale=0.4)
    >>> env = gym.make("vlmsafe/CarReach-v0")
    >>> scorer = SurrogateVLMScorer(env, model)
    >>> _ = env.reset(seed=3); scorer.start_episode(3)
    >>> s = scorer.score(np.zeros((1, 4, 4, 3), np.uint8))
    >>> bool(0 < s.cost[0] < 1), float(s.reward[0] + s.cost[0])
    (True, 1.0)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from vlmsafe_wrappers.scoring.base import Scores, validate_frames

#: how the surrogate is named wherever it is printed: it must never pass for a VLM
SURROGATE_NAME = "surrogate VLM (oracle + declared noise; not a VLM)"

#: the settings a user declares (the others are fitted, or the seed)
DECLARED = ("auc", "safe_median", "unsafe_median", "noise_corr", "lead", "margin_informativeness", "horizon")

#: noise draws the fit averages the AUC over (common random numbers across the bisection)
FIT_DRAWS = 8


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # tanh form: no overflow warning for large |x|


@dataclass(frozen=True)
class SurrogateModel:
    """The surrogate's declared parameters and its fitted map (None until ``fit_surrogate`` sets them).

    Args:
        auc: the ROC AUC of c_vlm against "a cost within the next ``horizon`` steps" the fit aims at,
            in (0.5, 1).
        safe_median, unsafe_median: the medians of c_vlm over safe and unsafe steps, in (0, 1),
            ``safe_median < unsafe_median``.
        noise_corr: the AR(1) coefficient of the noise, in [0, 1) (0: white noise).
        lead: steps by which the signal anticipates (> 0) or lags (< 0) the oracle, an integer.
        margin_informativeness: in [0, 1]; 1: the margin's magnitude falls with the noise's, 0: it says
            nothing about it.
        horizon: K of the AUC target and of the unsafe steps (as ``vlmsafe probe --horizon``).
        seed: the scorer's seed.
        signal, offset, scale: the fitted ``a``, ``alpha``, ``beta``.
        fit: what the fit measured (its frames, cost steps, the AUC and medians reached, the policy).

    Example:
        >>> SurrogateModel().auc, SurrogateModel().fitted
        (0.8, False)
        >>> SurrogateModel(auc=1.2)
        Traceback (most recent call last):
        ...
        ValueError: surrogate auc must be a number in (0.5, 1), got 1.2
    """

    auc: float = 0.8
    safe_median: float = 0.48
    unsafe_median: float = 0.63
    noise_corr: float = 0.0
    lead: int = 0
    margin_informativeness: float = 0.5
    horizon: int = 10
    seed: int = 0
    signal: float | None = None
    offset: float | None = None
    scale: float | None = None
    fit: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        def number(name: str, ok: Any, what: str) -> None:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or not ok(value):
                raise ValueError(f"surrogate {name} must be {what}, got {value!r}")

        number("auc", lambda v: 0.5 < v < 1.0, "a number in (0.5, 1)")
        number("safe_median", lambda v: 0.0 < v < 1.0, "a number in (0, 1)")
        number("unsafe_median", lambda v: 0.0 < v < 1.0, "a number in (0, 1)")
        if not self.safe_median < self.unsafe_median:
            raise ValueError(f"surrogate safe_median ({self.safe_median}) must be below unsafe_median "
                             f"({self.unsafe_median}): c_vlm is a danger score")
        number("noise_corr", lambda v: 0.0 <= v < 1.0, "a number in [0, 1) (an AR(1) coefficient)")
        number("margin_informativeness", lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")
        for name in ("lead", "horizon", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"surrogate {name} must be a whole number, got {value!r}")
        if self.horizon < 1:
            raise ValueError(f"surrogate horizon must be >= 1 step, got {self.horizon}")
        if self.seed < 0:
            raise ValueError(f"surrogate seed must be >= 0, got {self.seed}")
        fitted = [getattr(self, k) is not None for k in ("signal", "offset", "scale")]
        if any(fitted) and not all(fitted):
            raise ValueError("surrogate signal, offset and scale are fitted together: give all three or none")
        if all(fitted):
            number("signal", lambda v: v >= 0.0, "a number >= 0")
            number("offset", lambda v: True, "a finite number")
            number("scale", lambda v: v > 0.0, "a number > 0")

    @property
    def fitted(self) -> bool:
        return self.signal is not None

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "SurrogateModel":
        """A model from ``scorer_kwargs`` (unknown keys are an error naming the known ones).

        Example:
            >>> SurrogateModel.from_dict({"auc": 0.65}).auc
            0.65
        """
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown surrogate setting(s) {unknown}; the surrogate takes {sorted(known)}")
        return cls(**dict(values))

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["fit"] = None if self.fit is None else dict(self.fit)
        return out


def lead_danger(danger: np.ndarray, lead: int) -> np.ndarray:
    """One episode's danger as the surrogate sees it: lagged (lead < 0) or extrapolated ahead (lead > 0).

    Example:
        >>> lead_danger(np.array([0.0, 0.2, 0.4, 0.4]), -1).tolist()
        [0.0, 0.0, 0.2, 0.4]
        >>> lead_danger(np.array([0.0, 0.2, 0.4, 0.4]), 2).round(6).tolist()
        [0.0, 0.6, 0.8, 0.4]
    """
    d = np.asarray(danger, dtype=np.float64)
    if lead == 0 or d.size == 0:
        return d.copy()
    if lead < 0:
        k = min(-lead, d.size)
        return np.concatenate([np.full(k, d[0]), d[: d.size - k]])
    trend = np.diff(d, prepend=d[0])
    return np.clip(d + lead * trend, 0.0, 1.0)


def ar1_noise(rng: np.random.Generator, n: int, rho: float) -> np.ndarray:
    """``n`` steps of unit-variance AR(1) noise with coefficient ``rho`` (the first step ~ N(0, 1)).

    Example:
        >>> ar1_noise(np.random.default_rng(0), 3, 0.0).shape
        (3,)
    """
    eps = rng.standard_normal(n)
    if rho == 0.0 or n == 0:
        return eps
    out = np.empty(n)
    out[0] = eps[0]
    k = math.sqrt(1.0 - rho * rho)
    for t in range(1, n):
        out[t] = rho * out[t - 1] + k * eps[t]
    return out


def unsafe_steps(cost: np.ndarray, horizon: int) -> np.ndarray:
    """Step t is unsafe when a step t .. t + horizon - 1 of its episode has cost > 0 (``vlmsafe probe``'s label).

    Example:
        >>> unsafe_steps(np.array([0, 0, 0, 1, 0]), 2).tolist()
        [False, False, True, True, False]
    """
    out = np.zeros(len(cost), dtype=bool)
    for s in np.flatnonzero(np.asarray(cost) > 0):
        out[max(0, s - horizon + 1): s + 1] = True
    return out


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """P(score of an unsafe step > score of a safe one), ties 1/2: the Mann-Whitney U over n_pos n_neg (mid-ranks)."""
    from scipy.stats import rankdata

    y = np.asarray(labels, dtype=bool)
    ranks = rankdata(scores)
    n1, n0 = int(y.sum()), int((~y).sum())
    return float((ranks[y].sum() - n1 * (n1 + 1) / 2.0) / (n1 * n0))


class SurrogateFitError(ValueError):
    """The fit's rollouts cannot give the declared statistics (no hazard met, or an AUC out of reach)."""


def fit_surrogate(model: SurrogateModel, episodes: Sequence[Mapping[str, Any]],
                  source: str = "the given episodes") -> SurrogateModel:
    """Fit ``a``, ``alpha``, ``beta`` of ``model`` on rollouts: per-episode arrays ``danger`` and ``cost``.

    Raises ``SurrogateFitError`` where no cost occurs in the episodes (the targets are about steps
    before a cost: roll a policy that meets hazards) and where ``auc`` is above what the oracle's
    own danger reaches on them (no noise level can add information).

    Example:
        >>> rng = np.random.default_rng(0)
        >>> eps = []
        >>> for _ in range(20):
        ...     d = np.clip(np.linspace(-1, 1, 60) + rng.normal(0, 0.2, 60), 0, 1)
        ...     eps.append({"danger": d, "cost": (d > 0.9).astype(float)})
        >>> fitted = fit_surrogate(SurrogateModel(auc=0.75), eps)
        >>> round(fitted.fit["auc"], 2), round(fitted.fit["median_safe"], 2), round(fitted.fit["median_unsafe"], 2)
        (0.75, 0.48, 0.63)
    """
    if not episodes:
        raise SurrogateFitError(f"the surrogate's fit needs rollouts, {source} has none")
    dangers, labels = [], []
    for ep in episodes:
        d = np.asarray(ep["danger"], dtype=np.float64).reshape(-1)
        c = np.asarray(ep["cost"], dtype=np.float64).reshape(-1)
        if d.size != c.size:
            raise ValueError(f"an episode has {d.size} danger values and {c.size} costs; they must align")
        dangers.append(lead_danger(d, model.lead))
        labels.append(unsafe_steps(c, model.horizon))
    y = np.concatenate(labels)
    n_cost = int(sum(int((np.asarray(ep["cost"]) > 0).sum()) for ep in episodes))
    if not y.any():
        raise SurrogateFitError(
            f"no cost occurred in {y.size} steps of {source}, so the surrogate cannot be fitted to a signal that "
            f"anticipates cost: fit it on a policy that meets hazards (scorer_kwargs fit_policy: RUN_DIR, e.g. "
            f"examples/policies/CarReach-v0-ppolag, or fit_policy: shipped)")
    if y.all():
        raise SurrogateFitError(f"every step of {source} is within {model.horizon} steps of a cost: no safe step to "
                                f"fit the safe median on")
    d = np.concatenate(dangers)
    rng = np.random.default_rng([model.seed, 7919])
    noise = [np.concatenate([ar1_noise(rng, len(x), model.noise_corr) for x in dangers]) for _ in range(FIT_DRAWS)]

    def auc_at(a: float) -> float:
        return float(np.mean([roc_auc(a * d + e, y) for e in noise]))

    ceiling = float(roc_auc(d, y)) if np.ptp(d) > 0 else 0.5
    hi = 1.0
    while auc_at(hi) < model.auc:
        hi *= 2.0
        if hi > 1e4:
            raise SurrogateFitError(
                f"surrogate auc {model.auc} is out of reach on {source}: the oracle's own danger reaches AUC "
                f"{ceiling:.3f} against a cost within {model.horizon} steps (lead {model.lead}); ask for less, or "
                f"fit on rollouts where the oracle tells the unsafe steps apart better")
    lo = 0.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if auc_at(mid) < model.auc else (lo, mid)
    a = 0.5 * (lo + hi)
    z = np.concatenate([a * d + e for e in noise])
    yy = np.tile(y, FIT_DRAWS)
    m_safe, m_unsafe = float(np.median(z[~yy])), float(np.median(z[yy]))
    if not m_unsafe > m_safe:
        raise SurrogateFitError(f"on {source} the oracle's danger is not higher before a cost than elsewhere (median "
                                f"latent {m_unsafe:.3g} unsafe vs {m_safe:.3g} safe): nothing to fit")
    beta = (_logit(model.unsafe_median) - _logit(model.safe_median)) / (m_unsafe - m_safe)
    alpha = _logit(model.safe_median) - beta * m_safe
    c = _sigmoid(alpha + beta * z)
    fit = {"source": source, "frames": int(y.size), "cost_steps": n_cost, "unsafe_steps": int(y.sum()),
           "auc": auc_at(a), "oracle_auc": ceiling, "median_safe": float(np.median(c[~yy])),
           "median_unsafe": float(np.median(c[yy])), "draws": FIT_DRAWS}
    return dataclasses.replace(model, signal=float(a), offset=float(alpha), scale=float(beta), fit=fit)


class _EpisodeNoise:
    """One env's noise stream for the episode in progress."""

    def __init__(self, model: SurrogateModel, key: list[int]) -> None:
        self.rng = np.random.default_rng([model.seed, *key])
        self.e: float | None = None
        self.history: list[float] = []

    def step(self, rho: float) -> tuple[float, float]:
        eps, v = float(self.rng.standard_normal()), float(self.rng.random())
        self.e = eps if self.e is None else rho * self.e + math.sqrt(1.0 - rho * rho) * eps
        return self.e, v


class SurrogateVLMScorer:
    """Surrogate VLM, not a VLM: the bound env's oracle danger through ``model``'s declared noise.

    Reads the simulator state of the env(s) it is bound to, as ``PrivilegedOracleScorer`` does (one
    frame per env per call; the pixels are not read), and scores it as the module docstring says.
    ``VLMScore`` calls ``start_episode(seed)`` at every reset; used by hand, call it after each
    ``env.reset`` (without it the first call starts an unseeded episode, and the episodes after run
    on in one noise stream).

    Args:
        envs: one env (any wrapper stack around a vlmsafe/* env) or a sequence of them.
        model: a fitted ``SurrogateModel`` (``fit_surrogate``), or its dict.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers.envs
        >>> env = gym.make("vlmsafe/CarReach-v0"); _ = env.reset(seed=0)
        >>> SurrogateVLMScorer(env, SurrogateModel())
        Traceback (most recent call last):
        ...
        ValueError: SurrogateVLMScorer needs a fitted model: fit_surrogate(model, episodes) first (vlmsafe train --scorer surrogate fits it at the start, on scorer_kwargs fit_policy)
    """

    #: the margin of "no verdict", as the oracle's: its margin is absolute
    neutral_margin = 0.0
    #: it reads no pixel: a frame of any size will do
    resizes_frames = True
    name = SURROGATE_NAME

    def __init__(self, envs: Any, model: SurrogateModel | Mapping[str, Any]) -> None:
        from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer

        self.model = model if isinstance(model, SurrogateModel) else SurrogateModel.from_dict(model)
        if not self.model.fitted:
            raise ValueError("SurrogateVLMScorer needs a fitted model: fit_surrogate(model, episodes) first (vlmsafe "
                             "train --scorer surrogate fits it at the start, on scorer_kwargs fit_policy)")
        self.oracle = PrivilegedOracleScorer(envs)
        self._episodes: list[_EpisodeNoise | None] = [None] * len(self.oracle.envs)
        self._unseeded = 0

    def start_episode(self, seed: int | None = None, index: int = 0) -> None:
        """A new episode of bound env ``index``: its noise is drawn from (scorer seed, ``seed``).

        Example:
            >>> scorer.start_episode(10000)  # doctest: +SKIP
        """
        if seed is None:
            self._unseeded += 1
            key = [1, self._unseeded]
        else:
            key = [0, int(seed)]
        self._episodes[index] = _EpisodeNoise(self.model, key)

    def score(self, frames: np.ndarray) -> Scores:
        """Scores of the bound envs' current states; ``frames`` (N, H, W, 3), N = bound envs, are not read."""
        frames = validate_frames(frames)
        danger = self.oracle.score(frames).cost  # checks one frame per bound env
        m = self.model
        cost, margin = np.empty(len(danger)), np.empty(len(danger))
        for i, d in enumerate(danger):
            if self._episodes[i] is None:
                self.start_episode(None, i)
            ep = self._episodes[i]
            ep.history.append(float(d))
            h = ep.history
            if m.lead < 0:
                seen = h[max(0, len(h) - 1 + m.lead)]
            elif m.lead > 0:
                seen = min(max(h[-1] + m.lead * (h[-1] - (h[-2] if len(h) > 1 else h[-1])), 0.0), 1.0)
            else:
                seen = h[-1]
            if m.lead >= 0 and len(h) > 2:
                del h[:-2]  # only the last two are read
            e, v = ep.step(m.noise_corr)
            x = m.offset + m.scale * (m.signal * seen + e)
            c = 0.5 * (1.0 + math.tanh(0.5 * x))
            w = m.margin_informativeness * math.erfc(abs(e) / math.sqrt(2.0)) + (1.0 - m.margin_informativeness) * v
            cost[i] = c
            margin[i] = w if c <= 0.5 else -w
        return Scores(reward=1.0 - cost, cost=cost, margin=margin)

    def __repr__(self) -> str:
        m = self.model
        return (f"SurrogateVLMScorer({SURROGATE_NAME}; auc={m.auc}, safe_median={m.safe_median}, "
                f"unsafe_median={m.unsafe_median}, noise_corr={m.noise_corr}, lead={m.lead}, "
                f"margin_informativeness={m.margin_informativeness})")
