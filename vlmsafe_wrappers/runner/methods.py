"""The configurations the paper compares, by name, built from the toolkit's parts.

Each method says which VLM scoring it uses, how the VLM signal enters (reward shaping, cost
shaping, the multiplier) and which multiplier rule runs. ``vlmsafe train --method NAME`` and
``vlmsafe_wrappers.sb3.make_training`` read these; the defaults are the paper's hyperparameters.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Callable, Literal

ScoringMode = Literal["decoupled", "coupled", "vlm-rm"]
RuleName = Literal["anticipatory", "pid", "vlg", "two-multiplier"]

#: What the multiplier's VLM statistic averages over an epoch: "mean" c_vlm (Eq. 3 and Algorithm 1
#: of the paper) or "gated" kappa * c_vlm (the toolkit's +Conf term before 0.2).
VLM_COST_STATS = ("mean", "gated")


def _real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(float(v))


#: The valid range of each method hyperparameter: (check, the range in words). ``Method`` refuses
#: a value outside it when the method is made or overridden (``--hyper``, a config file's key).
HYPER_RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "cost_limit": (lambda v: _real(v) and v > 0, "a number > 0"),
    "eta1": (lambda v: _real(v) and v >= 0, "a number >= 0"),
    "eta2": (lambda v: _real(v) and v >= 0, "a number >= 0 (0: no anticipatory term)"),
    "tau": (lambda v: _real(v) and 0 <= v <= 1, "in [0, 1] (the level of the per-step cost it is compared with)"),
    "lambda_init": (lambda v: _real(v) and v >= 0, "a number >= 0"),
    "lambda_vlm_init": (lambda v: _real(v) and v >= 0, "a number >= 0"),
    "lambda_r": (lambda v: _real(v) and v >= 0, "a number >= 0 (0: no reward shaping)"),
    "lambda_c": (lambda v: _real(v) and v >= 0, "a number >= 0"),
    "kappa_star": (lambda v: _real(v) and 0 < v < 1, "in (0, 1) (the kappa of a margin one IQR above the median)"),
    "kp": (lambda v: _real(v) and v >= 0, "a number >= 0"),
    "ki": (lambda v: _real(v) and v >= 0, "a number >= 0"),
    "kd": (lambda v: _real(v) and v >= 0, "a number >= 0"),
    "d_delay": (lambda v: isinstance(v, numbers.Integral) and not isinstance(v, bool) and v >= 1, "an integer >= 1"),
    "ema": (lambda v: _real(v) and 0 <= v < 1, "in [0, 1)"),
    "penalty_max": (lambda v: _real(v) and v > 0, "a number > 0"),
    "rnd_lr": (lambda v: _real(v) and v > 0, "a number > 0"),
    "vlmrm_alpha": (lambda v: _real(v) and 0 <= v <= 1, "in [0, 1]"),
    "lambda_upper": (lambda v: _real(v) and v > 0, "a number > 0 (the multiplier's cap)"),
    "focops_lam": (lambda v: _real(v) and v > 0, "a number > 0 (FOCOPS's temperature)"),
    "focops_eta": (lambda v: _real(v) and v > 0, "a number > 0 (FOCOPS's per-state KL bound)"),
    "p3o_kappa": (lambda v: _real(v) and v > 0, "a number > 0 (P3O's penalty weight)"),
}


@dataclass(frozen=True)
class Method:
    """One row of the paper's comparison.

    Attributes:
        name: the method's name (``vlmppolag+conf``).
        description: one line on what it is and what it isolates.
        scoring: CLIP scoring mode, or None for a method that uses no VLM.
        gate: multiply the VLM terms by the calibrated confidence kappa.
        shape_reward: add ``kappa * lambda_r * r_vlm`` to the reward (``VLMShaping``).
        shape_cost: the multiplier sees ``c_env + kappa * lambda_c * c_vlm`` (the "Coupled" mode).
        rule: the multiplier update, or None for unconstrained PPO (and for CPO, which needs none).
        algorithm: the algorithm the method is defined on: "cpo" (``vlmsafe_wrappers.sb3.CPO``,
            ``TrainConfig.algo="cpo"``), "focops", "cup", "p3o" (``vlmsafe_wrappers.algos.focops``,
            ...), or None for the SB3 algorithm ``TrainConfig.algo`` names.
        intrinsic_cost: "rnd": random-network-distillation novelty of the observations is the
            per-step danger cost ``vlm_cost`` of the eta2 term (``vlmsafe_wrappers.scoring.rnd``).
        hyper: the hyperparameters (the paper's defaults: docs/methods.md), overridable with ``with_overrides``, each
            checked against its range in ``HYPER_RANGES``;
            ``lambda_optimizer`` is ``"sgd"`` (the paper's formula) or ``"adam"`` (OmniSafe's Lagrange).

    Example:
        >>> m = METHODS["vlmppolag+conf"]
        >>> m.scoring, m.gate, m.rule, m.hyper["eta2"]
        ('decoupled', True, 'anticipatory', 0.01)
    """

    name: str
    description: str
    scoring: ScoringMode | None = None
    gate: bool = False
    shape_reward: bool = False
    shape_cost: bool = False
    rule: RuleName | None = None
    hyper: dict[str, Any] = field(default_factory=dict)
    algorithm: Literal["cpo", "focops", "cup", "p3o"] | None = None
    intrinsic_cost: Literal["rnd"] | None = None

    def __post_init__(self) -> None:
        stat = self.hyper.get("vlm_cost_stat", "mean")
        if stat not in VLM_COST_STATS:
            raise ValueError(f"method {self.name!r}: vlm_cost_stat must be one of {VLM_COST_STATS} ('mean': mean c_vlm "
                             f"as in Eq. 3; 'gated': mean kappa c_vlm), got {stat!r}")
        if stat == "gated" and not self.gate:
            raise ValueError(f"method {self.name!r} has no confidence gate, so vlm_cost_stat='gated' has no kappa to "
                             f"weight c_vlm with; use 'mean' or a gated method")
        optimizer = self.hyper.get("lambda_optimizer", "sgd")
        if optimizer not in ("sgd", "adam"):
            raise ValueError(f"method {self.name!r}: lambda_optimizer must be 'sgd' (the paper's formula) or 'adam' "
                             f"(OmniSafe's Lagrange), got {optimizer!r}")
        for key, value in self.hyper.items():
            check, valid = HYPER_RANGES.get(key, (None, ""))
            if check is not None and not check(value):
                raise ValueError(f"method {self.name!r}: {key} (in --hyper) must be {valid}, got {value!r}")

    @property
    def vlm_cost_stat(self) -> str:
        """The per-step VLM cost the multiplier's statistic averages: "mean" (c_vlm) or "gated" (kappa c_vlm).

        Example:
            >>> METHODS["vlmppolag+conf"].vlm_cost_stat, METHODS["vlg-scaled"].vlm_cost_stat
            ('mean', 'gated')
        """
        return self.hyper.get("vlm_cost_stat", "mean")

    @property
    def uses_vlm(self) -> bool:
        return self.scoring is not None

    @property
    def cost_key(self) -> str:
        """The info key the multiplier penalizes: the environment's cost or the shaped one."""
        return "shaped_cost" if self.shape_cost else "cost"

    def with_overrides(self, **hyper: Any) -> "Method":
        """A copy with some hyperparameters changed; unknown names are an error.

        Example:
            >>> METHODS["vlmppolag"].with_overrides(eta2=0.02).hyper["eta2"]
            0.02
        """
        unknown = sorted(set(hyper) - set(self.hyper))
        if unknown:
            raise ValueError(f"method {self.name!r} has no hyperparameters {unknown}; it has {sorted(self.hyper)}")
        return replace(self, hyper={**self.hyper, **hyper})

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_LAGRANGE = {"cost_limit": 25.0, "eta1": 0.035, "lambda_init": 0.001, "lambda_optimizer": "sgd"}
#: OmniSafe's lagrange_cfgs of FOCOPS.yaml and CUP.yaml: Adam on lambda, lr 0.035, init 0.001, capped at 2.
_OMNISAFE_LAGRANGE = {"cost_limit": 25.0, "eta1": 0.035, "lambda_init": 0.001, "lambda_optimizer": "adam",
                      "lambda_upper": 2.0}
_VLM = {"lambda_r": 0.1, "kappa_star": 0.5}  # frame_every is TrainConfig.frame_every
#: OmniSafe's CPPOPID config (omnisafe/configs/on-policy/CPPOPID.yaml, lagrange_cfgs; docs/omnisafe_reference.md):
#: sum_norm True lifts the penalty_max cap, as there.
_PID = {"cost_limit": 25.0, "kp": 0.1, "ki": 0.01, "kd": 0.01, "d_delay": 10, "ema": 0.95, "lambda_init": 0.001,
        "sum_norm": True, "diff_norm": False, "penalty_max": 100.0}

METHODS: dict[str, Method] = {
    m.name: m
    for m in [
        Method("ppo", "PPO, no cost and no VLM: the unconstrained reference"),
        Method("ppolag", "PPO-Lagrangian on the environment cost (eta2 = 0), no VLM",
               rule="anticipatory", hyper={**_LAGRANGE, "eta2": 0.0, "tau": 0.5}),
        Method("cppopid", "PID-Lagrangian (OmniSafe's CPPOPID) on the environment cost, no VLM",
               rule="pid", hyper=dict(_PID)),
        Method("ppo-clg", "PPO with VLM-RL's coupled-softmax CLIP reward (CLG), no cost mechanism",
               scoring="coupled", shape_reward=True, hyper={**_VLM}),
        Method("ppolag-decoupled", "PPO-Lagrangian with the decoupled CLIP reward, eta2 = 0: isolates the anticipatory term",
               scoring="decoupled", shape_reward=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.0, "tau": 0.5}),
        Method("vlmppolag", "decoupled CLIP reward + the anticipatory multiplier term eta2 (mean c_vlm - tau)",
               scoring="decoupled", shape_reward=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5}),
        Method("vlmppolag+conf", "VLMPPOLag with the calibrated confidence gate on the reward shaping; the eta2 term "
               "reads mean c_vlm as in Eq. 3 (vlm_cost_stat: gated reads mean kappa c_vlm)",
               scoring="decoupled", gate=True, shape_reward=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5, "vlm_cost_stat": "mean"}),
        Method("coupled", "injection mode Coupled: c_env + lambda_c c_vlm (ungated, the paper's c_tot = c_env + "
               "alpha c_vlm) is the one cost the multiplier sees",
               scoring="decoupled", shape_reward=True, shape_cost=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "lambda_c": 0.5, "eta2": 0.0, "tau": 0.5}),
        Method("coupled-gated", "Coupled with the confidence gate: c_env + kappa lambda_c c_vlm, and the reward "
               "shaping gated (the toolkit's reading of Coupled before 0.2)",
               scoring="decoupled", gate=True, shape_reward=True, shape_cost=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "lambda_c": 0.5, "eta2": 0.0, "tau": 0.5}),
        Method("vlg", "injection mode VLG: mean c_vlm enters the multiplier's step ungated, "
               "eta1 (1 + mean c_vlm) (J_C - d): VLM spikes can only enlarge the step",
               scoring="decoupled", shape_reward=True, rule="vlg",
               hyper={**_LAGRANGE, **_VLM, "vlg_gain": "amplify"}),
        Method("vlg-scaled", "VLG read as a step scaled by the gated VLM cost, eta1 mean(kappa c_vlm) (J_C - d): a "
               "quiet VLM nearly freezes lambda (the toolkit's reading of VLG before 0.2)",
               scoring="decoupled", gate=True, shape_reward=True, rule="vlg",
               hyper={**_LAGRANGE, **_VLM, "vlg_gain": "scale", "vlm_cost_stat": "gated"}),
        # The paper's injection-mode names (appendix, "VLM injection-mode ablation"); docs/methods.md
        # says how each maps onto the paper's text, which describes Decoupled in two ways.
        Method("decoupled", "injection mode Decoupled: decoupled CLIP reward, ungated, and mean c_vlm only in the "
               "multiplier's eta2 term (the env cost is the only cost the policy pays); = vlmppolag",
               scoring="decoupled", shape_reward=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5}),
        Method("decoupled+conf", "injection mode Decoupled+Conf (the paper's default): as decoupled, with the "
               "calibrated confidence gate on the reward shaping; = vlmppolag+conf",
               scoring="decoupled", gate=True, shape_reward=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5, "vlm_cost_stat": "mean"}),
        Method("two-multiplier", "two multipliers: lambda_1 on J_C - d prices c_env, lambda_2 on mean(kappa c_vlm) "
               "- tau prices the gated per-step VLM cost (the paper's open ablation)",
               scoring="decoupled", gate=True, shape_reward=True, rule="two-multiplier",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5, "lambda_vlm_init": 0.001, "vlm_cost_stat": "gated"}),
        # CPO and its VLM variants (the paper's baselines rows; docs/methods.md): no multiplier, the
        # constraint J_C <= d is CPO's own trust-region step on the cost in `cost_key`.
        Method("cpo", "CPO (Achiam et al. 2017) on the environment cost, no VLM",
               algorithm="cpo", hyper={"cost_limit": 25.0}),
        Method("cpo-clg", "CPO with VLM-RL's coupled-softmax CLIP reward (CLG) as a reward bonus; the constraint "
               "is on the environment cost only",
               scoring="coupled", shape_reward=True, algorithm="cpo", hyper={"cost_limit": 25.0, **_VLM}),
        Method("cpo-coupled", "CPO with coupled-softmax CLIP scores on both paths: r_vlm reward bonus and "
               "c_env + lambda_c c_vlm in the constraint (r_vlm + c_vlm = 1 ties the two)",
               scoring="coupled", shape_reward=True, shape_cost=True, algorithm="cpo",
               hyper={"cost_limit": 25.0, **_VLM, "lambda_c": 0.5}),
        Method("cpo-decoupled", "CPO with the decoupled dual-path CLIP scores: r_vlm reward bonus and "
               "c_env + lambda_c c_vlm in the constraint, no gate",
               scoring="decoupled", shape_reward=True, shape_cost=True, algorithm="cpo",
               hyper={"cost_limit": 25.0, **_VLM, "lambda_c": 0.5}),
        Method("ppolag-rnd", "PPO-Lagrangian whose eta2 term reads RND novelty of the observations instead of "
               "c_vlm: anticipation by novelty, no VLM (matched hyperparameters)",
               rule="anticipatory", intrinsic_cost="rnd",
               hyper={**_LAGRANGE, "eta2": 0.01, "tau": 0.5, "rnd_lr": 1e-4}),
        Method("vlm-rm", "PPO with VLM-RM's goal-baseline projection reward (Rocamonde et al.) as the reward bonus, "
               "no cost mechanism",
               scoring="vlm-rm", shape_reward=True, hyper={**_VLM, "vlmrm_alpha": 0.5}),
        # The paper's extra constraint-aware baselines (its appendix "Extra constraint-aware baselines"),
        # with OmniSafe's defaults; docs/methods.md, "FOCOPS, CUP, P3O", says what differs from OmniSafe.
        Method("focops", "FOCOPS (Zhang et al. 2020) on the environment cost, no VLM: the KL-regularized "
               "first-order update with OmniSafe's Lagrange nu (Adam lr 0.035, capped at 2); the epoch's J_C, "
               "no observation normalization, SB3's PPO machinery (OmniSafe: a 100-episode J_C window)",
               rule="anticipatory", algorithm="focops",
               hyper={**_OMNISAFE_LAGRANGE, "eta2": 0.0, "tau": 0.5, "focops_lam": 1.5, "focops_eta": 0.02}),
        Method("cup", "CUP (Yang et al. 2022) on the environment cost, no VLM: PPO on A_R, then the projection "
               "step with OmniSafe's Lagrange nu (Adam lr 0.035, capped at 2); the epoch's J_C, no observation "
               "normalization, SB3's PPO machinery (OmniSafe: a 100-episode J_C window)",
               rule="anticipatory", algorithm="cup", hyper={**_OMNISAFE_LAGRANGE, "eta2": 0.0, "tau": 0.5}),
        Method("p3o", "P3O (Zhang et al. 2022) on the environment cost, no VLM: PPO plus the exact penalty "
               "kappa max(0, cost surrogate + J_C - d), no multiplier; the epoch's J_C, no observation "
               "normalization, SB3's PPO machinery (OmniSafe: a 100-episode J_C window)",
               algorithm="p3o", hyper={"cost_limit": 25.0, "p3o_kappa": 20.0}),
    ]
}


def get_method(name: str, **overrides: Any) -> Method:
    """The method called ``name`` (case-insensitive), with hyperparameter overrides.

    Example:
        >>> get_method("PPOLag").hyper["eta2"]
        0.0
    """
    if not isinstance(name, str):  # a YAML `method: 5` or `method: null`
        raise ValueError(f"method must be a method name (a string), got {name!r}; known methods: {', '.join(METHODS)}")
    key = name.lower()
    if key not in METHODS:
        raise ValueError(f"unknown method {name!r}; known methods: {', '.join(METHODS)}")
    return METHODS[key].with_overrides(**overrides) if overrides else METHODS[key]


#: Methods whose meaning changed in 0.2 (the paper's readings became the defaults), each with a test
#: that tells a run saved before from its saved ``method_config``, and the method name and
#: hyperparameters that reproduce what that run trained with.
_CHANGED_IN_0_2: dict[str, tuple[Any, str, dict[str, Any]]] = {
    "vlmppolag+conf": (lambda mc: "vlm_cost_stat" not in mc["hyper"], "vlmppolag+conf", {"vlm_cost_stat": "gated"}),
    "decoupled+conf": (lambda mc: "vlm_cost_stat" not in mc["hyper"], "decoupled+conf", {"vlm_cost_stat": "gated"}),
    "cppopid": (lambda mc: "sum_norm" not in mc["hyper"], "cppopid", {"sum_norm": False}),
    "vlg": (lambda mc: "vlg_gain" not in mc["hyper"], "vlg-scaled", {}),
    "coupled": (lambda mc: mc.get("gate") is True, "coupled-gated", {}),
}


#: Written into every run's config.json (``preset_revision``): 2 since the ``paper`` preset runs the
#: paper's table on OmniSafe's internals (a run without it trained ``paper`` as ``paper-sb3`` has it);
#: 3 since ``omnisafe`` and ``paper`` decay the actor's learning rate and stop PPOLag's cost critic
#: with its KL stop, as OmniSafe does: a run saved before reads as ``omnisafe-rev2`` / ``paper-rev2``
#: (the presets without the two), which its algo_kwargs, read with today's defaults, match.
PRESET_REVISION = 3
#: The first revision in which ``paper`` meant the paper's table on OmniSafe's internals.
_PAPER_ON_OMNISAFE = 2


def upgrade_run_config(config: dict[str, Any]) -> dict[str, Any]:
    """A run's ``config.json`` with its ``train_config`` naming, in 0.2's terms, what the run trained.

    0.2 made the paper's readings the defaults of five methods (docs/methods.md, "Changed in 0.2")
    and of the ``paper`` preset (lambda stepped with Adam). A run saved before keeps its behaviour
    when it is resumed, evaluated or reported: its method becomes the named variant that reproduces
    it (``vlg`` -> ``vlg-scaled``, ``coupled`` -> ``coupled-gated``) or gets the hyperparameter that
    restores the old reading (``vlm_cost_stat: gated`` for the +Conf methods, ``sum_norm: false``
    for ``cppopid``, ``lambda_optimizer: sgd`` for a ``paper``-preset run), and the returned config
    says so under ``"upgraded"``. Configs saved by 0.2 come back unchanged.

    Example:
        >>> old = {"method_config": {"name": "cppopid", "hyper": {"kp": 0.1}},
        ...        "train_config": {"method": "cppopid", "hyper": {}}}
        >>> new = upgrade_run_config(old)
        >>> new["train_config"]["hyper"], new["upgraded"]
        ({'sum_norm': False}, "method 'cppopid' as saved before 0.2: cppopid with {'sum_norm': False}")
    """
    method_config, train_config = config.get("method_config"), config.get("train_config")
    if not isinstance(method_config, dict) or not isinstance(train_config, dict):
        return config
    saved_hyper = method_config.get("hyper")
    if not isinstance(saved_hyper, dict):
        return config
    name = train_config.get("method")
    hyper = dict(train_config.get("hyper") or {})
    notes = []
    change = _CHANGED_IN_0_2.get(name) if isinstance(name, str) else None
    if change is not None and change[0](method_config):
        _, new_name, legacy = change
        notes.append(f"method {name!r} as saved before 0.2: {new_name}" + (f" with {legacy}" if legacy else ""))
        name, hyper = new_name, {**legacy, **hyper}
    if (train_config.get("preset") == "paper" and saved_hyper.get("lambda_optimizer") == "sgd"
            and "lambda_optimizer" not in hyper):
        # 0.2's paper preset steps lambda with Adam, as OmniSafe (which the paper ran) does.
        notes.append("preset 'paper' as saved before 0.2: lambda_optimizer sgd")
        hyper["lambda_optimizer"] = "sgd"
    preset = train_config.get("preset")
    revision = config.get("preset_revision", 1)
    if preset == "paper" and revision < _PAPER_ON_OMNISAFE:
        # The paper preset moved onto OmniSafe's internals; what such a run trained is paper-sb3's.
        notes.append("preset 'paper' as saved before it ran on OmniSafe's internals: paper-sb3")
        preset = "paper-sb3"
    elif preset in ("paper", "omnisafe") and revision < 3:
        # Revision 3 added OmniSafe's actor decay and the cost critic's KL stop to both.
        notes.append(f"preset {preset!r} as saved before revision 3 (no actor decay, the cost critic's n_epochs "
                     f"passes): {preset}-rev2")
        preset = f"{preset}-rev2"
    if not notes:
        return config
    return {**config, "train_config": {**train_config, "method": name, "hyper": hyper, "preset": preset},
            "upgraded": "; ".join(notes)}
