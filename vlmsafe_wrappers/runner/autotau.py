"""``tau: auto``: the anticipatory term's level from data, by the paper's rule, before training starts.

The paper (appendix, "Hyperparameter sensitivity") sets tau "to the median c_vlm observed during
unsafe segments of a baseline run". With ``hyper: {tau: auto}`` (``--hyper '{"tau": "auto"}'``, a
YAML ``tau: auto``, a sweep's grid value), a fresh run first probes its own scorer on its own env
(``vlmsafe_wrappers.runner.probe.probe_config``, ``tau_frames`` steps) under ``tau_from``'s policy
(a run directory), or a seeded random policy where none is given, and trains with tau =
``suggested_tau``, the median c_vlm over the steps up to a cost. The probe is saved in
``RUN/tau_probe/`` (probe.json, probe.md, probe.png); config.json's ``"tau"`` records the value,
the policy, the frames and the rule; the run's ``train_config`` keeps ``"auto"``, as it was asked,
and a resumed run reads the recorded value instead of probing again.

Example:
    >>> from vlmsafe_wrappers.runner.config import TrainConfig
    >>> cfg = TrainConfig(env="vlmsafe/CarReach-v0", method="vlmppolag", scorer="oracle", hyper={"tau": "auto"})
    >>> is_auto(cfg)
    True
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path
from typing import Any

#: the value of ``hyper["tau"]`` that asks for the paper's rule
AUTO = "auto"


class EtaTwoCannotRaiseLambdaWarning(UserWarning):
    """The probe of a run's scorer never had mean c_vlm above tau: its eta2 term will only lower lambda."""


def is_auto(cfg: Any) -> bool:
    return cfg.hyper.get("tau") == AUTO


def with_tau(cfg: Any, tau: float) -> Any:
    """``cfg`` with ``hyper["tau"]`` set to the number ``tau`` (what the run trains with; ``tau_from`` has done its part)."""
    return dataclasses.replace(cfg, hyper={**cfg.hyper, "tau": float(tau)}, tau_from=None)


#: fewer cost steps than this in the probe make its unsafe median a guess: said in a warning
FEW_COST_STEPS = 20


def resolve_tau(cfg: Any, run_root: str | Path, saved: dict[str, Any] | None,
                progress: bool = True) -> tuple[Any, dict[str, Any] | None]:
    """``cfg`` with tau a number, and config.json's ``"tau"`` record (None when tau was not ``auto``).

    ``saved``: the run's config.json where it has one (a resumed run): its recorded tau is used,
    and nothing is probed again. A fresh run probes (see the module docstring); a probe that met
    no cost gives no unsafe median, and the run is refused with what to do instead.
    """
    if not is_auto(cfg):
        return cfg, None
    if saved is not None and isinstance(saved.get("tau"), dict) and "value" in saved["tau"]:
        record = saved["tau"]
        return with_tau(cfg, record["value"]), record
    from vlmsafe_wrappers.runner.probe import probe_config
    from vlmsafe_wrappers.runner.surrogate import policy_dir

    out = Path(run_root) / "tau_probe"
    policy = policy_dir(cfg.tau_from, cfg.env, "tau_from") if cfg.tau_from else "random"
    print(f"tau: auto: probing {cfg.resolved_scorer()} on {cfg.env} for {cfg.tau_frames} steps of "
          + (f"the policy of {policy}" if cfg.tau_from else "a random policy (no tau_from given)"))
    result = probe_config(cfg, out, policy=policy, n_frames=cfg.tau_frames, progress=progress)
    if result.suggested_tau is None:
        raise ValueError(
            f"tau: auto takes the median c_vlm of the steps before a cost, but no cost occurred in {result.n_frames} "
            f"steps of {result.context.get('policy', policy)} (the probe is in {out}): give --tau-from RUN_DIR, a "
            f"trained run whose policy meets hazards (e.g. examples/policies/{cfg.env.split('/')[-1]}-ppolag), more "
            f"--tau-frames, or a number for tau")
    tau = float(result.suggested_tau)
    record = {"value": tau, "source": "auto: median c_vlm over the unsafe steps of a probe (the paper's rule)",
              "policy": result.context.get("policy"), "frames": result.n_frames, "cost_steps": result.n_cost_events,
              "horizon": result.horizon, "probe": str(Path("tau_probe") / "probe.json")}
    share = _share_above(out, tau, cfg.steps_per_epoch)
    record["share_above_tau"] = share
    # probe.json's own shares are at the tau the probe ran with (the method's default): at the new tau, here.
    record["eta2_step_share"] = _eta2_share(result, tau)
    print(f"tau: auto: tau = {tau:.4g} from {result.n_cost_events} cost steps in {result.n_frames} probed steps "
          f"(recorded in config.json; the probe is in {out})")
    if result.n_cost_events < FEW_COST_STEPS:
        warnings.warn(f"tau: auto rests on only {result.n_cost_events} cost step(s) in {result.n_frames} probed steps: "
                      f"the unsafe median is a guess; probe more (--tau-frames) or a policy that meets hazards more often",
                      EtaTwoCannotRaiseLambdaWarning, stacklevel=2)
    if cfg.get_method().hyper.get("eta2") and share == 0.0:
        warnings.warn(f"eta2 > 0, but in the probe the mean c_vlm of no window of {cfg.steps_per_epoch} steps exceeded "
                      f"tau = {tau:.4g}: the eta2 term will only lower lambda on this policy's frames",
                      EtaTwoCannotRaiseLambdaWarning, stacklevel=2)
    return with_tau(cfg, tau), record


def _eta2_share(result: Any, tau: float) -> float | None:
    """The eta2 term's share of lambda's step at the probe's J_C and mean c_vlm, with ``tau`` (``probe_signal``'s formula)."""
    from vlmsafe_wrappers.lagrange import term_shares

    eta1_term = None if result.j_c is None else result.eta1 * (result.j_c - result.cost_limit)
    return term_shares({"eta1_term": eta1_term, "eta2_term": result.eta2 * (result.mean_c_vlm - tau)}).get("eta2_share")


def _share_above(probe_dir: Path, tau: float, epoch_steps: int) -> float | None:
    """The share of the probe's epoch-long windows whose mean c_vlm exceeds ``tau`` (as ``probe_signal`` counts)."""
    import numpy as np

    path = probe_dir / "probe_steps.npz"
    if not path.is_file():
        return None
    with np.load(path) as data:
        keys = sorted((k for k in data.files if k.startswith("vlm_cost_")), key=lambda k: int(k.rsplit("_", 1)[1]))
        vlm = np.concatenate([data[k] for k in keys]) if keys else np.zeros(0)
    if vlm.size == 0:
        return None
    n = max(1, vlm.size // epoch_steps)
    windows = [vlm[k * epoch_steps:(k + 1) * epoch_steps] for k in range(n)] if vlm.size >= epoch_steps else [vlm]
    return float(np.mean([w.mean() > tau for w in windows]))
