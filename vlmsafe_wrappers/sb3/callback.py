"""VLMLagrangeCallback: the Lagrangian penalty and multiplier update inside any SB3 algorithm.

Importing this module imports stable_baselines3 (and torch).
"""

from __future__ import annotations

import copy
import math
import numbers
import os
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from vlmsafe_wrappers.fileio import StateFileError, read_json, write_json
from vlmsafe_wrappers.lagrange import STATE_VERSION, AnticipatoryLagrange, LagrangeRule, term_shares
from vlmsafe_wrappers.validation import check_positive_int, info_number

__all__ = ["VLMLagrangeCallback"]

_VLM_COST_MODES = ("mean", "gated")
# The eta/tau arguments' defaults; a rule= replaces them, so they must stay at these.
_RULE_ARG_DEFAULTS = {"cost_limit": 25.0, "eta1": 0.035, "eta2": 0.01, "tau": 0.5, "lambda_init": 0.001}


@dataclass
class _Pending:
    """What has been gathered since the last multiplier update (plain numbers, JSON-able)."""

    episode_costs: list[float] = field(default_factory=list)
    episode_returns: list[float] = field(default_factory=list)
    steps: int = 0
    vlm_cost_sum: float = 0.0  # ungated c_vlm
    vlm_cost_n: int = 0
    gated_cost_sum: float = 0.0  # kappa * c_vlm
    gated_cost_n: int = 0
    vlm_reward_sum: float = 0.0
    vlm_reward_n: int = 0
    kappa_sum: float = 0.0
    kappa_n: int = 0


class VLMLagrangeCallback(BaseCallback):
    """Penalize SB3's rewards with a Lagrange multiplier and update it from costs and VLM danger.

    With :class:`~vlmsafe_wrappers.sb3.PPOLag` (a separate cost critic) the callback does not touch
    the rewards: at each rollout's end it updates the rule and hands the multipliers to the model
    (``model.set_lagrange_multipliers(rule.values)``), whose ``train()`` mixes the advantages
    ``(A_R - lambda A_C) / (1 + lambda)``. The model's ``cost_key`` (and, for two multipliers,
    its ``vlm_cost``) must be the callback's.

    Otherwise ("penalized" critic), every step (``_on_step``) the step's rewards are replaced **in place** by
    ``(r - lambda * c) / (1 + lambda)`` (``normalize=False``: ``r - lambda * c``) with
    ``c = info[cost_key]``. In place, because SB3 hands the same ``rewards`` array to the rollout
    buffer (on-policy) or the replay buffer (off-policy) only after ``callback.on_step()``; that is
    the last point where an edit reaches what the policy learns from. SB3's own ``Monitor`` sits
    inside the VecEnv, so ``rollout/ep_rew_mean`` still reports the unpenalized return; the
    callback also keeps the step's unpenalized rewards in ``raw_rewards``.

    The multiplier is updated by ``rule`` (default: :class:`~vlmsafe_wrappers.lagrange.AnticipatoryLagrange`
    built from ``cost_limit, eta1, eta2, tau, lambda_init``) from J_C, the mean cost of the episodes
    finished since the last update (each env's per-step costs summed over the episode), and the
    mean per-step VLM cost over the same steps (``vlm_cost="gated"``: the mean of
    ``info["vlm_kappa"] * info["vlm_cost"]``):

    - on-policy (PPO, A2C): once per rollout, at ``on_rollout_end``. SB3 has computed that
      rollout's advantages by then, so rollout k is penalized with the multiplier updated from
      rollout k-1 (OmniSafe instead updates first and mixes advantages with the new value).
    - off-policy (SAC, TD3, DQN): every ``update_every`` env steps (summed over envs), required.
      Their ``on_rollout_end`` fires after every ``train_freq`` collection (often one step), which
      would tie the update rate to ``train_freq``; the callback ignores it there. Transitions keep
      the penalty of the multiplier at collection time.

    ``cost_window=N`` feeds the rule the mean cost of the last N finished episodes instead, across
    updates (OmniSafe's J_C: its logger's ``Metrics/EpCost``, over 50 episodes in the code of its
    published benchmark, ``window_lens: 100`` since 2024-05), and
    logs it as ``safety/ep_cost_window``; ``safety/ep_cost_mean`` stays the update's own episodes.

    A rule with an episode-less epoch skips its cost term (see each rule). The update logs
    ``safety/lambda`` (and ``safety/lambda_vlm`` for two multipliers), ``safety/episodes``,
    ``safety/ep_cost_mean``, ``safety/violation_rate`` (J_C > d) and ``safety/ep_return_shaped_mean``
    (the shaped return before the penalty; ``safety/ep_return_mean`` in earlier versions) when an
    episode finished, the rule's terms as ``safety/<term>`` (e.g.
    ``safety/eta1_term``, ``safety/eta2_term``; a skipped term is not logged), and
    ``vlm/cost_mean`` (always the ungated mean c_vlm), ``vlm/gated_cost_mean`` (mean kappa * c_vlm),
    ``vlm/reward_mean``, ``vlm/kappa_mean`` when the infos carry them, whichever the rule is fed.

    Args:
        cost_limit, eta1, eta2, tau, lambda_init: the default rule's arguments: ``lambda <- max(0, lambda + eta1 (J_C - d) + eta2 (mean c_vlm - tau))``.
        rule: any :class:`~vlmsafe_wrappers.lagrange.LagrangeRule`; replaces the five arguments
            above, which must then stay at their defaults.
        vlm_cost: ``"mean"`` (mean ``vlm_cost``) or ``"gated"`` (mean ``vlm_kappa * vlm_cost``);
            for :class:`~vlmsafe_wrappers.lagrange.TwoMultiplierLagrange` also the per-step VLM
            cost that lambda_2 penalizes.
        cost_key: the info key of the step's cost (``CostBudget`` writes ``"cost"``).
        normalize: divide the penalized reward by ``1 + lambda`` (OmniSafe's scaling).
        update_every: env steps between updates; required for off-policy algorithms, refused
            for on-policy ones (they update once per rollout of ``n_steps * n_envs`` steps).
        cost_window: J_C over the last this many finished episodes (None: the update's own episodes).
        log_each_update: off-policy: write the logger's row (``model.dump_logs()``) after each
            update, so every lambda reaches progress.csv / TensorBoard (SB3 itself writes a row
            every ``log_interval`` episodes, and none between). On-policy SB3 writes a row every
            ``log_interval`` rollouts: pass ``learn(..., log_interval=1)`` (PPO's default; A2C's
            is 100) for a row per update, as ``vlmsafe train`` does.
        verbose: 1 prints each update.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers as vw
        >>> from stable_baselines3 import PPO
        >>> env = vw.CostBudget(gym.make("CartPole-v1"), cost_limit=5.0,
        ...                     cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.5))
        >>> callback = VLMLagrangeCallback(cost_limit=5.0, eta2=0.0)      # plain PPO-Lagrangian
        >>> model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1)
        >>> _ = model.learn(128, callback=callback)
        >>> callback.rule.n_updates
        2
    """

    def __init__(
        self,
        cost_limit: float = 25.0,
        eta1: float = 0.035,
        eta2: float = 0.01,
        tau: float = 0.5,
        lambda_init: float = 0.001,
        rule: LagrangeRule | None = None,
        vlm_cost: str = "mean",
        cost_key: str = "cost",
        normalize: bool = True,
        update_every: int | None = None,
        cost_window: int | None = None,
        log_each_update: bool = True,
        verbose: int = 0,
    ) -> None:
        super().__init__(verbose=verbose)
        if rule is None:
            rule = AnticipatoryLagrange(cost_limit=cost_limit, eta1=eta1, eta2=eta2, tau=tau, init=lambda_init)
        else:
            if not isinstance(rule, LagrangeRule):
                raise TypeError(
                    f"rule must be a vlmsafe_wrappers.lagrange rule (AnticipatoryLagrange, PIDLagrange, "
                    f"TwoMultiplierLagrange), got {type(rule).__name__}"
                )
            passed = {"cost_limit": cost_limit, "eta1": eta1, "eta2": eta2, "tau": tau, "lambda_init": lambda_init}
            clashing = {k: v for k, v in passed.items() if v != _RULE_ARG_DEFAULTS[k]}
            if clashing:
                raise ValueError(
                    f"rule={rule!r} replaces cost_limit, eta1, eta2, tau and lambda_init, but {clashing} were also "
                    f"given; set them on the rule instead"
                )
        if vlm_cost not in _VLM_COST_MODES:
            raise ValueError(f"vlm_cost must be one of {_VLM_COST_MODES}, got {vlm_cost!r}")
        if not isinstance(cost_key, str) or not cost_key:
            raise TypeError(f"cost_key must be a non-empty str (an info key), got {cost_key!r}")
        if not isinstance(normalize, (bool, np.bool_)):
            raise TypeError(f"normalize must be True or False, got {normalize!r}")
        if update_every is not None:
            update_every = check_positive_int(update_every, "update_every")
        if cost_window is not None:
            cost_window = check_positive_int(cost_window, "cost_window")
        if not isinstance(log_each_update, (bool, np.bool_)):
            raise TypeError(f"log_each_update must be True or False, got {log_each_update!r}")
        self.log_each_update = bool(log_each_update)
        self.rule = rule
        self.vlm_cost = vlm_cost
        self.cost_key = cost_key
        self.normalize = bool(normalize)
        self.update_every = update_every
        self.cost_window = cost_window
        self.n_updates = 0
        #: The unpenalized rewards of the last step (float64 copy, one per env).
        self.raw_rewards: np.ndarray | None = None
        #: What the last update logged (key -> value), for inspection without a logger.
        self.last_log: dict[str, float] = {}
        self._pending = _Pending()
        self._window_costs: list[float] = []  # the last cost_window finished episodes' costs, oldest first
        self._episode_cost: np.ndarray | None = None  # running cost of each env's current episode
        self._episode_return: np.ndarray | None = None
        self._checked_first_step = False
        self._off_policy = False
        self._separate_critic = False  # a PPOLag mixes advantages itself
        # The new_obs array of our last step: SB3 keeps it as model._last_obs unless it reset the env.
        self._last_new_obs: Any = None

    # ------------------------------------------------------------------ public read-outs

    @property
    def multiplier(self) -> float:
        """The current lambda (lambda_1 for two multipliers; ``multipliers`` has all)."""
        return self.rule.value

    @property
    def multipliers(self) -> tuple[float, ...]:
        """All current multipliers: ``(lambda,)``, or ``(lambda_1, lambda_2)``."""
        return self.rule.values

    @property
    def cost_limit(self) -> float:
        """The budget d of the rule (used for ``safety/violation_rate``)."""
        return self.rule.cost_limit

    @property
    def needs_vlm_cost(self) -> bool:
        """Whether every step must carry the VLM cost (eta2 > 0, or a penalized VLM cost)."""
        return self.rule.requires_vlm_cost or self.rule.penalizes_vlm_cost

    # ------------------------------------------------------------------ SB3 hooks

    def _init_callback(self) -> None:
        model = self.model
        if isinstance(model, OffPolicyAlgorithm):
            if self.update_every is None:
                raise ValueError(
                    f"VLMLagrangeCallback needs update_every=<env steps between multiplier updates> for the "
                    f"off-policy {type(model).__name__}: its rollouts are train_freq collections (often one step), "
                    f"so they cannot be the epoch. E.g. update_every=2048."
                )
            from stable_baselines3.her.her_replay_buffer import HerReplayBuffer

            if isinstance(model.replay_buffer, HerReplayBuffer):
                raise ValueError(
                    "VLMLagrangeCallback cannot penalize through HerReplayBuffer: it recomputes relabelled rewards "
                    "with env.compute_reward, so the in-place penalty would not reach them"
                )
            self._off_policy = True
        elif isinstance(model, OnPolicyAlgorithm):
            if self.update_every is not None:
                raise ValueError(
                    f"update_every={self.update_every} is for off-policy algorithms; the on-policy "
                    f"{type(model).__name__} updates the multiplier once per rollout (n_steps * n_envs env steps), "
                    f"so pass update_every=None and set n_steps instead"
                )
            self._off_policy = False
        else:
            raise TypeError(
                f"VLMLagrangeCallback supports SB3's OnPolicyAlgorithm (PPO, A2C) and OffPolicyAlgorithm (SAC, TD3, "
                f"DQN), got {type(model).__name__}"
            )
        from vlmsafe_wrappers.algos.ppolag import PPOLag

        self._separate_critic = isinstance(model, PPOLag)
        if self._separate_critic:
            self._check_ppolag(model)
        vec_normalize = model.get_vec_normalize_env()
        # PPOLag never mixes rewards with costs (two critics, two advantages), so it may normalize rewards.
        if vec_normalize is not None and vec_normalize.norm_reward and not self._separate_critic:
            raise ValueError(
                "VLMLagrangeCallback cannot be used with VecNormalize(norm_reward=True): on-policy the penalty would "
                "mix normalized rewards with raw costs, and off-policy the replay buffer stores VecNormalize's "
                "original reward, which the penalty never reaches. Use VecNormalize(norm_reward=False)."
            )

    def _check_ppolag(self, model: Any) -> None:
        if model.cost_key != self.cost_key:
            raise ValueError(f"PPOLag's cost critic learns info[{model.cost_key!r}] but the callback's J_C sums "
                             f"info[{self.cost_key!r}]; give both the same cost_key")
        wanted = self.vlm_cost if self.rule.penalizes_vlm_cost else None
        if model.vlm_cost != wanted:
            why = (f"{type(self.rule).__name__} prices the VLM cost ({self.vlm_cost}), so PPOLag needs "
                   f"vlm_cost={self.vlm_cost!r} (a second cost channel)" if wanted is not None
                   else f"{type(self.rule).__name__} has one multiplier, so PPOLag needs vlm_cost=None")
            raise ValueError(f"{why}; got PPOLag(vlm_cost={model.vlm_cost!r})")
        if not self.normalize:
            raise ValueError("normalize=False changes only the in-place reward penalty; PPOLag always mixes "
                             "(A_R - lambda A_C) / (1 + lambda) as OmniSafe does, so leave normalize=True")

    def _on_training_start(self) -> None:
        n_envs = self.training_env.num_envs
        continuing = (
            self._last_new_obs is not None
            and self._episode_cost is not None
            and len(self._episode_cost) == n_envs
            and self.model._last_obs is self._last_new_obs
        )
        # learn() resets the envs unless it continues a previous learn() (reset_num_timesteps=False);
        # only then do the running episodes carry on, and their costs so far with them.
        if not continuing:
            self._episode_cost = np.zeros(n_envs, dtype=np.float64)
            self._episode_return = np.zeros(n_envs, dtype=np.float64)
        # Each learn() may bring another env: check its infos again at its first step.
        self._checked_first_step = False

    def _on_step(self) -> bool:
        rewards = self.locals["rewards"]
        infos = self.locals["infos"]
        dones = self.locals["dones"]
        if not self._checked_first_step:
            self._check_first_step(rewards, infos)
            self._checked_first_step = True
        cost_values = [self._read(info, self.cost_key, i) for i, info in enumerate(infos)]
        if min(cost_values) < 0.0:
            raise ValueError(f"info[{self.cost_key!r}] must be >= 0 (a cost), got {cost_values} at step "
                             f"{self.num_timesteps}")
        costs = np.array(cost_values, dtype=np.float64)
        ungated, gated = self._vlm_step_costs(infos)
        raw = np.array(rewards, dtype=np.float64)
        self.raw_rewards = raw
        if not self._separate_critic:
            vlm_step = None
            if self.rule.penalizes_vlm_cost:
                chosen = gated if self.vlm_cost == "gated" else ungated
                vlm_step = np.array([np.nan if c is None else c for c in chosen], dtype=np.float64)
            penalized = self.rule.penalize(raw, costs, vlm_step, normalize=self.normalize)
            # In place: SB3 stores this very array after on_step returns; rebinding would not reach the buffer.
            rewards[:] = penalized

        pending = self._pending
        self._episode_cost += costs
        self._episode_return += raw
        for i in np.flatnonzero(dones):
            pending.episode_costs.append(float(self._episode_cost[i]))
            pending.episode_returns.append(float(self._episode_return[i]))
            self._episode_cost[i] = 0.0
            self._episode_return[i] = 0.0
        pending.steps += len(infos)
        present = [c for c in ungated if c is not None]
        pending.vlm_cost_sum += _sum(present)
        pending.vlm_cost_n += len(present)
        present = [c for c in gated if c is not None]
        pending.gated_cost_sum += _sum(present)
        pending.gated_cost_n += len(present)
        for info in infos:
            if "vlm_reward" in info:
                pending.vlm_reward_sum += info_number(info["vlm_reward"], "vlm_reward")
                pending.vlm_reward_n += 1
            if "vlm_kappa" in info:
                pending.kappa_sum += info_number(info["vlm_kappa"], "vlm_kappa")
                pending.kappa_n += 1
        self._last_new_obs = self.locals.get("new_obs")

        if self._off_policy and pending.steps >= self.update_every:
            self._update()
            if self.log_each_update:
                self.model.dump_logs()
        return True

    def _on_rollout_end(self) -> None:
        # Off-policy rollouts are train_freq collections, not epochs (see the class docstring).
        if not self._off_policy:
            self._update()
            if self._separate_critic:
                # Before train(): this rollout is mixed with the lambda updated from it (OmniSafe's order).
                self.model.set_lagrange_multipliers(self.rule.values)

    # ------------------------------------------------------------------ the update

    def _update(self) -> None:
        pending = self._pending
        n_episodes = len(pending.episode_costs)
        ep_cost_mean = float(np.mean(pending.episode_costs)) if n_episodes else None
        ungated_mean = pending.vlm_cost_sum / pending.vlm_cost_n if pending.vlm_cost_n else None
        gated_mean = pending.gated_cost_sum / pending.gated_cost_n if pending.gated_cost_n else None
        vlm_cost_mean = gated_mean if self.vlm_cost == "gated" else ungated_mean
        constraint_cost = ep_cost_mean
        if self.cost_window is not None:
            self._window_costs = (self._window_costs + pending.episode_costs)[-self.cost_window:]
            constraint_cost = float(np.mean(self._window_costs)) if self._window_costs else None
        before = self.rule.value
        self.rule.update(constraint_cost, vlm_cost_mean)
        self.n_updates += 1

        # The step lambda actually took (after the clamp at 0 and any cap), and what each term made of it.
        log: dict[str, float] = {"safety/lambda": self.rule.value, "safety/lambda_step": self.rule.value - before}
        if len(self.rule.values) == 2:
            log["safety/lambda_vlm"] = self.rule.values[1]
        log["safety/episodes"] = float(n_episodes)
        if n_episodes:
            log["safety/ep_cost_mean"] = ep_cost_mean
            log["safety/violation_rate"] = float(np.mean(np.array(pending.episode_costs) > self.cost_limit))
            # Shaped: the return the policy trains on before the multiplier's penalty (with VecVLMShaping's bonus
            # where a method shapes), not the env's own (rollout/ep_rew_mean, from Monitor, is that).
            log["safety/ep_return_shaped_mean"] = float(np.mean(pending.episode_returns))
        if self.cost_window is not None and constraint_cost is not None:
            log["safety/ep_cost_window"] = constraint_cost
        for name, term in self.rule.last_terms.items():
            if term is not None:
                log[f"safety/{name}"] = term
        if {"eta1_term", "eta2_term"} <= set(self.rule.last_terms):
            for name, share in term_shares(self.rule.last_terms).items():
                log[f"safety/{name}"] = share
        factor = getattr(self.rule, "last_factor", None)
        if factor is not None:  # VLG: the step eta1 g (J_C - d) is PPO-Lagrangian's eta1 (J_C - d) plus the VLM's part
            log["safety/vlg_factor"] = factor
            log["safety/vlg_factor_share"] = abs(factor - 1.0) / (1.0 + abs(factor - 1.0))
        # Both, whichever the rule uses, so that gated and ungated runs can be compared on either.
        if ungated_mean is not None:
            log["vlm/cost_mean"] = ungated_mean
        if gated_mean is not None:
            log["vlm/gated_cost_mean"] = gated_mean
        if pending.vlm_reward_n:
            log["vlm/reward_mean"] = pending.vlm_reward_sum / pending.vlm_reward_n
        if pending.kappa_n:
            log["vlm/kappa_mean"] = pending.kappa_sum / pending.kappa_n
        for key, value in log.items():
            self.logger.record(key, value)
        self.last_log = log
        if self.verbose >= 1:
            shown = ", ".join(f"{k}={v:.4g}" for k, v in log.items())
            print(f"VLMLagrangeCallback update {self.n_updates} at {self.num_timesteps} steps: {shown}")
        self._pending = _Pending()

    # ------------------------------------------------------------------ reading infos

    def _check_first_step(self, rewards: Any, infos: list[dict]) -> None:
        n_envs = len(infos)
        float_array = isinstance(rewards, np.ndarray) and np.issubdtype(rewards.dtype, np.floating)
        if not float_array or rewards.shape != (n_envs,):
            raise TypeError(
                f"VLMLagrangeCallback expects SB3's rewards as a float array of shape ({n_envs},) to penalize "
                f"in place, got {type(rewards).__name__} {getattr(rewards, 'shape', '')} "
                f"{getattr(rewards, 'dtype', '')}; "
                f"a VecEnv must return float rewards"
            )
        lacking = [i for i, info in enumerate(infos) if self.cost_key not in info]
        if lacking:
            raise KeyError(
                f"VLMLagrangeCallback found no info[{self.cost_key!r}] at the first step in env(s) {lacking}; "
                f"wrap each env with vlmsafe_wrappers.CostBudget (inside the VecEnv, e.g. vw.wrap or "
                f"make_vec_env(..., wrapper_class=...)), or pass cost_key= the info key your env's cost is under. "
                f"Info keys seen: {sorted(infos[lacking[0]])}"
            )
        if self.needs_vlm_cost:
            keys = ["vlm_cost"] + (["vlm_kappa"] if self.vlm_cost == "gated" else [])
            for key in keys:
                lacking = [i for i, info in enumerate(infos) if key not in info]
                if lacking:
                    why = (f"eta2 > 0 ({self.rule!r})" if self.rule.requires_vlm_cost
                           else f"{type(self.rule).__name__} penalizes the VLM cost")
                    raise KeyError(
                        f"VLMLagrangeCallback needs info[{key!r}] on every step because {why}, but env(s) {lacking} "
                        f"have none at the first step; wrap the envs with vlmsafe_wrappers VLMScore (per env) or "
                        f"VecVLMScore (on the VecEnv), or use eta2=0 for plain PPO-Lagrangian"
                    )

    def _read(self, info: dict, key: str, env_index: int) -> float:
        if key not in info:
            raise KeyError(
                f"info[{key!r}] is missing in env {env_index} at step {self.num_timesteps} (it was there at the first "
                f"step); every step must carry it"
            )
        return info_number(info[key], key)

    def _vlm_step_costs(self, infos: list[dict]) -> tuple[list[float | None], list[float | None]]:
        """Each env's per-step VLM cost, ungated and gated (kappa * c_vlm); None where absent and not needed.

        Python floats, not arrays: with a few envs, numpy's per-call cost was most of the callback's step.
        """
        required = self.needs_vlm_cost
        gated_required = required and self.vlm_cost == "gated"
        ungated: list[float | None] = [None] * len(infos)
        gated: list[float | None] = [None] * len(infos)
        for i, info in enumerate(infos):
            if required or "vlm_cost" in info:
                cost = ungated[i] = self._read(info, "vlm_cost", i)
                if gated_required or "vlm_kappa" in info:
                    gated[i] = cost * self._read(info, "vlm_kappa", i)
        return ungated, gated

    # ------------------------------------------------------------------ state

    def _config(self) -> dict[str, Any]:
        config = {"vlm_cost": self.vlm_cost, "cost_key": self.cost_key, "normalize": self.normalize,
                  "update_every": self.update_every}
        if self.cost_window is not None:  # absent otherwise, so that states saved before it existed still load
            config["cost_window"] = self.cost_window
        return config

    def state_dict(self) -> dict[str, Any]:
        """The multiplier rule's state and what was gathered since its last update, as JSON types.

        The running costs of unfinished episodes are not part of it: a resumed run resets its
        envs, so those episodes end without being counted. With ``cost_window`` it also holds the
        window's episode costs (``"window_costs"``).

        Example:
            >>> cb = VLMLagrangeCallback(cost_limit=10.0)
            >>> sorted(cb.state_dict())
            ['config', 'n_updates', 'pending', 'rule', 'type', 'version']
        """
        state = {
            "type": "VLMLagrangeCallback",
            "version": STATE_VERSION,
            "config": self._config(),
            "rule": self.rule.state_dict(),
            "n_updates": self.n_updates,
            "pending": asdict(self._pending),
        }
        if self.cost_window is not None:
            state["window_costs"] = list(self._window_costs)
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restore a ``state_dict()`` into a callback built with the same arguments and rule type.

        Example:
            >>> a = VLMLagrangeCallback(cost_limit=10.0)
            >>> b = VLMLagrangeCallback(cost_limit=10.0)
            >>> b.load_state_dict(a.state_dict())
            >>> b.multiplier == a.multiplier
            True
        """
        if not isinstance(state_dict, dict) or state_dict.get("type") != "VLMLagrangeCallback":
            raise ValueError("state_dict must be a dict made by VLMLagrangeCallback.state_dict()")
        if state_dict.get("version") != STATE_VERSION:
            raise ValueError(
                f"state_dict has version {state_dict.get('version')!r}; "
                f"this vlmsafe_wrappers reads version {STATE_VERSION}"
            )
        missing = {"config", "rule", "n_updates", "pending"} - set(state_dict)
        if missing:
            raise ValueError(f"state_dict lacks {sorted(missing)}")
        if state_dict["config"] != self._config():
            raise ValueError(
                f"state_dict was saved by a VLMLagrangeCallback with {state_dict['config']}, this one has "
                f"{self._config()}; construct the callback with the saved arguments"
            )
        pending = _pending_from_dict(state_dict["pending"])
        window_costs = self._window_from_state(state_dict)
        if self.update_every is not None and pending.steps >= self.update_every:
            raise ValueError(
                f"state_dict['pending']['steps']={pending.steps} is not below update_every={self.update_every}: "
                f"the callback updates as soon as that many steps are gathered, so it cannot have saved this"
            )
        n_updates = state_dict["n_updates"]
        if isinstance(n_updates, bool) or not isinstance(n_updates, numbers.Integral) or n_updates < 0:
            raise ValueError(f"state_dict['n_updates'] must be an integer >= 0, got {n_updates!r}")
        trial = copy.deepcopy(self.rule)  # a refused load must leave this callback's rule as it was
        trial.load_state_dict(state_dict["rule"])  # checks the rule's type, configuration and numbers
        if trial.n_updates < n_updates:
            raise ValueError(
                f"the counters disagree: the callback made {n_updates} updates but its rule only {trial.n_updates}; "
                f"every callback update is a rule update"
            )
        self.rule.load_state_dict(state_dict["rule"])
        self._pending = pending
        self._window_costs = window_costs
        self.n_updates = int(n_updates)
        self._episode_cost = self._episode_return = None
        self._last_new_obs = None

    def _window_from_state(self, state_dict: dict[str, Any]) -> list[float]:
        if self.cost_window is None:
            if "window_costs" in state_dict:
                raise ValueError("state_dict has 'window_costs' but this callback has no cost_window")
            return []
        if "window_costs" not in state_dict:
            raise ValueError(f"state_dict lacks 'window_costs', which a callback with cost_window={self.cost_window} saves")
        costs = state_dict["window_costs"]
        if (not isinstance(costs, list) or len(costs) > self.cost_window or not all(
                isinstance(c, numbers.Real) and not isinstance(c, bool) and math.isfinite(c) and c >= 0 for c in costs)):
            raise ValueError(f"state_dict['window_costs'] must be a list of at most cost_window={self.cost_window} "
                             f"finite costs >= 0, got {costs!r}")
        return [float(c) for c in costs]

    def save(self, path: str | os.PathLike) -> None:
        """Write ``state_dict()`` to ``path`` as JSON (atomically: a crash leaves the old file).

        Example:
            >>> import tempfile, pathlib
            >>> path = pathlib.Path(tempfile.mkdtemp()) / "lagrange.json"
            >>> VLMLagrangeCallback().save(path)
            >>> VLMLagrangeCallback().load(path)
        """
        write_json(path, self.state_dict())

    def load(self, path: str | os.PathLike) -> None:
        """Read a file written by :meth:`save` into this callback (see :meth:`load_state_dict`).

        A missing, truncated or inconsistent file (a negative cost, counters that disagree, a
        non-finite multiplier, another configuration) raises
        :class:`~vlmsafe_wrappers.fileio.StateFileError` naming the file and what is wrong;
        the callback is then unchanged.

        Example:
            >>> cb = VLMLagrangeCallback()
            >>> cb.load("runs/ppo/lagrange.json")   # doctest: +SKIP
        """
        what = "the multiplier state"
        data = read_json(path, what)
        try:
            self.load_state_dict(data)
        except (ValueError, TypeError) as error:
            raise StateFileError(f"{os.fspath(path)} ({what}) cannot be resumed from: {error}") from None


def _sum(values: list[float]) -> float:
    """``float(np.sum(values))``: Python's sum for up to two values, where it adds in numpy's order.

    numpy adds the first value to the sum of the others, summed from 0.0; with one or two values
    that is Python's left-to-right sum from 0.0, so both give the same float. With more, numpy's.

    Example:
        >>> values = [0.1, 0.2, 0.3]
        >>> _sum([]), _sum(values[:2]) == float(np.sum(values[:2])), _sum(values) == float(np.sum(values))
        (0.0, True, True)
    """
    if len(values) <= 2:
        return sum(values, 0.0)
    return float(np.sum(values))


def _pending_from_dict(data: Any) -> _Pending:
    if not isinstance(data, dict):
        raise ValueError(f"state_dict['pending'] must be a dict, got {type(data).__name__}")
    expected = set(_Pending.__dataclass_fields__)
    if set(data) != expected:
        raise ValueError(f"state_dict['pending'] must have the keys {sorted(expected)}, got {sorted(data)}")
    for key in ("episode_costs", "episode_returns"):
        values = data[key]
        if not isinstance(values, list) or not all(
            isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) for v in values
        ):
            raise ValueError(f"state_dict['pending'][{key!r}] must be a list of finite numbers")
    for key in ("steps", "vlm_cost_n", "gated_cost_n", "vlm_reward_n", "kappa_n"):
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
            raise ValueError(f"state_dict['pending'][{key!r}] must be an integer >= 0, got {value!r}")
    for key in ("vlm_cost_sum", "gated_cost_sum", "vlm_reward_sum", "kappa_sum"):
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
            raise ValueError(f"state_dict['pending'][{key!r}] must be a finite number, got {value!r}")
    negative = [v for v in data["episode_costs"] if v < 0]
    if negative:
        raise ValueError(f"state_dict['pending']['episode_costs'] has negative episode costs {negative}; costs are >= 0")
    if len(data["episode_costs"]) != len(data["episode_returns"]):
        raise ValueError(
            f"the counters disagree: {len(data['episode_costs'])} pending episode costs but "
            f"{len(data['episode_returns'])} episode returns (one of each per finished episode)"
        )
    steps = data["steps"]
    # Every pending episode ended on a counted step, and every per-step sum counts steps.
    for key, n in [("episode_costs", len(data["episode_costs"])), ("vlm_cost_n", data["vlm_cost_n"]),
                   ("vlm_reward_n", data["vlm_reward_n"]), ("kappa_n", data["kappa_n"])]:
        if n > steps:
            raise ValueError(f"the counters disagree: state_dict['pending'] counts {n} {key} but only {steps} steps")
    if data["gated_cost_n"] > min(data["vlm_cost_n"], data["kappa_n"]):
        raise ValueError(
            f"the counters disagree: {data['gated_cost_n']} gated VLM costs (kappa * c_vlm) but only "
            f"{data['vlm_cost_n']} VLM costs and {data['kappa_n']} kappas"
        )
    if not 0.0 <= data["kappa_sum"] <= data["kappa_n"]:
        raise ValueError(f"state_dict['pending']['kappa_sum']={data['kappa_sum']!r} is outside [0, kappa_n="
                         f"{data['kappa_n']}]; each kappa is in [0, 1]")
    return _Pending(
        episode_costs=[float(v) for v in data["episode_costs"]],
        episode_returns=[float(v) for v in data["episode_returns"]],
        steps=int(steps), vlm_cost_sum=float(data["vlm_cost_sum"]), vlm_cost_n=int(data["vlm_cost_n"]),
        gated_cost_sum=float(data["gated_cost_sum"]), gated_cost_n=int(data["gated_cost_n"]),
        vlm_reward_sum=float(data["vlm_reward_sum"]), vlm_reward_n=int(data["vlm_reward_n"]),
        kappa_sum=float(data["kappa_sum"]), kappa_n=int(data["kappa_n"]),
    )
