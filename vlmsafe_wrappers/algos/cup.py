"""CUP (Yang et al. 2022, "Constrained Update Projection Approach to Safe Policy Optimization") on SB3's PPO.

As OmniSafe writes it (PKU-Alignment/omnisafe at commit 15603dd7a654a991d0a4648216b69d60b81a6366:
``omnisafe/algorithms/on_policy/first_order/cup.py`` and ``omnisafe/configs/on-policy/CUP.yaml``),
each update has two stages:

1. **Policy improvement**: PPO's clipped surrogate on the reward advantage alone,
   ``-mean(min(ratio A_R, clip(ratio, 1 - eps, 1 + eps) A_R))`` (OmniSafe's CUP subclasses its
   PPO, whose surrogate is A_R: the multiplier does not enter this stage), with both critics
   trained in the same minibatch steps, for up to ``n_epochs`` passes with the KL early stop of
   :mod:`vlmsafe_wrappers.algos.first_order`.
2. **Projection**: starting from the improved policy pi_half (frozen), up to ``n_epochs`` more
   passes on

       L = mean_i [ nu * (1 - gamma * gae_lambda) / (1 - gamma) * ratio_i A_C,i + KL(pi || pi_half)[s_i] ],

   ``ratio = pi(a|s) / pi_behaviour(a|s)`` (the rollout's own log-probabilities, as OmniSafe's
   ``data['logp']``), A_C the centred cost advantage, the KL per state summed over the action
   dimensions; each pass ends with the early stop on the mean ``KL(pi_half || pi)`` above
   ``target_kl``. Only the actor learns here; there is no entropy term. The factor
   ``(1 - gamma lambda) / (1 - gamma)`` is OmniSafe's with its ``lam`` (the reward's GAE lambda;
   SB3 has one ``gae_lambda`` for both).

**The multiplier nu** is OmniSafe's ``Lagrange`` (Adam, lr 0.035, on ``-nu (J_C - d)``, nu_0 = 0.001,
clamped to [0, 2]) as the toolkit's rule :func:`~vlmsafe_wrappers.algos.first_order.omnisafe_lagrange`,
run by :class:`~vlmsafe_wrappers.sb3.VLMLagrangeCallback` at each rollout's end, before ``train()``
(OmniSafe's order); :attr:`lagrange_multipliers` holds it (see :mod:`vlmsafe_wrappers.algos.focops`
for why the callback runs it). With two cost channels the projection weighs ``sum_k nu_k A_Ck``.

Defaults are OmniSafe's CUP.yaml: ``target_kl`` 0.01, ``n_epochs`` (update_iters) 40 for each
stage, ``batch_size`` 64, ``learning_rate`` 3e-4, ``max_grad_norm`` 40, clip 0.2, gamma 0.99, GAE
lambda 0.95. What else differs from OmniSafe: see :mod:`vlmsafe_wrappers.algos.first_order`.

Importing this module imports stable_baselines3 (and torch).
"""

from __future__ import annotations

import copy
from typing import Any, Callable

import numpy as np
import torch as th

from vlmsafe_wrappers.algos.cost_buffer import CostRolloutBuffer
from vlmsafe_wrappers.algos.first_order import FirstOrderPPOLag, Minibatch, _AdvantageStats, ppo_clip_loss

__all__ = ["CUP", "cup_cost_coefficient", "cup_projection_loss"]


def cup_cost_coefficient(gamma: float, gae_lambda: float) -> float:
    """CUP's ``(1 - gamma * gae_lambda) / (1 - gamma)``; gamma must be < 1.

    Example:
        >>> round(cup_cost_coefficient(0.99, 0.95), 6)
        5.95
    """
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"CUP's cost coefficient (1 - gamma lambda) / (1 - gamma) needs gamma in [0, 1), got "
                         f"gamma={gamma!r}; use a discount below 1 (OmniSafe: 0.99)")
    if not 0.0 <= gae_lambda <= 1.0:
        raise ValueError(f"gae_lambda must lie in [0, 1], got {gae_lambda!r}")
    return (1.0 - gamma * gae_lambda) / (1.0 - gamma)


def cup_projection_loss(ratio: th.Tensor, kl: th.Tensor, cost_advantages: th.Tensor, lambdas: th.Tensor,
                        coefficient: float) -> th.Tensor:
    """CUP's projection loss ``mean(coefficient * ratio * sum_k lambda_k A_Ck + kl)``.

    ``cost_advantages`` is (batch, n_costs), ``lambdas`` (n_costs,), ``kl`` the per-state
    ``KL(pi || pi_half)``; ``coefficient`` is :func:`cup_cost_coefficient`.

    Example:
        >>> cup_projection_loss(th.tensor([1.0, 2.0]), th.tensor([0.0, 0.1]), th.tensor([[1.0], [-1.0]]),
        ...                     th.tensor([0.5]), coefficient=2.0)   # (1 + (-2 + 0.1)) / 2
        tensor(-0.4500)
    """
    return (coefficient * ratio * (cost_advantages @ lambdas) + kl).mean()


class CUP(FirstOrderPPOLag):
    """CUP on SB3's PPO machinery with PPOLag's cost critic (see the module docstring).

    Args:
        policy, env: as SB3's PPO.
        learning_rate, batch_size, n_epochs, target_kl, max_grad_norm: OmniSafe's CUP defaults;
            ``n_epochs`` and ``target_kl`` apply to each of the two stages.
        gamma: the discount, < 1 (CUP's cost coefficient divides by 1 - gamma).
        **kwargs: every other PPO argument, and PPOLag's ``cost_key``, ``vlm_cost``, ``cost_critic_lr``.

    Logs ``train/clip_fraction`` and ``train/clip_range`` of the first stage, and
    ``cup/projection_loss``, ``cup/projection_epochs``, ``cup/projection_kl`` and
    ``cup/cost_coefficient`` of the second.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers as vw
        >>> from vlmsafe_wrappers.algos.first_order import omnisafe_lagrange
        >>> from vlmsafe_wrappers.sb3 import VLMLagrangeCallback
        >>> env = vw.CostBudget(gym.make("CartPole-v1"), cost_limit=5.0,
        ...                     cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.5))
        >>> model = CUP("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=2, device="cpu")
        >>> _ = model.learn(128, callback=VLMLagrangeCallback(rule=omnisafe_lagrange(cost_limit=5.0)))
        >>> model.logger.name_to_value["cup/projection_epochs"] >= 1
        True
    """

    def __init__(self, policy: Any, env: Any, *, learning_rate: float | Callable[[float], float] = 3e-4,
                 batch_size: int = 64, n_epochs: int = 40, target_kl: float | None = 0.01,
                 max_grad_norm: float = 40.0, gamma: float = 0.99, **kwargs: Any) -> None:
        gae_lambda = kwargs.get("gae_lambda", 0.95)
        self.cost_coefficient = cup_cost_coefficient(gamma, gae_lambda)
        super().__init__(policy, env, learning_rate=learning_rate, batch_size=batch_size, n_epochs=n_epochs,
                         target_kl=target_kl, max_grad_norm=max_grad_norm, gamma=gamma, **kwargs)

    def _actor_loss(self, batch: Minibatch) -> tuple[th.Tensor, dict[str, float]]:
        clip_range = self.clip_range(self._current_progress_remaining)
        clipped = float((th.abs(batch.ratio.detach() - 1.0) > clip_range).float().mean())
        return ppo_clip_loss(batch.ratio, batch.adv_r, clip_range), {"clip_fraction": clipped}

    def _projection_loss(self, batch: Minibatch) -> tuple[th.Tensor, dict[str, float]]:
        return cup_projection_loss(batch.ratio, batch.kl, batch.adv_c, self._lambdas(), self.cost_coefficient), {}

    def _after_main_loop(self, buffer: CostRolloutBuffer, stats: _AdvantageStats) -> None:
        half = copy.deepcopy(self.policy)  # pi_half, the improved policy the projection stays close to
        passes, kl_value, logs = self._run_epochs(buffer, stats, half, self._projection_loss, needs_kl=True,
                                                  main=False)
        self.logger.record("cup/projection_loss", float(np.mean(logs["actor_loss"])))
        self.logger.record("cup/projection_epochs", passes)
        self.logger.record("cup/projection_kl", kl_value)
        self.logger.record("cup/cost_coefficient", self.cost_coefficient)
        self.logger.record("train/clip_range", self.clip_range(self._current_progress_remaining))
