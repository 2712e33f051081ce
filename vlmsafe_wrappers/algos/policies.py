"""Policies for the paper's optimisation settings that SB3's own do not offer.

The paper trains the actor with learning rate 3e-4 and the critic with 1e-3. SB3's
``ActorCriticPolicy`` has one optimizer over all parameters, and its algorithms set every
parameter group's learning rate to the schedule's value before each update, so two groups with
two rates would be flattened back to one. ``CriticLRPolicy`` keeps two groups and scales the
critic group's rate by ``critic_lr_scale`` inside each optimizer step, so SB3's schedule (and a
saved and reloaded optimizer) keeps working.
"""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.policies import ActorCriticPolicy

#: Parameter-name fragments of the value side of an actor-critic (reward and cost critics).
CRITIC_PARAMETER_MARKS = ("value_net", "vf_features_extractor")


def is_critic_parameter(name: str) -> bool:
    """Whether a parameter of an ``ActorCriticPolicy`` belongs to a critic (its value path).

    Example:
        >>> is_critic_parameter("mlp_extractor.value_net.0.weight"), is_critic_parameter("action_net.bias")
        (True, False)
    """
    return any(mark in name for mark in CRITIC_PARAMETER_MARKS)


def _scale_lr(optimizer, args, kwargs) -> None:
    for group in optimizer.param_groups:
        group["_base_lr"] = group["lr"]
        group["lr"] = group["lr"] * group.get("lr_scale", 1.0)


def _restore_lr(optimizer, args, kwargs) -> None:
    for group in optimizer.param_groups:
        group["lr"] = group.pop("_base_lr", group["lr"])


class CriticLRPolicy(ActorCriticPolicy):
    """``MlpPolicy`` with the critic trained at ``critic_lr_scale`` times the actor's learning rate.

    The shared features extractor (parameter-free for flat observations) counts as the actor's.
    ``vlmsafe train --critic-lr`` selects it when the critic's rate differs from the actor's.

    Example:
        >>> from stable_baselines3 import PPO
        >>> model = PPO(CriticLRPolicy, "CartPole-v1", learning_rate=3e-4,
        ...             policy_kwargs={"critic_lr_scale": 1e-3 / 3e-4})  # doctest: +SKIP
        >>> [g["lr_scale"] for g in model.policy.optimizer.param_groups]  # doctest: +SKIP
        [1.0, 3.333...]
    """

    def __init__(self, *args: Any, critic_lr_scale: float = 1.0, **kwargs: Any) -> None:
        if not (isinstance(critic_lr_scale, (int, float)) and critic_lr_scale > 0):
            raise ValueError(f"critic_lr_scale must be a positive number, got {critic_lr_scale!r}")
        # _build (called by the base constructor) reads it.
        self.critic_lr_scale = float(critic_lr_scale)
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["critic_lr_scale"] = self.critic_lr_scale
        return data

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        actor, critic = [], []
        for name, param in self.named_parameters():
            (critic if is_critic_parameter(name) else actor).append(param)
        if not critic:
            raise ValueError("CriticLRPolicy found no critic parameters (names with 'value_net')")
        self.optimizer = self.optimizer_class(
            [{"params": actor, "lr_scale": 1.0}, {"params": critic, "lr_scale": self.critic_lr_scale}],
            lr=lr_schedule(1), **self.optimizer_kwargs)
        self.optimizer.register_step_pre_hook(_scale_lr)
        self.optimizer.register_step_post_hook(_restore_lr)
