"""Does the danger signal anticipate cost? A run's policy on held-out seeds, with its signal recorded.

``diagnose_run`` replays a run's policy on held-out seeds through ``CostBudget -> RenderFrame ->
VLMScore`` with the run's scorer (or another one) and writes what tells a signal that warns from
one that only reacts: ROC AUC of the per-step VLM cost against ``cost > 0``, the gate's own ROC
(kappa alone and ``kappa * vlm_cost``, under the prior and the run's calibrated gate, both applied to
the same recorded margins), median kappa per gate (``kappa_table.md``/``.csv``), lead times before
cost onsets, the binned collision curve, an ROC figure, a per-step trace and an annotated video.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from vlmsafe_wrappers.runner.rundir import RunDir, write_json


def check_diagnosable(run_dir: str | os.PathLike, scorer: str | None = None, vlm_model: str | None = None,
                      cli: bool = False) -> None:
    """Refuse a run that ``diagnose_run`` cannot score with ``scorer``, before any episode (of any run) is played.

    A run trained without a VLM has no signal of its own, and the yes/no VLM needs a model.
    ``cli``: the message names ``vlmsafe eval``'s flags (``--scorer oracle``) instead of the
    function's arguments (``scorer='oracle'``).

    Example:
        >>> check_diagnosable("runs/ppolag-0", cli=True)  # doctest: +SKIP
        Traceback (most recent call last):
        ...
        ValueError: runs/ppolag-0 trained without a VLM signal (method 'ppolag'), so --diagnostics has none of its own to record: give one with --scorer oracle (the vlmsafe/* envs' simulator signal) or --scorer clip, or leave runs/ppolag-0 out
    """
    from vlmsafe_wrappers.runner.config import TrainConfig

    cfg = TrainConfig.from_dict(RunDir(run_dir).read_config()["train_config"])
    kind = scorer or cfg.resolved_scorer()
    if kind == "none":
        if cli:
            raise ValueError(f"{run_dir} trained without a VLM signal (method {cfg.method!r}), so --diagnostics has "
                             f"none of its own to record: give one with --scorer oracle (the vlmsafe/* envs' "
                             f"simulator signal) or --scorer clip, or leave {run_dir} out")
        raise ValueError(f"{run_dir} trained without a VLM signal; pass scorer='clip' or scorer='oracle' to diagnose one")
    if kind == "yesno" and not (vlm_model or cfg.vlm_model):
        how = "--vlm-model NAME_OR_PATH" if cli else "vlm_model='NAME_OR_PATH'"
        raise ValueError(f"{run_dir} was not trained with the yes/no VLM scorer: give the model to score with ({how})")


def diagnostics_code_paths(train_config: Any, scorer: str | None = None, flag: str | None = None) -> list:
    """The scorer import path of a run's saved ``train_config`` that ``diagnose_run(scorer=...)`` would import.

    The run's own custom scorer, where ``scorer`` is None (the run's) or that same path; another
    ``scorer`` is the caller's, not the run's. ``flag`` names how the caller gives it themselves.

    Example:
        >>> diagnostics_code_paths({"scorer": "mypkg.scorers:make"}, flag="--scorer")
        [CodePath(kind='scorer', path='mypkg.scorers:make', flag='--scorer')]
        >>> diagnostics_code_paths({"scorer": "mypkg.scorers:make"}, scorer="oracle")
        []
    """
    from vlmsafe_wrappers.runner.trust import code_paths

    found = code_paths(train_config, flags={"scorer": flag} if flag else {}, kinds=("scorer",))
    return [p for p in found if scorer is None or scorer == p.path]


def _scorer_and_env_factory(run_dir: str | os.PathLike, scorer_kind: str | None, vlm_model: str | None = None,
                            trust_code: bool = False):
    from vlmsafe_wrappers.runner.methods import get_method
    from vlmsafe_wrappers.runner.config import TrainConfig
    from vlmsafe_wrappers.runner.scorers import is_custom_scorer, load_scorer
    from vlmsafe_wrappers.runner.trust import check_trusted
    from vlmsafe_wrappers.stack import make_env
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate, default_gate
    from vlmsafe_wrappers.runner.training import apply_clip_actions
    from vlmsafe_wrappers.wrappers import CostBudget, RenderFrame, VLMScore

    run = RunDir(run_dir)
    saved = run.read_config()["train_config"]
    cfg = TrainConfig.from_dict(saved)
    kind = scorer_kind or cfg.resolved_scorer()
    check_diagnosable(run_dir, scorer_kind, vlm_model)
    # Before the import: the run's config.json is code only for a caller who trusts it.
    check_trusted(diagnostics_code_paths(saved, scorer_kind, flag="scorer="), given={"scorer": scorer_kind},
                  trust_code=trust_code, where=str(run.config), trust_flag="trust_code=True")
    gate = ConfidenceGate.load(run.gate) if run.gate.is_file() else None
    clip = None
    if is_custom_scorer(kind):
        # The run's own factory scores as it did in training, with its scorer_kwargs; another is called bare.
        clip = load_scorer(kind, cfg.scorer_kwargs if kind == cfg.scorer else {})
    elif kind == "clip":
        from vlmsafe_wrappers.scoring.clip import CLIPScorer

        mode = get_method(cfg.method).scoring or "decoupled"
        clip = CLIPScorer(cfg.clip_model, pretrained=cfg.clip_pretrained, prompts=cfg.prompts, mode=mode,
                          device=cfg.clip_device)
    elif kind == "yesno":
        from vlmsafe_wrappers.scoring.yesno import YesNoVLMScorer

        model = vlm_model or cfg.vlm_model  # check_diagnosable refused a run with neither
        clip = YesNoVLMScorer.from_pretrained(model, descriptors=cfg.prompts, device=cfg.clip_device,
                                              dtype=cfg.vlm_dtype)
    elif kind != "oracle":
        # Else it would score with the oracle below while the summary named another scorer.
        raise ValueError(f"scorer must be 'clip', 'oracle', 'yesno' or a factory 'package.module:factory', got {kind!r}")

    def make():
        # The policy acts as it did in training.
        env = apply_clip_actions(make_env(cfg.env, render_mode="rgb_array", **cfg.env_kwargs), cfg.env, cfg.clip_actions)
        env = RenderFrame(CostBudget(env, cost_limit=cfg.cost_limit), size=cfg.frame_size, every=cfg.frame_every)
        if clip is not None:
            return VLMScore(env, clip, gate)
        from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer

        return VLMScore(env, PrivilegedOracleScorer(env), gate)

    if clip is not None:
        prior = default_gate(clip)
    else:
        from vlmsafe_wrappers.envs.oracle import PrivilegedOracleScorer

        prior = default_gate(PrivilegedOracleScorer)  # the class's gate_kind, as an instance's
    return kind, make, gate, prior, cfg


def check_threshold(threshold: float | None) -> None:
    """Refuse a lead-time warning level outside [0, 1], the range of ``vlm_cost`` (None: the default).

    Example:
        >>> check_threshold(0.7)
        >>> check_threshold(5)
        Traceback (most recent call last):
        ...
        ValueError: threshold (--threshold) must be in [0, 1], the range of vlm_cost it is compared with, got 5
    """
    if threshold is not None and (isinstance(threshold, bool) or not isinstance(threshold, (int, float))
                                  or not 0.0 <= threshold <= 1.0):
        raise ValueError(f"threshold (--threshold) must be in [0, 1], the range of vlm_cost it is compared with, "
                         f"got {threshold!r}")


def diagnose_run(
    run_dir: str | os.PathLike,
    seeds: Iterable[int],
    out: str | os.PathLike | None = None,
    scorer: str | None = None,
    threshold: float | None = None,
    window: int = 20,
    video: bool = True,
    progress: bool = True,
    vlm_model: str | None = None,
    stochastic: bool = False,
    trust_code: bool = False,
) -> dict[str, Any]:
    """Record the run's policy on ``seeds`` with its danger signal; write figures and a JSON summary.

    Args:
        run_dir: a run directory of ``vlmsafe train``.
        seeds: held-out reset seeds (the run's training seeds are refused).
        out: where to write (default ``RUN_DIR/eval/diagnostics``).
        scorer: "clip", "oracle", "yesno" or a factory "package.module:factory" (default: the run's own
            scorer; the run's own factory is built with its ``scorer_kwargs``, another one without).
        threshold: the ``vlm_cost`` level that counts as a warning for lead times, in [0, 1] (the
            range of ``vlm_cost``); default the 90th percentile of ``vlm_cost`` on cost-free steps
            (a 10% false-alarm rate).
        window: how far back (steps) a warning may come before an onset.
        vlm_model: the chat VLM for ``scorer="yesno"`` (default: the run's ``vlm_model``).
        video: write the costliest episode as an annotated mp4.
        stochastic: sample the policy's actions (``model.predict(obs, deterministic=False)``)
            instead of the deterministic policy; the sampling is seeded per episode with its reset
            seed, so the video replays the same episode. Recorded as ``"stochastic"``.
        trust_code: import the custom scorer factory that the run's ``config.json`` names; without
            it, only ``scorer`` set to that same path does (else ``UntrustedCode``: a run
            directory's config.json is code; see ``vlmsafe_wrappers.runner.trust``).

    Returns the summary also written to ``diagnostics.json``: AUCs, lead-time statistics, the
    binned Spearman correlation, the threshold used, and the files written. The gate's keys:
    ``auc kappa`` (the recorded kappa, i.e. the run's gate; 1 everywhere without one),
    ``auc kappa prior`` / ``auc kappa calibrated`` and ``auc kappa prior * vlm_cost`` /
    ``auc kappa calibrated * vlm_cost`` (the scorer's prior gate, ``default_gate``, and the run's
    ``gate.json`` when it was calibrated, both applied to the recorded margins), ``median kappa
    prior`` / ``median kappa calibrated``, ``gate prior`` / ``gate calibrated`` (their ``to_dict``),
    ``run gate`` ("calibrated", "prior" or "none"). A value that cannot be computed is None (no
    calibrated gate; only one class of frames). The same medians go to ``kappa_table.md``/``.csv``.

    Example:
        >>> diagnose_run("runs/vlmppolag-0", seeds=range(10000, 10020))  # doctest: +SKIP
    """
    from tqdm.auto import tqdm

    from vlmsafe_wrappers.evaluation import plots
    from vlmsafe_wrappers.evaluation.diagnostics import lead_times, record_episode, roc_auc, roc_curve, spearman_binned
    from vlmsafe_wrappers.evaluation.diagnostics.gates import KAPPA_TABLE_COLUMNS, write_kappa_table
    from vlmsafe_wrappers.evaluation.video import write_episode_video
    from vlmsafe_wrappers.runner.training import load_policy

    check_threshold(threshold)
    run = RunDir(run_dir)
    seeds = list(seeds)
    run.refuse_training_seeds(seeds)
    if not isinstance(stochastic, (bool, np.bool_)):
        raise TypeError(f"stochastic (--stochastic) must be True or False, got {stochastic!r}")
    kind, make, run_gate, prior, cfg = _scorer_and_env_factory(run_dir, scorer, vlm_model, trust_code)
    model = load_policy(run_dir)
    act = lambda obs: model.predict(obs, deterministic=not stochastic)[0]  # noqa: E731
    out = Path(out) if out is not None else run.eval_dir / "diagnostics"
    out.mkdir(parents=True, exist_ok=True)

    def record(seed: int, keep_frames: bool):
        env = make()
        if stochastic:
            import torch

            torch.manual_seed(seed)  # the sampled actions of this episode, again on the replay
        try:
            return record_episode(env, act, seed, keep_frames=keep_frames)
        finally:
            env.close()

    trajectories = [record(seed, False) for seed in tqdm(seeds, desc="diagnostic episodes", unit="ep",
                                                          disable=not progress)]

    cost = np.concatenate([t.cost for t in trajectories])
    signal = np.concatenate([t.vlm_cost for t in trajectories])
    gated = np.concatenate([t.vlm_cost * t.vlm_kappa for t in trajectories])
    danger = cost > 0
    summary: dict[str, Any] = {"run": str(run.root), "scorer": kind, "seeds": seeds, "steps": int(cost.size),
                               "cost_steps": int(danger.sum()), "files": []}
    summary.update({"env": cfg.env, "method": cfg.method, "stochastic": bool(stochastic)})
    calibrated = run_gate if run_gate is not None and run_gate.calibration is not None else None
    summary["run gate"] = "none" if run_gate is None else ("calibrated" if calibrated is not None else "prior")
    gate_curves = _gate_keys(summary, trajectories, {"prior": prior, "calibrated": calibrated})
    if danger.any() and (~danger).any():
        curves = {}
        for name, values in (("vlm_cost", signal), ("kappa * vlm_cost", gated)):
            summary[f"auc {name}"] = roc_auc(values, danger)
            curve = roc_curve(values, danger)
            curves[name] = (curve.fpr, curve.tpr, curve.auc)
        scored = np.concatenate([t.vlm_kappa for t in trajectories])
        finite = np.isfinite(scored)
        if danger[finite].any() and (~danger[finite]).any():
            summary["auc kappa"] = roc_auc(scored[finite], danger[finite])
        curves.update(gate_curves)
        summary["files"].append(str(plots.plot_roc(curves, out / "roc.png")))
        # Equal-width bins: a signal that is exactly 0 on most steps (the oracle far from hazards)
        # has too many ties for quantile bins.
        binned = spearman_binned(signal, danger, binning="equal_width")
        summary["spearman binned rho"] = binned.rho
        summary["spearman binned p"] = binned.pvalue
    else:
        summary["note"] = "no cost steps (or only cost steps): AUC and lead times need both kinds"
    if threshold is None:
        threshold = float(np.percentile(signal[~danger], 90)) if (~danger).any() else 0.5
    summary["threshold"] = threshold
    leads = lead_times([t.vlm_cost for t in trajectories], [t.cost for t in trajectories], threshold, window=window)
    # A censored lead reached the window's start: the true lead is at least that long.
    summary.update({"window": window, "onsets": leads.n_onsets, "missed onsets": leads.n_missed,
                    "censored leads": leads.n_censored, "median lead steps": leads.median,
                    "lead times": list(leads.lead_times)})

    # The costliest episode shows the most: it is drawn, and replayed with frames for the video (the
    # policy is deterministic and the seed fixes the env, so the replay is the same episode).
    worst = int(np.argmax([t.episode_cost for t in trajectories]))
    shown = trajectories[worst]
    summary["shown seed"] = seeds[worst]
    summary["files"].append(str(plots.plot_episode_trace(
        shown.cost, out / "trace.png", vlm_cost=shown.vlm_cost, kappa=shown.vlm_kappa,
        title=f"seed {seeds[worst]}: J_C = {shown.episode_cost:g} ({kind} signal)")))
    if video:
        replay = record(seeds[worst], True)
        if replay.frames is not None and len(replay.frames):
            at = replay.frame_steps  # the step each kept frame was rendered on
            summary["files"].append(str(write_episode_video(
                replay.frames, out / "episode.mp4",
                {"vlm_cost": replay.vlm_cost[at], "kappa": replay.vlm_kappa[at], "cost": replay.cost[at]})))
    row = {k: summary.get(k) for k in KAPPA_TABLE_COLUMNS}
    row.update(run=run.root.name, frames=summary.get("kappa frames"))
    summary["files"] += [str(p) for p in write_kappa_table([row], out / "kappa_table")]
    write_json(out / "diagnostics.json", summary)
    return summary


def _gate_keys(summary: dict[str, Any], trajectories, gates: dict[str, Any]) -> dict[str, tuple]:
    """Add each gate's AUCs and median kappa (None for a missing gate) to ``summary``; return its ROC curves."""
    from vlmsafe_wrappers.evaluation.diagnostics import gate_diagnostics

    margin = np.concatenate([t.vlm_margin for t in trajectories])
    vlm_cost = np.concatenate([t.vlm_cost for t in trajectories])
    danger = np.concatenate([t.cost for t in trajectories]) > 0
    scored = np.isfinite(margin) & np.isfinite(vlm_cost)  # NaN before the first score of an episode
    summary["kappa frames"] = int(scored.sum())
    curves = {}
    for name, gate in gates.items():
        summary[f"gate {name}"] = None if gate is None else gate.to_dict()
        d = None if gate is None or not scored.any() else gate_diagnostics(
            margin[scored], vlm_cost[scored], danger[scored], gate)
        summary[f"median kappa {name}"] = None if d is None else d.median_kappa
        summary[f"auc kappa {name}"] = None if d is None else d.auc_kappa
        summary[f"auc kappa {name} * vlm_cost"] = None if d is None else d.auc_gated
        if d is not None and d.curve_kappa is not None:
            curves[f"kappa ({name} gate)"] = (d.curve_kappa.fpr, d.curve_kappa.tpr, d.curve_kappa.auc)
    return curves
