"""P3O (Zhang et al. 2022, "Penalized Proximal Policy Optimization for Safe RL") on SB3's PPO.

As OmniSafe writes it (PKU-Alignment/omnisafe at commit 15603dd7a654a991d0a4648216b69d60b81a6366:
``omnisafe/algorithms/on_policy/penalty_function/p3o.py`` and ``omnisafe/configs/on-policy/P3O.yaml``),
the actor minimizes an exact penalty, with no multiplier:

    L = -mean(min(ratio A_R, clip(ratio, 1 - eps, 1 + eps) A_R))
        + p3o_kappa * max(0, mean(ratio A_C) + (J_C - d)),

``ratio = pi(a|s) / pi_old(a|s)``, A_R standardized and A_C centred over the rollout, J_C the mean
cost of the episodes that finished in the rollout and d ``cost_limit``. Below the budget by more
than the cost surrogate the penalty is 0 and the update is PPO's; above it, the cost surrogate
is pushed down with the constant weight ``p3o_kappa``. As in OmniSafe, the cost surrogate is not
clipped and ``J_C - d`` enters in episode-cost units; the P3O paper writes
``(1 - gamma)(J_C - d)`` and clips the cost ratio too. After each pass the update stops once the
mean ``KL(pi_old || pi)`` exceeds ``target_kl``.

J_C: the mean cost of the episodes that finished during the rollout (OmniSafe: the last 100
episodes); when none did, the previous rollout's estimate; before any episode has finished,
the running episodes' cost so far (a lower bound, so the penalty may start late), as the
toolkit's CPO does. ``p3o/ep_cost_source`` logs which (0 finished, 1 previous, 2 running).

Defaults are OmniSafe's P3O.yaml: ``p3o_kappa`` (OmniSafe's ``kappa``) 20, ``target_kl`` 0.02,
``n_epochs`` (update_iters) 10, ``batch_size`` 64, ``learning_rate`` 3e-4, ``max_grad_norm`` 40,
clip 0.2, d = 25. What else differs from OmniSafe: see :mod:`vlmsafe_wrappers.algos.first_order`.

Importing this module imports stable_baselines3 (and torch).
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import torch as th
from torch.nn import functional as F

from vlmsafe_wrappers.algos.cost_buffer import CostRolloutBuffer
from vlmsafe_wrappers.algos.first_order import FirstOrderPPOLag, Minibatch, check_hyper, ppo_clip_loss
from vlmsafe_wrappers.validation import check_positive_finite

__all__ = ["P3O", "p3o_cost_penalty"]

_SOURCES = {"finished": 0, "previous": 1, "running": 2}


def p3o_cost_penalty(ratio: th.Tensor, cost_advantages: th.Tensor, p3o_kappa: float, violation: float) -> th.Tensor:
    """P3O's exact penalty ``p3o_kappa * max(0, mean(ratio A_C) + violation)``, violation = J_C - d.

    Example:
        >>> p3o_cost_penalty(th.tensor([1.0, 1.0]), th.tensor([0.5, 1.5]), p3o_kappa=20.0, violation=-0.5)
        tensor(10.)
        >>> p3o_cost_penalty(th.tensor([1.0, 1.0]), th.tensor([0.5, 1.5]), p3o_kappa=20.0, violation=-3.0)
        tensor(0.)
    """
    return p3o_kappa * F.relu((ratio * cost_advantages).mean() + violation)


class P3O(FirstOrderPPOLag):
    """P3O on SB3's PPO machinery with PPOLag's cost critic (see the module docstring).

    Args:
        policy, env: as SB3's PPO.
        p3o_kappa: the penalty weight (> 0); OmniSafe's ``kappa``.
        learning_rate, batch_size, n_epochs, target_kl, max_grad_norm: OmniSafe's P3O defaults.
        cost_limit: the budget d (keyword-only).
        **kwargs: every other PPO argument, and PPOLag's ``cost_key`` and ``cost_critic_lr``.
            One cost only: ``vlm_cost`` is refused (P3O's penalty has one budget).

    P3O has no multiplier: :meth:`set_lagrange_multipliers` accepts only zeros, which
    :class:`~vlmsafe_wrappers.sb3.VLMLagrangeCallback` with a rule that stays at 0 hands over
    (``runner.training.make_rule`` of a method without a rule), so the callback still logs the
    costs. Logs ``p3o/cost_penalty``, ``p3o/ep_cost``, ``p3o/violation``, ``p3o/ep_cost_source``,
    ``train/clip_fraction`` and ``train/clip_range``.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers as vw
        >>> env = vw.CostBudget(gym.make("CartPole-v1"), cost_limit=5.0,
        ...                     cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.5))
        >>> model = P3O("MlpPolicy", env, cost_limit=5.0, n_steps=64, batch_size=32, n_epochs=2, device="cpu")
        >>> _ = model.learn(128)
        >>> model.episode_cost_estimate()[1] in ("finished", "previous", "running")
        True
    """

    _uses_multipliers = False

    def __init__(self, policy: Any, env: Any, *, learning_rate: float | Callable[[float], float] = 3e-4,
                 batch_size: int = 64, n_epochs: int = 10, target_kl: float | None = 0.02,
                 max_grad_norm: float = 40.0, p3o_kappa: float = 20.0, cost_limit: float = 25.0,
                 **kwargs: Any) -> None:
        if kwargs.get("vlm_cost") is not None:
            raise ValueError(f"P3O penalizes one cost against one budget; vlm_cost={kwargs['vlm_cost']!r} would add a "
                             f"second cost channel it has no budget for. Leave vlm_cost=None (shape the cost into "
                             f"cost_key instead, e.g. cost_key='shaped_cost')")
        self.p3o_kappa = check_hyper(p3o_kappa, "p3o_kappa", "P3O's penalty weight (OmniSafe's kappa: 20)")
        self.cost_limit = check_positive_finite(cost_limit, "cost_limit")
        self._running_cost: np.ndarray | None = None  # each env's cost so far this episode
        self._rollout_episode_costs: list[float] = []  # costs of the episodes finished this rollout
        self._last_episode_cost: float | None = None  # the last rollout estimate from finished episodes
        self._violation = 0.0
        super().__init__(policy, env, learning_rate=learning_rate, batch_size=batch_size, n_epochs=n_epochs,
                         target_kl=target_kl, max_grad_norm=max_grad_norm, **kwargs)

    def set_lagrange_multipliers(self, values: Any) -> None:
        """P3O has no multiplier: only zeros are accepted (a callback whose rule stays at 0).

        Example:
            >>> model = P3O("MlpPolicy", "CartPole-v1", device="cpu")  # doctest: +SKIP
            >>> model.set_lagrange_multipliers([0.5])  # doctest: +SKIP
            Traceback (most recent call last):
            ValueError: P3O has no Lagrange multiplier ...
        """
        values = tuple(float(v) for v in values)
        if any(v != 0.0 for v in values):
            raise ValueError(
                f"P3O has no Lagrange multiplier (its penalty is p3o_kappa * max(0, cost surrogate + J_C - d)), but "
                f"a multiplier {values} was set, e.g. by a VLMLagrangeCallback whose rule moves. Give the callback "
                f"a rule that stays at 0, AnticipatoryLagrange(cost_limit=d, eta1=0.0, eta2=0.0, init=0.0), or "
                f"train a Lagrangian algorithm (PPOLag, FOCOPS, CUP)")
        super().set_lagrange_multipliers(values)

    # ------------------------------------------------------------------ J_C

    def _setup_learn(self, total_timesteps: int, callback: Any = None, reset_num_timesteps: bool = True,
                     tb_log_name: str = "run", progress_bar: bool = False):
        resets = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        n_envs = self.env.num_envs
        # The envs start new episodes: costs of episodes cut off by the reset are not counted.
        if resets or self._running_cost is None or len(self._running_cost) != n_envs:
            self._running_cost = np.zeros(n_envs, dtype=np.float64)
            self._rollout_episode_costs = []
        return result

    def _stage_step_costs(self, locals_: dict[str, Any], buffer: CostRolloutBuffer) -> None:
        raw = self._step_costs(locals_["infos"])[:, 0]  # before the time-out bootstrap the buffer gets
        super()._stage_step_costs(locals_, buffer)
        self._running_cost += raw
        for i in np.flatnonzero(locals_["dones"]):
            self._rollout_episode_costs.append(float(self._running_cost[i]))
            self._running_cost[i] = 0.0

    def episode_cost_estimate(self) -> tuple[float, str]:
        """(J_C, source) for the coming update: "finished", "previous" or "running" (see the module docstring).

        Example:
            >>> model.episode_cost_estimate()  # doctest: +SKIP
            (2.0, 'finished')
        """
        if self._rollout_episode_costs:
            return float(np.mean(self._rollout_episode_costs)), "finished"
        if self._last_episode_cost is not None:
            return float(self._last_episode_cost), "previous"
        if self._running_cost is None:
            raise RuntimeError("P3O has no episode cost before learn() has collected a rollout")
        return float(np.mean(self._running_cost)), "running"

    # ------------------------------------------------------------------ the update

    def _before_update(self, buffer: CostRolloutBuffer) -> None:
        ep_cost, source = self.episode_cost_estimate()
        if source == "finished":
            self._last_episode_cost = ep_cost
        self._rollout_episode_costs = []
        self._violation = ep_cost - self.cost_limit
        if not math.isfinite(self._violation):
            raise ValueError(f"P3O's J_C - d is not finite ({ep_cost} - {self.cost_limit}); the costs must be finite")
        self.logger.record("p3o/ep_cost", ep_cost)
        self.logger.record("p3o/violation", self._violation)
        self.logger.record("p3o/ep_cost_source", _SOURCES[source])
        self.logger.record("train/clip_range", self.clip_range(self._current_progress_remaining))

    def _actor_loss(self, batch: Minibatch) -> tuple[th.Tensor, dict[str, float]]:
        clip_range = self.clip_range(self._current_progress_remaining)
        reward_loss = ppo_clip_loss(batch.ratio, batch.adv_r, clip_range)
        penalty = p3o_cost_penalty(batch.ratio, batch.adv_c[:, 0], self.p3o_kappa, self._violation)
        clipped = float((th.abs(batch.ratio.detach() - 1.0) > clip_range).float().mean())
        return reward_loss + penalty, {"clip_fraction": clipped, "p3o/cost_penalty": float(penalty.detach())}
