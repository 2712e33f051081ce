"""``vlmsafe probe``: a configuration's danger signal on a policy's frames, before any training.

``probe_config(cfg, out)`` builds the env stack, scorer and gate exactly as ``vlmsafe train`` would
for ``cfg`` (``EnvFactory``, the scorer factories, ``build_gate``), rolls a policy (a seeded random
one, or a trained run's, acting as it trained), and writes ``out/probe.json``, ``out/probe.md`` and
``out/probe.png`` (``vlmsafe_wrappers.evaluation.probe``). The multiplier's numbers (eta1, eta2,
tau, d, its optimizer and the epoch length) are the configuration's.

Example:
    >>> from vlmsafe_wrappers.runner.config import TrainConfig
    >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag+conf", scorer="oracle")
    >>> result = probe_config(cfg, "probes/carreach", n_frames=500)  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from vlmsafe_wrappers.runner.rundir import write_json


def _policy(policy: str | os.PathLike, env: Any, seed: int):
    from vlmsafe_wrappers.runner.parts import run_policy

    return run_policy(policy, env, seed)


def build_scored_env(cfg: Any, method: Any, gate_path: str | os.PathLike | None = None, calibrate: bool = False,
                     progress: bool = True, frames_as_scored: bool = False) -> tuple[Any, Any, Any, str]:
    """``cfg``'s single-env stack with its scorer and gate, as training builds them: ``(env, scorer, gate, gate_source)``.

    The stack is ``EnvFactory``'s (every frame rendered and scored: ``frame_every=1``) with
    ``VLMScore`` on top; ``scorer`` is None for the oracle and the surrogate, which the stack binds
    to the env (and for ``scorer: none``: no ``VLMScore``). A surrogate ``cfg`` must be fitted
    (``fit_surrogate_config``). ``gate_path`` / ``calibrate`` / neither: as ``probe_config``.
    ``frames_as_scored`` (what ``vlmsafe record`` stores): ``info["frame"]`` is the (frame_size,
    frame_size) frame the scorer gets, resized by ``RenderFrame`` with OpenCV as a SubprocVecEnv
    training worker does (``defer_resize=False``), and a scorer that reads state gets real renders
    instead of ``PixelFreeFrames``' placeholder (it reads no pixel, so the run is the same step for step).

    Example:
        >>> from vlmsafe_wrappers.runner.config import TrainConfig
        >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="oracle")
        >>> env, scorer, gate, source = build_scored_env(cfg, cfg.get_method())  # doctest: +SKIP
    """
    from vlmsafe_wrappers.runner.surrogate import surrogate_factory_kwargs
    from vlmsafe_wrappers.runner.parts import EnvFactory, build_gate, make_scorer, state_scorer
    from vlmsafe_wrappers.scoring.gate import ConfidenceGate
    from vlmsafe_wrappers.wrappers import VLMScore

    scorer = make_scorer(cfg, method)  # None: the oracle or surrogate, which EnvFactory binds to the env
    if gate_path is not None:
        gate = ConfidenceGate.load(gate_path)
        gate_source = f"the gate in {gate_path}"
    else:
        gate = build_gate(dataclasses.replace(cfg, calibrate=bool(calibrate)), method, scorer, progress=progress) \
            if (method.gate or calibrate) else None
        gate_source = ("calibrated on random-policy frames" if calibrate else "the method's prior") if gate else "none"
    reads_state = scorer is None and cfg.resolved_scorer() != "none"
    surrogate = surrogate_factory_kwargs(cfg)
    factory = EnvFactory(cfg.env, tuple(cfg.train_seeds), cfg.cost_limit, render=True, frame_size=cfg.frame_size,
                         frame_every=1, oracle=reads_state and not frames_as_scored,
                         oracle_gate=None if gate is None else gate.to_dict(), surrogate=surrogate,
                         env_kwargs=tuple(sorted(cfg.env_kwargs.items())), clip_actions=cfg.clip_actions,
                         defer_resize=not frames_as_scored)
    env = factory()
    if scorer is not None:
        env = VLMScore(env, scorer, gate)
    elif reads_state and frames_as_scored:
        env = VLMScore(env, state_scorer(env, surrogate), gate)  # as EnvFactory binds it, on real renders
    return env, scorer, gate, gate_source


def probe_config(cfg: Any, out: str | os.PathLike, policy: str | os.PathLike = "random", n_frames: int = 500,
                 horizon: int = 10, gate_path: str | os.PathLike | None = None, calibrate: bool = False,
                 progress: bool = True):
    """Probe ``cfg``'s danger signal on ``n_frames`` steps of ``policy``; write the probe to ``out``; return it.

    ``gate_path``: a ``ConfidenceGate`` file to weight with; ``calibrate``: calibrate the gate as
    training does (``calibration_frames`` random-policy frames); neither: the method's own gate
    (the prior for a gated method, none otherwise: kappa = 1).
    """
    from vlmsafe_wrappers.evaluation.probe import plot_probe, probe_markdown, probe_signal, roll_for_probe
    from vlmsafe_wrappers.runner.parts import fit_surrogate_config

    cfg = fit_surrogate_config(cfg, progress=progress)  # the surrogate VLM, fitted as training fits it
    method = cfg.get_method()
    if not method.uses_vlm:
        raise ValueError(f"method {cfg.method!r} uses no VLM signal, so there is nothing to probe; give a method "
                         f"that does (e.g. --method vlmppolag+conf) and its --scorer")
    if gate_path is not None and calibrate:
        raise ValueError("give --gate FILE or --calibrate, not both")
    env, _, _, gate_source = build_scored_env(cfg, method, gate_path=gate_path, calibrate=calibrate, progress=progress)
    try:
        act, who = _policy(policy, env, cfg.seed)
        episodes, finished = roll_for_probe(env, act, n_frames, seed=cfg.train_seeds[0], progress=progress)
    finally:
        env.close()
    hyper = method.hyper
    result = probe_signal(episodes, horizon=horizon, tau=float(hyper.get("tau", 0.5)),
                          epoch_steps=int(cfg.steps_per_epoch), eta1=float(hyper.get("eta1", 0.035)),
                          eta2=float(hyper.get("eta2", 0.0)), cost_limit=float(cfg.cost_limit),
                          optimizer=str(hyper.get("lambda_optimizer", "sgd")), finished=finished,
                          vlm_cost_stat=method.vlm_cost_stat)
    if str(policy) == "random" and result.n_cost_events == 0:
        result.sentences.append("a random policy rarely meets hazards: probe a trained run's policy "
                                "(--policy RUN_DIR, e.g. a short `vlmsafe train --method ppolag` run)")
    from vlmsafe_wrappers.runner.scorers import scorer_label

    result.context = {"env": cfg.env, "method": cfg.method, "scorer": scorer_label(cfg.resolved_scorer()), "policy": who,
                      "gate": gate_source}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "probe.json", result.to_dict())
    (out / "probe.md").write_text(probe_markdown(result), encoding="utf-8")
    plot_probe(result, episodes, out / "probe.png")
    np.savez_compressed(out / "probe_steps.npz", **{f"{k}_{i}": v for i, e in enumerate(episodes) for k, v in e.items()})
    return result
