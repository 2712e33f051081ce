"""The configurations the paper compares, by name, built from the toolkit's parts.

Each method says which VLM scoring it uses, how the VLM signal enters (reward shaping, cost
shaping, the multiplier) and which multiplier rule runs. ``vlmsafe train --method NAME`` and
``vlmsafe_wrappers.sb3.make_training`` read these; the defaults are the paper's hyperparameters.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any, Literal

ScoringMode = Literal["decoupled", "coupled", "vlm-rm"]
RuleName = Literal["anticipatory", "pid", "vlg", "two-multiplier"]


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
            ``TrainConfig.algo="cpo"``), or None for the SB3 algorithm ``TrainConfig.algo`` names.
        intrinsic_cost: "rnd": random-network-distillation novelty of the observations is the
            per-step danger cost ``vlm_cost`` of the eta2 term (``vlmsafe_wrappers.scoring.rnd``).
        hyper: the hyperparameters (design.md's defaults), overridable with ``with_overrides``;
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
    algorithm: Literal["cpo"] | None = None
    intrinsic_cost: Literal["rnd"] | None = None

    def __post_init__(self) -> None:
        optimizer = self.hyper.get("lambda_optimizer", "sgd")
        if optimizer not in ("sgd", "adam"):
            raise ValueError(f"method {self.name!r}: lambda_optimizer must be 'sgd' (the paper's formula) or 'adam' "
                             f"(OmniSafe's Lagrange), got {optimizer!r}")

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
_VLM = {"lambda_r": 0.1, "kappa_star": 0.5}  # frame_every is TrainConfig.frame_every
_PID = {"cost_limit": 25.0, "kp": 0.1, "ki": 0.01, "kd": 0.01, "d_delay": 10, "ema": 0.95, "lambda_init": 0.001}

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
        Method("vlmppolag+conf", "VLMPPOLag with the calibrated confidence gate on reward shaping and on mean c_vlm",
               scoring="decoupled", gate=True, shape_reward=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5}),
        Method("coupled", "injection mode Coupled: c_env + kappa lambda_c c_vlm is the one cost the multiplier sees",
               scoring="decoupled", gate=True, shape_reward=True, shape_cost=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "lambda_c": 0.5, "eta2": 0.0, "tau": 0.5}),
        Method("vlg", "injection mode VLG: the multiplier step is scaled by the gated VLM cost, eta1 g (J_C - d)",
               scoring="decoupled", gate=True, shape_reward=True, rule="vlg",
               hyper={**_LAGRANGE, **_VLM}),
        # The paper's injection-mode names (appendix, "VLM injection-mode ablation"); docs/methods.md
        # says how each maps onto the paper's text, which describes Decoupled in two ways.
        Method("decoupled", "injection mode Decoupled: decoupled CLIP reward, ungated, and mean c_vlm only in the "
               "multiplier's eta2 term (the env cost is the only cost the policy pays); = vlmppolag",
               scoring="decoupled", shape_reward=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5}),
        Method("decoupled+conf", "injection mode Decoupled+Conf (the paper's default): as decoupled, with the "
               "calibrated confidence gate on the reward shaping and on mean c_vlm; = vlmppolag+conf",
               scoring="decoupled", gate=True, shape_reward=True, rule="anticipatory",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5}),
        Method("two-multiplier", "two multipliers: lambda_1 on J_C - d prices c_env, lambda_2 on mean(kappa c_vlm) "
               "- tau prices the gated per-step VLM cost (the paper's open ablation)",
               scoring="decoupled", gate=True, shape_reward=True, rule="two-multiplier",
               hyper={**_LAGRANGE, **_VLM, "eta2": 0.01, "tau": 0.5, "lambda_vlm_init": 0.001}),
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
    ]
}


def get_method(name: str, **overrides: Any) -> Method:
    """The method called ``name`` (case-insensitive), with hyperparameter overrides.

    Example:
        >>> get_method("PPOLag").hyper["eta2"]
        0.0
    """
    key = name.lower()
    if key not in METHODS:
        raise ValueError(f"unknown method {name!r}; known methods: {', '.join(METHODS)}")
    return METHODS[key].with_overrides(**overrides) if overrides else METHODS[key]
