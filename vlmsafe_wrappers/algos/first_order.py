"""What FOCOPS, CUP and P3O share: PPOLag's cost critic and buffer, and OmniSafe's update loop.

OmniSafe runs its first-order safe algorithms in one loop (PKU-Alignment/omnisafe at commit
15603dd7a654a991d0a4648216b69d60b81a6366: ``omnisafe/algorithms/on_policy/base/policy_gradient.py``,
``PolicyGradient._update``, and ``omnisafe/common/buffer/onpolicy_buffer.py``, ``OnPolicyBuffer.get``).
:class:`FirstOrderPPOLag` writes that loop on SB3's PPO machinery, on top of
:class:`~vlmsafe_wrappers.algos.ppolag.PPOLag` (its cost critic, its
:class:`~vlmsafe_wrappers.algos.cost_buffer.CostRolloutBuffer` with GAE cost advantages, and its
multipliers, which :class:`~vlmsafe_wrappers.sb3.VLMLagrangeCallback` sets each rollout):

- **advantages standardized over the whole rollout** (OmniSafe's buffer ``get``): A_R to zero mean
  and unit population std (``(A_R - mean) / (std + 1e-8)``), each cost channel's A_C centred (mean
  removed, not scaled); with ``normalize_advantage=False`` neither. PPOLag standardizes per
  minibatch, so that lambda = 0 is SB3's PPO update exactly; these algorithms have no SB3
  counterpart to match and follow OmniSafe.
- ``n_epochs`` passes over shuffled minibatches of ``batch_size``. Per minibatch, one step of SB3's
  policy optimizer on ``actor loss + ent_coef * entropy loss + vf_coef * value loss`` (the actor and
  the reward critic share SB3's optimizer; gradients clipped at ``max_grad_norm``), then one step
  of the cost critic on the MSE to the cost returns (OmniSafe interleaves its critics' steps with
  the actor's in the same way).
- **KL early stop after each pass**: the exact mean ``KL(pi_old || pi)`` over the rollout's
  observations (summed over action dimensions); above ``target_kl`` the loop ends (OmniSafe's
  ``kl_early_stop``; ``target_kl=None`` never stops). SB3's PPO instead stops inside a pass when an
  approximate KL exceeds ``1.5 * target_kl``.

The subclasses write the actor loss (:meth:`FirstOrderPPOLag._actor_loss`), and CUP a second stage.
The loss formulas are plain functions here and in each algorithm's module, so that tests can hold
them to their formulas on fixed tensors.

What differs from OmniSafe in all three (docs/methods.md, "FOCOPS, CUP, P3O"): no observation
normalization (OmniSafe's ``obs_normalize``), no L2 penalty on the critics (``critic_norm_coef``),
a constant learning rate unless ``actor_lr_decay="linear"`` (OmniSafe's linear decay of the actor's; the
``omnisafe`` and ``paper`` presets set it) or a schedule is given,
SB3's orthogonal initialization (OmniSafe: kaiming uniform), one optimizer for the actor and the
reward critic (SB3's; OmniSafe has one each), the epoch is the toolkit's ``n_steps`` (OmniSafe:
20000 steps), and J_C is the mean cost of the episodes that finished in the rollout (OmniSafe: of
the last 100 episodes, its logger's window).

Importing this module imports stable_baselines3 (and torch).
"""

from __future__ import annotations

import copy
import warnings
from collections import defaultdict
from typing import Any, Callable, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.distributions import Distribution, kl_divergence
from stable_baselines3.common.utils import explained_variance, update_learning_rate
from torch.nn import functional as F

from vlmsafe_wrappers.algos.cost_buffer import CostRolloutBuffer, CostRolloutBufferSamples
from vlmsafe_wrappers.algos.ppolag import NoMultiplierWarning, PPOLag
from vlmsafe_wrappers.lagrange import AnticipatoryLagrange
from vlmsafe_wrappers.validation import check_positive_finite

__all__ = ["FirstOrderPPOLag", "Minibatch", "lagrangian_advantages", "omnisafe_lagrange", "per_sample_kl",
           "ppo_clip_loss", "check_hyper"]

#: OmniSafe's ``lagrange_cfgs`` of FOCOPS.yaml and CUP.yaml (the same in both).
OMNISAFE_LAGRANGE = {"eta1": 0.035, "init": 0.001, "upper": 2.0, "optimizer": "adam"}

_KL_CHUNK = 4096  # observations per forward pass of the rollout-wide KL


def omnisafe_lagrange(cost_limit: float = 25.0) -> AnticipatoryLagrange:
    """OmniSafe's ``Lagrange`` of FOCOPS and CUP as a toolkit rule: Adam (lr 0.035) on ``-lambda (J_C - d)``.

    lambda_0 = 0.001, clamped to [0, 2] (``lagrangian_upper_bound``), no VLM term (eta2 = 0). Give
    it to :class:`~vlmsafe_wrappers.sb3.VLMLagrangeCallback`, which updates it at each rollout's
    end and hands the value to the algorithm before its update, as OmniSafe orders the two.

    Example:
        >>> rule = omnisafe_lagrange(cost_limit=25.0)
        >>> round(rule.update(35.0), 6)   # Adam's first step moves by lr: 0.001 + 0.035
        0.036
        >>> rule.upper
        2.0
    """
    return AnticipatoryLagrange(cost_limit=cost_limit, eta2=0.0, tau=0.5, **OMNISAFE_LAGRANGE)


def per_sample_kl(p: Distribution, q: Distribution) -> th.Tensor:
    """``KL(p || q)`` of each sample, summed over the action dimensions: shape (batch,).

    Example:
        >>> from stable_baselines3.common.distributions import DiagGaussianDistribution
        >>> p = DiagGaussianDistribution(2).proba_distribution(th.zeros(3, 2), th.zeros(2))
        >>> q = DiagGaussianDistribution(2).proba_distribution(th.ones(3, 2), th.zeros(2))
        >>> per_sample_kl(p, q)       # two dimensions of (0 - 1)^2 / 2
        tensor([1., 1., 1.])
    """
    kl = kl_divergence(p, q)
    return kl.sum(dim=-1) if kl.dim() > 1 else kl


def ppo_clip_loss(ratio: th.Tensor, advantages: th.Tensor, clip_range: float) -> th.Tensor:
    """PPO's clipped surrogate, as a loss: ``-mean(min(ratio A, clip(ratio, 1 - eps, 1 + eps) A))``.

    Example:
        >>> ppo_clip_loss(th.tensor([1.5, 0.5]), th.tensor([1.0, 1.0]), clip_range=0.2)   # -(1.2 + 0.5) / 2
        tensor(-0.8500)
    """
    clipped = th.clamp(ratio, 1.0 - clip_range, 1.0 + clip_range)
    return -th.min(ratio * advantages, clipped * advantages).mean()


def lagrangian_advantages(adv_r: th.Tensor, adv_c: th.Tensor, lambdas: th.Tensor) -> th.Tensor:
    """OmniSafe's Lagrangian mix ``(A_R - sum_k lambda_k A_Ck) / (1 + sum_k lambda_k)``; adv_c is (batch, n_costs).

    Example:
        >>> lagrangian_advantages(th.tensor([1.0]), th.tensor([[2.0]]), th.tensor([0.5]))   # (1 - 1) / 1.5
        tensor([0.])
    """
    return (adv_r - adv_c @ lambdas) / (1.0 + lambdas.sum())


class Minibatch(NamedTuple):
    """What an actor loss sees of one minibatch.

    ``ratio`` is ``pi(a|s) / pi_behaviour(a|s)`` (with gradient); ``adv_r`` (batch,) and ``adv_c``
    (batch, n_costs) are the rollout-standardized advantages; ``kl`` is ``KL(pi || pi_ref)`` per
    sample against the loop's reference policy (with gradient), None when the loss needs none.
    """

    ratio: th.Tensor
    adv_r: th.Tensor
    adv_c: th.Tensor
    kl: th.Tensor | None


class _AdvantageStats(NamedTuple):
    reward_mean: float
    reward_std: float
    cost_mean: np.ndarray  # (n_costs,)


class FirstOrderPPOLag(PPOLag):
    """PPOLag with OmniSafe's update loop (see the module docstring); subclasses write the actor loss.

    Takes PPOLag's arguments (every PPO argument, ``cost_key``, ``vlm_cost``, ``cost_critic_lr``,
    ``actor_lr_decay``; ``cost_critic_passes`` is "policy" only: both critics train inside its passes);
    ``target_kl`` is the threshold of the rollout-wide exact KL checked after each pass (None: no
    early stop). Logs ``train/kl`` (the last pass's KL), ``train/stop_epoch`` (passes run), the
    actor, value and cost-value losses, and what the subclass adds.

    Example:
        >>> from vlmsafe_wrappers.algos.focops import FOCOPS
        >>> issubclass(FOCOPS, FirstOrderPPOLag)
        True
    """

    #: Whether the actor loss needs ``KL(pi || pi_old)`` per sample (a second forward pass per minibatch).
    _needs_kl = False
    #: Whether the update reads ``lagrange_multipliers`` (FOCOPS, CUP; not P3O).
    _uses_multipliers = True
    _critics_train_in_policy_passes = True

    def __init__(self, policy: Any, env: Any, *args: Any, cost_critic_passes: str = "policy", **kwargs: Any) -> None:
        target_kl = kwargs.get("target_kl")
        if target_kl is not None:
            check_hyper(target_kl, "target_kl", "the bound of the rollout-wide KL that ends the update early "
                        "(None: no early stop)")
        super().__init__(policy, env, *args, cost_critic_passes=cost_critic_passes, **kwargs)

    # ------------------------------------------------------------------ the pieces of a pass

    def _advantage_stats(self, buffer: CostRolloutBuffer) -> _AdvantageStats:
        adv_r = np.asarray(buffer.advantages, dtype=np.float64).reshape(-1)
        adv_c = np.asarray(buffer.cost_advantages, dtype=np.float64).reshape(-1, buffer.n_costs)
        return _AdvantageStats(float(adv_r.mean()), float(adv_r.std()), adv_c.mean(axis=0))

    def _standardized(self, data: CostRolloutBufferSamples, stats: _AdvantageStats) -> tuple[th.Tensor, th.Tensor]:
        adv_r, adv_c = data.advantages, data.cost_advantages
        if not self.normalize_advantage:
            return adv_r, adv_c
        cost_mean = th.as_tensor(stats.cost_mean, dtype=adv_c.dtype, device=adv_c.device)
        return (adv_r - stats.reward_mean) / (stats.reward_std + 1e-8), adv_c - cost_mean

    def _lambdas(self) -> th.Tensor:
        return th.as_tensor(self.lagrange_multipliers, dtype=th.float32, device=self.device)

    def _actions(self, data: CostRolloutBufferSamples) -> th.Tensor:
        if isinstance(self.action_space, spaces.Discrete):
            return data.actions.long().flatten()
        return data.actions

    def _rollout_kl(self, reference: Any, buffer: CostRolloutBuffer) -> float:
        """Mean ``KL(pi_reference || pi)`` over every observation of the (flattened) rollout."""
        total, n = 0.0, len(buffer.observations)
        with th.no_grad():
            for start in range(0, n, _KL_CHUNK):
                obs = buffer.to_torch(buffer.observations[start : start + _KL_CHUNK])
                kl = per_sample_kl(reference.get_distribution(obs), self.policy.get_distribution(obs))
                total += float(kl.sum())
        return total / n

    def _actor_loss(self, batch: Minibatch) -> tuple[th.Tensor, dict[str, float]]:
        """The actor's loss on one minibatch and what to log of it (means over the update)."""
        raise NotImplementedError

    def _run_epochs(self, buffer: CostRolloutBuffer, stats: _AdvantageStats, reference: Any,
                    actor_loss: Callable[[Minibatch], tuple[th.Tensor, dict[str, float]]], needs_kl: bool,
                    main: bool) -> tuple[int, float, dict[str, list[float]]]:
        """Up to ``n_epochs`` passes; ``main`` also trains both critics and adds the entropy bonus.

        ``reference`` is the policy the KL terms and the early stop compare against (frozen).
        Returns (passes run, the last pass's rollout KL, logged values).
        """
        logs: dict[str, list[float]] = defaultdict(list)
        passes, kl_value = 0, 0.0
        # Walked once, not per minibatch (parameters() visits every submodule each time).
        policy_parameters = list(self.policy.parameters())
        cost_parameters = list(self.cost_critic.parameters())
        if main:
            self.cost_critic.train()
        for _ in range(self.n_epochs):
            for data in buffer.get(self.batch_size):
                obs = data.observations
                adv_r, adv_c = self._standardized(data, stats)
                distribution = self.policy.get_distribution(obs)
                log_prob = distribution.log_prob(self._actions(data))
                ratio = th.exp(log_prob - data.old_log_prob)
                kl = None
                if needs_kl:
                    with th.no_grad():
                        reference_distribution = reference.get_distribution(obs)
                    kl = per_sample_kl(distribution, reference_distribution)
                loss, info = actor_loss(Minibatch(ratio, adv_r, adv_c, kl))
                logs["actor_loss"].append(float(loss.detach()))
                for key, value in info.items():
                    logs[key].append(value)
                if main:
                    entropy = distribution.entropy()
                    # SB3's estimate where a distribution has no closed-form entropy.
                    entropy_loss = -th.mean(-log_prob) if entropy is None else -th.mean(entropy)
                    values = self.policy.predict_values(obs).flatten()
                    if self.clip_range_vf is not None:
                        clip_vf = self.clip_range_vf(self._current_progress_remaining)
                        values = data.old_values + th.clamp(values - data.old_values, -clip_vf, clip_vf)
                    value_loss = F.mse_loss(data.returns, values)
                    loss = loss + self.ent_coef * entropy_loss + self.vf_coef * value_loss
                    logs["entropy_loss"].append(float(entropy_loss.detach()))
                    logs["value_loss"].append(float(value_loss.detach()))
                self.policy.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                th.nn.utils.clip_grad_norm_(policy_parameters, self.max_grad_norm)
                self.policy.optimizer.step()
                if main:
                    cost_loss = F.mse_loss(self.cost_critic(obs), data.cost_returns)
                    self.cost_critic_optimizer.zero_grad(set_to_none=True)
                    cost_loss.backward()
                    th.nn.utils.clip_grad_norm_(cost_parameters, self.max_grad_norm)
                    self.cost_critic_optimizer.step()
                    logs["cost_value_loss"].append(float(cost_loss.detach()))
            passes += 1
            if main:
                self._n_updates += 1
            kl_value = self._rollout_kl(reference, buffer)
            if self.target_kl is not None and kl_value > self.target_kl:
                break
        if main:
            self.cost_critic.eval()
        return passes, kl_value, logs

    # ------------------------------------------------------------------ the update

    def train(self) -> None:
        """OmniSafe's loop on this algorithm's actor loss (see the module docstring)."""
        if self._uses_multipliers:
            self._warn_if_no_multipliers()
        buffer: CostRolloutBuffer = self.rollout_buffer  # type: ignore[assignment]
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        self._decay_actor_lr()
        cost_lr = self._cost_lr(self._current_progress_remaining)
        update_learning_rate(self.cost_critic_optimizer, cost_lr)
        self._before_update(buffer)
        stats = self._advantage_stats(buffer)
        reference = copy.deepcopy(self.policy)  # pi_old: the behaviour policy, frozen for the KL terms
        passes, kl_value, logs = self._run_epochs(buffer, stats, reference, self._actor_loss, self._needs_kl, main=True)
        self._after_main_loop(buffer, stats)

        record = self.logger.record
        for key in ("entropy_loss", "value_loss", "cost_value_loss"):
            record(f"train/{key}", float(np.mean(logs.pop(key))))
        record("train/policy_gradient_loss", float(np.mean(logs.pop("actor_loss"))))
        for key, values in logs.items():  # the subclass's own keys: "name" -> train/name, "ns/name" as given
            record(key if "/" in key else f"train/{key}", float(np.mean(values)))
        record("train/kl", kl_value)
        record("train/stop_epoch", passes)
        record("train/explained_variance",
               float(explained_variance(buffer.values.flatten(), buffer.returns.flatten())))
        record("train/cost_explained_variance",
               float(explained_variance(buffer.cost_values[:, 0], buffer.cost_returns[:, 0])))
        record("train/cost_learning_rate", cost_lr)
        if hasattr(self.policy, "log_std"):
            record("train/std", th.exp(self.policy.log_std).mean().item())
        record("train/n_updates", self._n_updates, exclude="tensorboard")
        for k, lam in enumerate(self.lagrange_multipliers):
            record("train/lagrange_multiplier" + ("" if k == 0 else f"_{k}"), lam)

    def _warn_if_no_multipliers(self) -> None:
        # As PPOLag.train: a Lagrangian algorithm whose multiplier nothing sets is rarely what was meant.
        if self._multipliers_set or self._warned_no_multipliers:
            return
        self._warned_no_multipliers = True
        name = type(self).__name__
        warnings.warn(
            f"{name} is training with the multiplier nu = {list(self.lagrange_multipliers)}, which nothing has set: "
            f"without a multiplier source the cost never enters its update. Pass callback=vlmsafe_wrappers.sb3."
            f"VLMLagrangeCallback(rule=vlmsafe_wrappers.algos.first_order.omnisafe_lagrange(cost_limit=...)) to "
            f"learn() (OmniSafe's Lagrange, updated each rollout), or call set_lagrange_multipliers() for a fixed nu",
            NoMultiplierWarning, stacklevel=4)

    def _before_update(self, buffer: CostRolloutBuffer) -> None:
        """A hook before the main loop (P3O reads the rollout's J_C here)."""

    def _after_main_loop(self, buffer: CostRolloutBuffer, stats: _AdvantageStats) -> None:
        """A hook after the main loop (CUP's projection stage)."""


def check_hyper(value: Any, name: str, what: str) -> float:
    """``value`` as a float if it is finite and > 0; the error says what the argument is.

    Example:
        >>> check_hyper(1.5, "focops_lam", "FOCOPS's temperature")
        1.5
    """
    try:
        return check_positive_finite(value, name)
    except (TypeError, ValueError) as error:
        raise type(error)(f"{error}: it is {what}") from None
