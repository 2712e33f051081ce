"""The rollout buffer of the cost-critic algorithms (:class:`~vlmsafe_wrappers.sb3.PPOLag` and CPO).

One :class:`CostRolloutBuffer` serves both: SB3's ``RolloutBuffer`` with ``n_costs`` cost
channels, the cost values V_C and SB3's GAE recursion run on the costs. The algorithms differ
only in when V_C is evaluated: PPOLag stages each step's V_C with its costs
(:meth:`CostRolloutBuffer.stage_costs`), CPO stages the costs alone and hands the whole
rollout's V_C, computed in one batch, to :meth:`CostRolloutBuffer.compute_cost_returns_and_advantage`.

Importing this module imports stable_baselines3 (and torch).
"""

from __future__ import annotations

from typing import Any, Generator, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import RolloutBuffer

__all__ = ["CostRolloutBuffer", "CostRolloutBufferSamples"]

_COST_ARRAYS = ("costs", "cost_values", "cost_returns", "cost_advantages")


class CostRolloutBufferSamples(NamedTuple):
    """SB3's ``RolloutBufferSamples`` fields, then the cost fields.

    ``advantages`` is PPOLag's mixed advantage while its ``train()`` runs (the buffer's ``mix``),
    A_R otherwise; ``reward_advantages`` is always A_R as SB3 stored it.
    """

    observations: th.Tensor
    actions: th.Tensor
    old_values: th.Tensor
    old_log_prob: th.Tensor
    advantages: th.Tensor
    returns: th.Tensor
    reward_advantages: th.Tensor
    old_cost_values: th.Tensor  # (batch, n_costs)
    cost_advantages: th.Tensor  # (batch, n_costs)
    cost_returns: th.Tensor  # (batch, n_costs)


class CostRolloutBuffer(RolloutBuffer):
    """SB3's ``RolloutBuffer`` with ``n_costs`` cost channels: costs, V_C, GAE advantages and returns.

    Per step, :meth:`stage_costs` must give the costs (and, if the algorithm has them then, the
    cost values) before SB3's ``add``, which refuses a step without them.
    :meth:`compute_cost_returns_and_advantage` is SB3's GAE on each cost channel. With ``mix``
    set (by :meth:`PPOLag.train <vlmsafe_wrappers.sb3.PPOLag.train>`), the samples' ``advantages``
    are ``(A_R - sum_k lambda_k A_Ck) / (1 + sum_k lambda_k)`` after the per-minibatch
    normalization; ``reward_advantages`` keeps the raw A_R.

    Example:
        >>> import gymnasium as gym
        >>> buf = CostRolloutBuffer(4, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Discrete(2), n_envs=1, n_costs=2)
        >>> buf.costs.shape
        (4, 1, 2)
    """

    def __init__(self, *args: Any, n_costs: int = 1, **kwargs: Any) -> None:
        if isinstance(n_costs, bool) or not isinstance(n_costs, int) or n_costs < 1:
            raise ValueError(f"n_costs must be an integer >= 1, got {n_costs!r}")
        self.n_costs = n_costs
        self._indices_only = False  # minibatch_indices() is running get()
        super().__init__(*args, **kwargs)

    def reset(self) -> None:
        shape = (self.buffer_size, self.n_envs, self.n_costs)
        for name in _COST_ARRAYS:
            setattr(self, name, np.zeros(shape, dtype=np.float32))
        self._staged: tuple[np.ndarray, np.ndarray | None] | None = None
        #: (lambdas, normalize) while PPOLag.train() runs; None otherwise.
        self.mix: tuple[np.ndarray, bool] | None = None
        super().reset()

    def stage_costs(self, costs: np.ndarray, cost_values: np.ndarray | None = None) -> None:
        """The next ``add``'s costs and V_C, each of shape (n_envs, n_costs).

        ``cost_values=None`` leaves V_C to :meth:`compute_cost_returns_and_advantage` (CPO's order).
        """
        shape = (self.n_envs, self.n_costs)
        costs = np.asarray(costs, dtype=np.float32)
        if cost_values is not None:
            cost_values = np.asarray(cost_values, dtype=np.float32)
        if costs.shape != shape or (cost_values is not None and cost_values.shape != shape):
            got = costs.shape if cost_values is None else f"{costs.shape} and {cost_values.shape}"
            raise ValueError(f"stage_costs needs arrays of shape {shape}, got {got}")
        self._staged = (costs, cost_values)

    def add(self, *args: Any, **kwargs: Any) -> None:
        if self._staged is None:
            raise RuntimeError(
                "CostRolloutBuffer.add got a step without its costs; the algorithm stages them before SB3's add "
                "(PPOLag in its collect_rollouts hook, CPO in _update_info_buffer: if this SB3 version no longer "
                "calls that before rollout_buffer.add, CPO cannot read the step's cost). Use the buffer through "
                "PPOLag or CPO, or call stage_costs(costs, cost_values) before add"
            )
        costs, cost_values = self._staged
        self.costs[self.pos] = costs
        if cost_values is not None:
            self.cost_values[self.pos] = cost_values
        self._staged = None
        super().add(*args, **kwargs)

    def compute_cost_returns_and_advantage(self, last_cost_values: np.ndarray, dones: np.ndarray,
                                           cost_values: np.ndarray | None = None) -> None:
        """SB3's GAE recursion on each cost channel (the same gamma and gae_lambda as the reward's).

        Args:
            last_cost_values: V_C of the observation after the last step, (n_envs, n_costs).
            dones: whether the last step ended an episode, (n_envs,).
            cost_values: V_C of every stored observation, (buffer_size, n_envs, n_costs); None:
                the values staged with each step's costs.
        """
        if self.generator_ready:
            raise RuntimeError("compute_cost_returns_and_advantage must run before get() flattens the buffer")
        if cost_values is not None:
            self.cost_values = np.asarray(cost_values, dtype=np.float32).reshape(
                self.buffer_size, self.n_envs, self.n_costs)
        last_cost_values = np.asarray(last_cost_values, dtype=np.float32).reshape(self.n_envs, self.n_costs)
        last_gae_lam = np.zeros((self.n_envs, self.n_costs), dtype=np.float32)
        for step in reversed(range(self.buffer_size)):
            if step == self.buffer_size - 1:
                next_non_terminal = 1.0 - np.asarray(dones, dtype=np.float32)
                next_values = last_cost_values
            else:
                next_non_terminal = 1.0 - self.episode_starts[step + 1]
                next_values = self.cost_values[step + 1]
            next_non_terminal = next_non_terminal[:, None]
            delta = self.costs[step] + self.gamma * next_values * next_non_terminal - self.cost_values[step]
            last_gae_lam = delta + self.gamma * self.gae_lambda * next_non_terminal * last_gae_lam
            self.cost_advantages[step] = last_gae_lam
        self.cost_returns = self.cost_advantages + self.cost_values

    def get(self, batch_size: int | None = None) -> Generator[CostRolloutBufferSamples, None, None]:  # type: ignore[override]
        if not self.generator_ready:
            for name in _COST_ARRAYS:
                setattr(self, name, self.swap_and_flatten(getattr(self, name)))
        yield from super().get(batch_size)

    def minibatch_indices(self, batch_size: int | None = None) -> Generator[np.ndarray, None, None]:
        """The index arrays of the minibatches ``get(batch_size)`` yields, drawn by ``get`` itself.

        For a loop that reads a few fields only (PPOLag's cost critic: the observations and the
        cost returns), where building every field of every minibatch as a tensor would be most of
        a small network's minibatch time. SB3's ``get`` runs as it is (its permutation from NumPy's
        global RNG, its flattening, its slicing); only ``_get_samples`` hands back the indices. So
        a loop over these sees the same minibatches, and leaves the RNG in the same state, as the
        same loop over ``get``. Index the flattened arrays (``buffer.observations``, ...) with them;
        :meth:`batch_tensor` makes the rows a tensor.

        Example:
            >>> import gymnasium as gym
            >>> buf = CostRolloutBuffer(4, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Discrete(2), n_envs=1)
            >>> buf.observations[:] = np.arange(8).reshape(4, 1, 2); buf.full = True
            >>> np.random.seed(0); a = [s.observations.tolist() for s in buf.get(3)]
            >>> np.random.seed(0); b = [buf.observations[i].tolist() for i in buf.minibatch_indices(3)]
            >>> a == b, [len(x) for x in b]
            (True, [3, 1])
        """
        samples = self.get(batch_size)
        while True:
            # Only while get() runs: a get() of someone else's between two of ours gets samples.
            self._indices_only = True
            try:
                indices = next(samples)
            except StopIteration:
                return
            finally:
                self._indices_only = False
            yield indices

    def batch_tensor(self, rows: np.ndarray) -> th.Tensor:
        """``to_torch(rows)`` for rows just indexed out of the buffer (a fresh array that nothing else holds).

        On the CPU the tensor takes the array's memory instead of copying it: the same values
        (``th.tensor`` would copy them unchanged), for a third of the time.

        Example:
            >>> import gymnasium as gym
            >>> buf = CostRolloutBuffer(4, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Discrete(2), n_envs=1)
            >>> buf.batch_tensor(buf.observations[[0, 2]]).shape
            torch.Size([2, 1, 2])
        """
        if self.device.type == "cpu":
            return th.from_numpy(rows)
        return self.to_torch(rows)

    def _get_samples(self, batch_inds: np.ndarray, env: Any = None) -> CostRolloutBufferSamples:  # type: ignore[override]
        if self._indices_only:
            return batch_inds  # type: ignore[return-value]  # minibatch_indices()'s get()
        base = super()._get_samples(batch_inds, env)
        cost_advantages = self.batch_tensor(self.cost_advantages[batch_inds])
        advantages = base.advantages
        if self.mix is not None:
            lambdas, normalize = self.mix
            adv_r, adv_c = advantages, cost_advantages
            # SB3 skips normalization for a minibatch of one (GH issue #325); so does the mix.
            if normalize and len(adv_r) > 1:
                adv_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
                adv_c = adv_c - adv_c.mean(dim=0)
            lam = th.as_tensor(lambdas, dtype=adv_r.dtype, device=adv_r.device)
            advantages = (adv_r - (adv_c * lam).sum(dim=1)) / (1.0 + lam.sum())
        return CostRolloutBufferSamples(
            base.observations, base.actions, base.old_values, base.old_log_prob, advantages, base.returns,
            base.advantages, self.batch_tensor(self.cost_values[batch_inds]), cost_advantages,
            self.batch_tensor(self.cost_returns[batch_inds]),
        )
