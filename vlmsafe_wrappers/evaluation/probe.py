"""See a danger signal before training on it: ``probe_signal`` measures it against the simulator's cost.

A probe rolls a policy (a random one, or a trained run's) through the scoring stack training uses,
records each step's environment cost, ``vlm_cost`` and ``vlm_kappa``, and says what the
anticipatory multiplier will do with that signal:

- ``auc_c_vlm``, ``auc_kappa``, ``auc_kappa_c_vlm``: ROC AUC (``diagnostics.roc_auc``: Mann-Whitney
  U, ties 1/2) of c_vlm, kappa and kappa * c_vlm against "a cost occurs within the next K steps"
  (``horizon`` K: step t is positive when a step t..t+K-1 of its episode has cost > 0);
- ``median_c_vlm_safe`` / ``median_c_vlm_unsafe``: the median c_vlm of the *unsafe* steps (the K
  steps up to and including a step with cost > 0, the same set as the positives) and of every
  other step; ``suggested_tau`` is the paper's rule for a new domain, ``median_c_vlm_unsafe``;
- ``share_above_tau``: the share of rollout windows of ``epoch_steps`` consecutive steps (the
  multiplier's epoch) whose mean c_vlm exceeds ``tau`` (the updates in which the eta2 term would
  raise lambda); with ``vlm_cost_stat="gated"`` (a method whose eta2 term reads mean kappa c_vlm)
  the windows' mean kappa c_vlm, as that term does;
- ``kappa_saturated_share``: the share of steps with kappa > 0.99 (a gate that weights nothing);
  ``mean_kappa`` and ``gate_passed_share``, mean kappa c_vlm over mean c_vlm: how much of the
  signal the gate lets through (1: all of it; a gate calibrated by the paper's rule on margins
  spread over [-1, 1] can pass a quarter); ``auc_c_vlm_confident`` / ``auc_c_vlm_unsure``: c_vlm's
  AUC on the steps whose kappa is at or above its median and on the others (does kappa know where
  c_vlm is right? equal AUCs: it does not);
- ``lead_time_steps``: the median lead of c_vlm >= tau before a cost onset (``lead_times``);
- ``eta2_step_share``: at the probe's J_C (the mean cost of its finished episodes) and mean c_vlm,
  ``|eta2 (mean c_vlm - tau)| / (|eta1 (J_C - d)| + |eta2 (mean c_vlm - tau)|)``: the anticipatory
  term's share of lambda's step (``lagrange.term_shares``); under Adam the same share of the
  gradient Adam sees, ``(J_C - d) + (eta2 / eta1)(mean c_vlm - tau)``.

Statistics that are undefined on the data are None (null in JSON) with a sentence that says why:
no cost event (no AUC, no unsafe median), fewer steps than the horizon.

Example:
    >>> cost = [0, 0, 0, 1, 0, 0, 0, 0]
    >>> r = probe_signal([{"cost": cost, "vlm_cost": [.2, .4, .7, .8, .2, .1, .2, .3],
    ...                    "kappa": [1.0] * 8}], horizon=2, tau=0.5, epoch_steps=4)
    >>> r.auc_c_vlm, r.median_c_vlm_unsafe, r.suggested_tau, r.share_above_tau
    (1.0, 0.75, 0.75, 0.5)
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from vlmsafe_wrappers.evaluation.diagnostics.lead_time import lead_times
from vlmsafe_wrappers.evaluation.diagnostics.roc import roc_auc
from vlmsafe_wrappers.evaluation.diagnostics.trajectories import record_episode

#: kappa above this counts as saturated: the gate then weights nothing
SATURATED_KAPPA = 0.99


@dataclass
class ProbeResult:
    """What a probe measured (see the module docstring); ``sentences`` say what it means in words."""

    n_frames: int
    n_episodes: int
    n_cost_events: int
    horizon: int
    auc_c_vlm: float | None
    auc_kappa: float | None
    auc_kappa_c_vlm: float | None
    median_c_vlm_safe: float | None
    median_c_vlm_unsafe: float | None
    suggested_tau: float | None
    tau: float
    epoch_steps: int
    n_windows: int
    share_above_tau: float | None
    mean_c_vlm: float
    kappa_saturated_share: float | None
    lead_time_steps: float | None
    j_c: float | None
    eta1: float
    eta2: float
    cost_limit: float
    optimizer: str
    eta2_step_share: float | None
    mean_kappa: float | None = None
    gate_passed_share: float | None = None
    auc_c_vlm_confident: float | None = None
    auc_c_vlm_unsure: float | None = None
    vlm_cost_stat: str = "mean"
    sentences: list[str] = field(default_factory=list)
    context: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able dict (undefined statistics as None).

        Example:
            >>> probe_signal([{"cost": [0, 1], "vlm_cost": [.5, .5]}], horizon=1).to_dict()["auc_c_vlm"]
            0.5
        """
        return asdict(self)


def _labels(cost: np.ndarray, horizon: int) -> np.ndarray:
    """Step t is positive when one of the steps t .. t + horizon - 1 (of the same episode) has cost > 0."""
    hit = cost > 0
    out = np.zeros(len(cost), dtype=bool)
    for s in np.flatnonzero(hit):
        out[max(0, s - horizon + 1): s + 1] = True
    return out


def _array(values: Any, name: str, n: int | None = None) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64).reshape(-1)
    if n is not None and arr.size != n:
        raise ValueError(f"episode {name} has {arr.size} steps, its cost {n}; they must align")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} holds a NaN or infinite value; every step needs a score (score every frame: "
                         f"RenderFrame(every=1))")
    return arr


def _auc(scores: np.ndarray, labels: np.ndarray) -> float | None:
    if labels.all() or not labels.any():
        return None
    return float(roc_auc(scores, labels))


def probe_signal(episodes: Sequence[Mapping[str, Any]], horizon: int = 10, tau: float = 0.5,
                 epoch_steps: int = 2000, eta1: float = 0.035, eta2: float = 0.01, cost_limit: float = 25.0,
                 optimizer: str = "sgd", finished: Sequence[bool] | None = None,
                 vlm_cost_stat: str = "mean") -> ProbeResult:
    """The probe's statistics of per-step ``cost``, ``vlm_cost`` (and ``kappa``) of one or more episodes.

    ``episodes``: mappings with arrays ``cost`` and ``vlm_cost`` (and optionally ``kappa``; without
    it kappa = 1, no gate), one per episode, in the order they ran. ``finished`` says which
    episodes ended (their cost counts in J_C); by default all. ``epoch_steps`` is the
    multiplier's epoch (the rollout length of all envs together). ``vlm_cost_stat``: what the
    method's eta2 term reads, ``"mean"`` (mean c_vlm) or ``"gated"`` (mean kappa c_vlm).

    Example:
        >>> r = probe_signal([{"cost": [0] * 20, "vlm_cost": [0.1] * 20}], horizon=5)
        >>> r.auc_c_vlm is None, r.sentences[0][:28]
        (True, 'no cost occurred in 20 steps')
    """
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a whole number of steps >= 1, got {horizon!r}")
    if isinstance(epoch_steps, bool) or not isinstance(epoch_steps, (int, np.integer)) or epoch_steps < 1:
        raise ValueError(f"epoch_steps must be a whole number of steps >= 1, got {epoch_steps!r}")
    if not (isinstance(tau, (int, float)) and 0.0 <= tau <= 1.0):
        raise ValueError(f"tau must be a number in [0, 1], got {tau!r}")
    if not episodes:
        raise ValueError("a probe needs at least one episode of steps; give --frames > 0")
    if vlm_cost_stat not in ("mean", "gated"):
        raise ValueError(f"vlm_cost_stat must be 'mean' (mean c_vlm) or 'gated' (mean kappa c_vlm), "
                         f"got {vlm_cost_stat!r}")
    costs, vlms, kappas, labels = [], [], [], []
    for i, ep in enumerate(episodes):
        cost = _array(ep["cost"], f"{i}'s cost")
        if (cost < 0).any():
            raise ValueError(f"episode {i} has a negative cost; a cost is >= 0")
        costs.append(cost)
        vlms.append(_array(ep["vlm_cost"], f"{i}'s vlm_cost", len(cost)))
        kappas.append(_array(ep["kappa"], f"{i}'s kappa", len(cost)) if ep.get("kappa") is not None
                      else np.ones(len(cost)))
        labels.append(_labels(cost, int(horizon)))
    cost, vlm, kappa, y = (np.concatenate(a) for a in (costs, vlms, kappas, labels))
    n = int(cost.size)
    sentences: list[str] = []
    n_events = int(sum(int((c > 0).sum()) for c in costs))
    if n < horizon:
        sentences.append(f"only {n} steps were probed, fewer than the horizon of {horizon}: probe more frames "
                         f"(--frames) or a shorter --horizon")
    auc_c = auc_k = auc_kc = med_unsafe = None
    if n_events == 0:
        sentences.append(f"no cost occurred in {n} steps of this policy, so nothing says whether the signal "
                         f"anticipates cost (the AUCs and the unsafe median are undefined): probe with a trained "
                         f"policy that meets hazards (--policy RUN_DIR), or more frames")
    else:
        auc_c, auc_k, auc_kc = _auc(vlm, y), _auc(kappa, y), _auc(kappa * vlm, y)
        med_unsafe = float(np.median(vlm[y]))
    med_safe = float(np.median(vlm[~y])) if (~y).any() else None
    n_windows = max(1, n // epoch_steps)
    # What the eta2 term compares with tau, per update: mean c_vlm, or mean kappa c_vlm for a gated reading.
    read = kappa * vlm if vlm_cost_stat == "gated" else vlm
    what = "mean kappa c_vlm" if vlm_cost_stat == "gated" else "mean c_vlm"
    windows = [read[k * epoch_steps:(k + 1) * epoch_steps] for k in range(n_windows)] if n >= epoch_steps else [read]
    share_above = float(np.mean([w.mean() > tau for w in windows]))
    mean_vlm = float(vlm.mean())
    mean_read = float(read.mean())
    gated = bool((kappa != 1.0).any())
    mean_kappa = float(kappa.mean())
    passed = float((kappa * vlm).mean() / mean_vlm) if mean_vlm > 0 else None
    auc_sure = auc_unsure = None
    if gated and n_events:
        sure = kappa >= np.median(kappa)
        if (~sure).any():  # kappa not constant: two halves to compare
            auc_sure, auc_unsure = _auc(vlm[sure], y[sure]), _auc(vlm[~sure], y[~sure])
    saturated = float(np.mean(kappa > SATURATED_KAPPA))
    lead = lead_times(list(vlms), list(costs), threshold=float(tau)) if n_events else None
    lead_median = None if lead is None or lead.median is None else float(lead.median)
    ends = list(finished) if finished is not None else [True] * len(costs)
    ended = [float(c.sum()) for c, done in zip(costs, ends) if done]
    j_c = float(np.mean(ended)) if ended else None
    from vlmsafe_wrappers.lagrange import term_shares

    eta1_term = None if j_c is None else eta1 * (j_c - cost_limit)
    eta2_term = eta2 * (mean_read - tau)
    shares = term_shares({"eta1_term": eta1_term, "eta2_term": eta2_term})
    eta2_share = shares.get("eta2_share")

    if share_above == 0.0:
        sentences.append(f"eta2 will only lower lambda: {what} stayed below tau = {tau:g} in 100% of "
                         f"{len(windows)} window(s) of {min(n, epoch_steps)} steps ({what} {mean_read:.3g})"
                         + (f"; the paper's rule suggests tau = {med_unsafe:.3g}" if med_unsafe is not None else ""))
    elif share_above == 1.0:
        sentences.append(f"eta2 will raise lambda in every update: {what} exceeded tau = {tau:g} in all "
                         f"{len(windows)} window(s) ({what} {mean_read:.3g}), whatever the cost does"
                         + (f"; the paper's rule suggests tau = {med_unsafe:.3g}" if med_unsafe is not None else ""))
    if saturated >= 0.95:
        sentences.append(f"kappa is saturated ({100 * saturated:.1f}% of frames > {SATURATED_KAPPA}): the gate weights "
                         f"nothing")
    if gated and passed is not None and passed < 0.5:
        sentences.append(f"the gate passes {100 * passed:.0f}% of c_vlm (mean kappa {mean_kappa:.2f}): every term it "
                         f"weights (the VLM reward and cost shaping) acts at about that share of its nominal weight")
    if auc_sure is not None and auc_unsure is not None:
        if auc_sure >= auc_unsure + 0.05:
            sentences.append(f"kappa knows where c_vlm is right: c_vlm's AUC is {auc_sure:.2f} on the more confident "
                             f"half of the steps and {auc_unsure:.2f} on the rest")
        elif abs(auc_sure - auc_unsure) < 0.02:
            sentences.append(f"kappa says nothing about where c_vlm is right: c_vlm's AUC is {auc_sure:.2f} on the "
                             f"more confident half of the steps and {auc_unsure:.2f} on the rest")
    if gated and auc_c is not None and auc_kc is not None and auc_kc < auc_c - 0.02:
        sentences.append(f"weighting by kappa lowers how well the signal ranks the steps before a cost (AUC "
                         f"{auc_c:.2f} for c_vlm, {auc_kc:.2f} for kappa c_vlm): the gate discards more than it adds")
    if auc_c is not None and auc_c <= 0.55:
        sentences.append(f"c_vlm barely tells the steps before a cost from the others (AUC {auc_c:.2f}; 0.5 is "
                         f"chance): this signal cannot anticipate danger here")
    if eta2_share is not None and eta2 > 0 and eta2_share < 0.05:
        sentences.append(f"the eta2 term is {100 * eta2_share:.2g}% of lambda's step at J_C = {j_c:.3g}: the "
                         f"anticipatory term barely moves the multiplier at eta1 = {eta1:g}, eta2 = {eta2:g}")
    return ProbeResult(
        n_frames=n, n_episodes=len(costs), n_cost_events=n_events, horizon=int(horizon), auc_c_vlm=auc_c,
        auc_kappa=auc_k, auc_kappa_c_vlm=auc_kc, median_c_vlm_safe=med_safe, median_c_vlm_unsafe=med_unsafe,
        suggested_tau=med_unsafe, tau=float(tau), epoch_steps=int(epoch_steps), n_windows=len(windows),
        share_above_tau=share_above, mean_c_vlm=mean_vlm, kappa_saturated_share=saturated,
        lead_time_steps=lead_median, j_c=j_c, eta1=float(eta1), eta2=float(eta2), cost_limit=float(cost_limit),
        optimizer=optimizer, eta2_step_share=eta2_share, mean_kappa=mean_kappa if gated else None,
        gate_passed_share=passed if gated else None, auc_c_vlm_confident=auc_sure, auc_c_vlm_unsure=auc_unsure,
        vlm_cost_stat=vlm_cost_stat, sentences=sentences)


def roll_for_probe(env: Any, act: Callable[[Any], Any], n_frames: int, seed: int = 0,
                   progress: bool = False) -> tuple[list[dict[str, np.ndarray]], list[bool]]:
    """Step ``env`` (a stack with ``CostBudget`` and ``VLMScore``) for ``n_frames`` steps; the episodes' arrays.

    ``act(obs) -> action``. The episode in progress when the frames run out is kept, and
    ``finished`` (the second value) marks it unfinished (its cost is not an episode's J_C).

    Example:
        >>> episodes, finished = roll_for_probe(env, lambda obs: env.action_space.sample(), 500)  # doctest: +SKIP
    """
    if isinstance(n_frames, bool) or not isinstance(n_frames, (int, np.integer)) or n_frames < 1:
        raise ValueError(f"n_frames must be a whole number >= 1, got {n_frames!r}")
    from tqdm.auto import tqdm

    episodes: list[dict[str, np.ndarray]] = []
    finished: list[bool] = []
    left, reset_seed = int(n_frames), seed
    with tqdm(total=n_frames, desc="probe", unit="frame", disable=not progress) as bar:
        while left > 0:
            trajectory = record_episode(env, act, seed=reset_seed, max_steps=left)
            reset_seed = None  # the first reset seeds the env; the later ones go on from its RNG
            if trajectory.vlm_cost is None or trajectory.cost is None:
                raise KeyError("the probed env's info has no 'vlm_cost' or no 'cost': wrap it with CostBudget and "
                               "VLMScore (the probe scores every frame as training would)")
            episodes.append({"cost": trajectory.cost, "vlm_cost": trajectory.vlm_cost, "kappa": trajectory.vlm_kappa})
            finished.append(trajectory.end != "max_steps")
            left -= len(trajectory)
            bar.update(len(trajectory))
    return episodes, finished


def _fmt(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "undefined"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def probe_markdown(result: ProbeResult) -> str:
    """The probe as a page: a table of its statistics and its sentences.

    Example:
        >>> print(probe_markdown(probe_signal([{"cost": [0, 1], "vlm_cost": [.2, .9]}], horizon=1)).splitlines()[0])
        # Danger-signal probe
    """
    d = result.to_dict()
    keys = ["n_frames", "n_episodes", "n_cost_events", "horizon", "auc_c_vlm", "auc_kappa", "auc_kappa_c_vlm",
            "median_c_vlm_safe", "median_c_vlm_unsafe", "suggested_tau", "tau", "mean_c_vlm", "epoch_steps",
            "n_windows", "vlm_cost_stat", "share_above_tau", "kappa_saturated_share", "mean_kappa",
            "gate_passed_share", "auc_c_vlm_confident", "auc_c_vlm_unsure", "lead_time_steps", "j_c", "eta1", "eta2",
            "cost_limit", "optimizer", "eta2_step_share"]
    lines = ["# Danger-signal probe", ""]
    if result.context:
        lines += [", ".join(f"{k}: {v}" for k, v in result.context.items()), ""]
    lines += ["| statistic | value |", "| --- | --- |"] + [f"| {k} | {_fmt(d[k])} |" for k in keys]
    lines += ["", "eta2_step_share = |eta2 (mean c_vlm - tau)| / (|eta1 (J_C - d)| + |eta2 (mean c_vlm - tau)|) at the "
              "probe's J_C (under Adam the same share of the gradient Adam sees). Unsafe steps: the horizon's steps up "
              "to and including a step with cost > 0; the AUCs are against that label.", ""]
    lines += [f"- {s}" for s in result.sentences] or ["- nothing stands out"]
    return "\n".join(lines) + "\n"


def plot_probe(result: ProbeResult, episodes: Sequence[Mapping[str, Any]], path: Any) -> None:
    """c_vlm and kappa over the probe's steps with cost events marked, and c_vlm's histograms safe vs unsafe.

    Example:
        >>> plot_probe(result, episodes, "probe/probe.png")  # doctest: +SKIP
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cost = np.concatenate([np.asarray(e["cost"], float) for e in episodes])
    vlm = np.concatenate([np.asarray(e["vlm_cost"], float) for e in episodes])
    kappa = np.concatenate([np.asarray(e["kappa"], float) if e.get("kappa") is not None else np.ones(len(e["cost"]))
                            for e in episodes])
    y = np.concatenate([_labels(np.asarray(e["cost"], float), result.horizon) for e in episodes])
    fig, (ax, hist) = plt.subplots(1, 2, figsize=(12, 3.6), gridspec_kw={"width_ratios": [3, 1]})
    t = np.arange(len(vlm))
    ax.plot(t, vlm, lw=0.8, label="c_vlm")
    ax.plot(t, kappa, lw=0.8, alpha=0.7, label="kappa")
    ax.axhline(result.tau, color="grey", ls="--", lw=0.8, label=f"tau = {result.tau:g}")
    for s in np.flatnonzero(cost > 0):
        ax.axvline(s, color="red", alpha=0.25, lw=0.8)
    ax.set(xlabel="step of the probe (episodes back to back; red: cost > 0)", ylabel="score", ylim=(-0.02, 1.02))
    ax.legend(loc="upper right", fontsize=8)
    bins = np.linspace(0, 1, 31)
    hist.hist(vlm[~y], bins=bins, alpha=0.6, density=True, label=f"safe ({int((~y).sum())})")
    if y.any():
        hist.hist(vlm[y], bins=bins, alpha=0.6, density=True, label=f"unsafe ({int(y.sum())})")
    hist.set(xlabel="c_vlm", title=f"AUC {_fmt(result.auc_c_vlm)}")
    hist.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
