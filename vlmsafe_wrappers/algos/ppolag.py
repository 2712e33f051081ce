"""PPOLag: SB3's PPO with a cost critic and OmniSafe's Lagrangian advantage mix.

The paper's PPO-Lagrangian (built on OmniSafe's PPOLag) has two critics, V_R and V_C, and
updates the policy on ``(A_R - lambda A_C) / (1 + lambda)``. :class:`PPOLag` adds to SB3's PPO:

- a **cost critic**: a separate network (its own features extractor, an MLP with the policy's
  value-side layer sizes and activation, and a linear head with one output per cost), trained
  on the cost returns by its own optimizer (the policy's optimizer class) with MSE;
- **costs in the rollout buffer** (:class:`~vlmsafe_wrappers.algos.cost_buffer.CostRolloutBuffer`,
  shared with CPO): the per-step costs read from the infos, V_C of each step, and
  GAE(gamma, gae_lambda) cost advantages and returns, computed exactly as SB3 computes the
  reward's (with the same timeout bootstrap ``c += gamma V_C(terminal)``);
- the **advantage mix** inside ``train()``: per minibatch, A_R standardized as SB3 does
  (``normalize_advantage``), A_C centred (OmniSafe's ``standardized_adv_c``: mean removed,
  not divided by its std), then ``(A_R - sum_k lambda_k A_Ck) / (1 + sum_k lambda_k)``.
  OmniSafe takes the statistics over the whole rollout, SB3 and this class per minibatch, so
  that lambda = 0 is SB3's PPO update exactly.

The multipliers come from outside: :class:`~vlmsafe_wrappers.sb3.VLMLagrangeCallback` updates its
rule at each rollout's end (after the returns and advantages are computed, before ``train()``)
and hands the values over with :meth:`PPOLag.set_lagrange_multipliers`, so rollout k is trained
with the lambda updated from rollout k (OmniSafe's order). Without the callback lambda stays at
what was last set (0 at first): PPO with a cost critic. Because that is rarely what a user of a
class named PPO-Lagrangian wants, the first update of a model on which
``set_lagrange_multipliers`` was never called warns once (``NoMultiplierWarning``), saying the
lambda it trains with; set the multipliers once yourself (``[0.0]`` included) for a fixed lambda.

Costs: channel 0 is ``info[cost_key]`` (``"cost"`` from ``CostBudget``, or ``"shaped_cost"``
from ``VecVLMShaping(shape_cost=True)``, the Coupled mode); with ``vlm_cost="mean"`` or
``"gated"`` a second channel ``info["vlm_cost"]`` (times ``info["vlm_kappa"]``), for the
two-multiplier rule, whose lambda_2 prices the VLM cost.

Learning rates: the actor and the reward critic as the policy has them (``CriticLRPolicy``
gives the critic its own rate); the cost critic ``cost_critic_lr`` (a float or a schedule),
by default the reward critic's rate. ``actor_lr_decay="linear"`` is OmniSafe's
``linear_lr_decay``: the actor's rate alone falls linearly to 0 over the run's epochs, the
critics' stay (``torch.optim.lr_scheduler.LinearLR(start_factor=1, end_factor=0)`` stepped after
each update, so the update of epoch k, counted from 0, of E runs at ``lr (1 - k / E)``).
Gradients are clipped at ``max_grad_norm`` separately for the policy (as SB3 does) and for the
cost critic.

Importing this module imports stable_baselines3 (and torch).
"""

from __future__ import annotations

import math
import warnings
from typing import Any, Callable, Mapping

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.preprocessing import preprocess_obs
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.utils import FloatSchedule, explained_variance, obs_as_tensor, update_learning_rate
from torch import nn
from torch.nn import functional as F

# CostRolloutBuffer's old home (model zips name the class by this path).
from vlmsafe_wrappers.algos.cost_buffer import CostRolloutBuffer, CostRolloutBufferSamples
from vlmsafe_wrappers.validation import info_number

__all__ = ["CostCritic", "CostRolloutBuffer", "CostRolloutBufferSamples", "NoMultiplierWarning", "PPOLag"]


class NoMultiplierWarning(UserWarning):
    """``PPOLag`` trains with Lagrange multipliers that nothing has set: a fixed lambda, 0 unless loaded.

    Example:
        >>> issubclass(NoMultiplierWarning, UserWarning)
        True
    """

_VLM_COST_MODES = (None, "mean", "gated")


class CostCritic(nn.Module):
    """V_C: its own features extractor, an MLP and a linear head with ``n_costs`` outputs.

    Built like SB3's value side of ``policy`` (its features extractor class and arguments, its
    ``net_arch`` value layers, activation and orthogonal init) but sharing no parameter with it.

    Example:
        >>> from stable_baselines3 import PPO
        >>> policy = PPO("MlpPolicy", "CartPole-v1", device="cpu").policy
        >>> CostCritic(policy, n_costs=1)(th.zeros(3, 4)).shape
        torch.Size([3, 1])
    """

    def __init__(self, policy: Any, n_costs: int) -> None:
        super().__init__()
        self.observation_space = policy.observation_space
        self.normalize_images = policy.normalize_images
        self.features_extractor: BaseFeaturesExtractor = policy.features_extractor_class(
            policy.observation_space, **policy.features_extractor_kwargs)
        arch = policy.net_arch
        layers = arch.get("vf", []) if isinstance(arch, dict) else list(arch or [])
        modules: list[nn.Module] = []
        last = self.features_extractor.features_dim
        for width in layers:
            modules += [nn.Linear(last, width), policy.activation_fn()]
            last = width
        self.mlp = nn.Sequential(*modules)
        self.head = nn.Linear(last, n_costs)
        if policy.ortho_init:
            # SB3's gains: sqrt(2) for the extractor and the MLP, 1 for a value head.
            for module, gain in ((self.features_extractor, math.sqrt(2)), (self.mlp, math.sqrt(2)), (self.head, 1.0)):
                module.apply(lambda m, g=gain: policy.init_weights(m, gain=g))

    def forward(self, obs: th.Tensor) -> th.Tensor:
        features = self.features_extractor(preprocess_obs(obs, self.observation_space, self.normalize_images))
        return self.head(self.mlp(features))


class _CostStepHook:
    """Wraps the user's callback in ``collect_rollouts``: reads each step's costs first, then calls it."""

    def __init__(self, model: "PPOLag", callback: Any, buffer: CostRolloutBuffer) -> None:
        self.model, self.callback, self.buffer = model, callback, buffer
        self.locals: dict[str, Any] = {}

    def on_rollout_start(self) -> None:
        self.callback.on_rollout_start()

    def update_locals(self, locals_: dict[str, Any]) -> None:
        self.locals = locals_
        self.callback.update_locals(locals_)

    def on_step(self) -> bool:
        self.model._stage_step_costs(self.locals, self.buffer)
        return self.callback.on_step()

    def on_rollout_end(self) -> None:
        # SB3 has computed the reward's returns; the costs' are computed here, before the callback
        # updates lambda and train() mixes the advantages.
        with th.no_grad():
            last = self.model.cost_critic(obs_as_tensor(self.locals["new_obs"], self.model.device)).cpu().numpy()
        self.buffer.compute_cost_returns_and_advantage(last, self.locals["dones"])
        self.callback.on_rollout_end()


#: How ``train()`` stops early on ``target_kl``: SB3's per-minibatch check, or OmniSafe's per pass.
KL_STOPS = ("sb3", "omnisafe")

#: The actor's learning rate over a run: as the schedule gives it, or OmniSafe's linear decay to 0.
ACTOR_LR_DECAYS = ("constant", "linear")

#: How many passes the cost critic trains per update: ``n_epochs``, or the policy's (OmniSafe's critics
#: stop with its actor at the KL stop).
COST_CRITIC_PASSES = ("all", "policy")

#: PPOLag's arguments that take one of a few names: the names, and what they mean (for the error).
_CHOICES = {
    "kl_stop": (KL_STOPS, "sb3: stop within a pass when a minibatch's approximate KL exceeds 1.5 target_kl; "
                          "omnisafe: after each full pass, when the mean KL over the rollout's states exceeds target_kl"),
    "actor_lr_decay": (ACTOR_LR_DECAYS, "linear: OmniSafe's linear_lr_decay, the actor's rate falling to 0 over the run"),
    "cost_critic_passes": (COST_CRITIC_PASSES, "all: n_epochs passes per update; policy: as many as the policy ran "
                                               "before its KL stop"),
}


class PPOLag(PPO):
    """PPO-Lagrangian with a cost critic V_C and the advantage ``(A_R - lambda A_C) / (1 + lambda)``.

    See the module docstring for what is added to SB3's PPO and how. Takes every PPO argument,
    plus:

    Args:
        cost_key: the info key of the step's cost (``"cost"``; ``"shaped_cost"`` for Coupled).
        vlm_cost: None (one cost), or ``"mean"`` / ``"gated"`` for a second cost channel
            ``info["vlm_cost"]`` (gated: times ``info["vlm_kappa"]``) for two multipliers.
        cost_critic_lr: the cost critic's learning rate (a float or a schedule of the progress
            remaining); None: the reward critic's (the policy's rate times its ``critic_lr_scale``).
        kl_stop: with ``target_kl``, "sb3" (SB3's PPO: within a pass, stop at the first minibatch
            whose approximate KL exceeds 1.5 ``target_kl``) or "omnisafe" (OmniSafe's: whole
            passes, after each the exact mean KL of the rollout's states against the policy
            before the update; stop once it exceeds ``target_kl``).
        actor_lr_decay: "constant" (the learning-rate schedule as given) or "linear" (OmniSafe's
            ``linear_lr_decay``: the actor's rate times ``1 - k / E`` in the update of epoch k of
            E, the epochs of the ``total_timesteps`` that ``learn()`` was given; the critics keep
            theirs). It needs the actor and the critic in two optimizer groups: ``"MlpPolicy"``
            becomes :class:`~vlmsafe_wrappers.algos.policies.CriticLRPolicy`.
        cost_critic_passes: "all" (``n_epochs`` passes over the rollout each update) or "policy"
            (as many as the policy's update ran before OmniSafe's KL stop, ``kl_stop="omnisafe"``:
            OmniSafe trains both critics inside the actor's passes, so they stop with it).

    ``lagrange_multipliers`` (one per cost channel) is what ``train()`` mixes with; set it with
    :meth:`set_lagrange_multipliers` (``VLMLagrangeCallback`` does, each rollout). Observation
    spaces must be flat (``Box``/``Discrete``; no ``Dict``). ``PPOLag.load`` restores the cost
    critic and its optimizer with the policy.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers as vw
        >>> from vlmsafe_wrappers.sb3 import VLMLagrangeCallback
        >>> env = vw.CostBudget(gym.make("CartPole-v1"), cost_limit=5.0,
        ...                     cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.5))
        >>> model = PPOLag("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, device="cpu")
        >>> _ = model.learn(128, callback=VLMLagrangeCallback(cost_limit=5.0, eta2=0.0))
        >>> model.rollout_buffer.cost_returns.shape, len(model.lagrange_multipliers)
        ((64, 1), 1)
    """

    #: Whether ``train()`` trains the cost critic inside the policy's passes (the first-order subclasses).
    _critics_train_in_policy_passes = False

    def __init__(self, policy: Any, env: Any, *args: Any, cost_key: str = "cost", vlm_cost: str | None = None,
                 cost_critic_lr: float | Callable[[float], float] | None = None, kl_stop: str = "sb3",
                 actor_lr_decay: str = "constant", cost_critic_passes: str = "all", **kwargs: Any) -> None:
        if not isinstance(cost_key, str) or not cost_key:
            raise TypeError(f"cost_key must be a non-empty str (an info key), got {cost_key!r}")
        if vlm_cost not in _VLM_COST_MODES:
            raise ValueError(f"vlm_cost must be one of {_VLM_COST_MODES}, got {vlm_cost!r}")
        for key in ("rollout_buffer_class", "rollout_buffer_kwargs"):
            if kwargs.get(key) is not None:
                raise ValueError(f"PPOLag uses its own CostRolloutBuffer; do not pass {key}")
        self.check_arguments({"cost_critic_lr": cost_critic_lr, "kl_stop": kl_stop, "actor_lr_decay": actor_lr_decay,
                              "cost_critic_passes": cost_critic_passes})
        self.kl_stop = kl_stop
        self.actor_lr_decay = actor_lr_decay
        self.cost_critic_passes = cost_critic_passes
        if actor_lr_decay == "linear" and policy == "MlpPolicy":
            from vlmsafe_wrappers.algos.policies import CriticLRPolicy

            policy = CriticLRPolicy  # its two optimizer groups let the actor's rate move alone
        self.cost_key = cost_key
        self.vlm_cost = vlm_cost
        self.n_costs = 1 if vlm_cost is None else 2
        self.cost_critic_lr = cost_critic_lr
        self.lagrange_multipliers: tuple[float, ...] = (0.0,) * self.n_costs
        # Not saved: a loaded model has no multiplier source until something sets one again.
        self._multipliers_set = False
        self._warned_no_multipliers = False
        kwargs["rollout_buffer_class"] = CostRolloutBuffer
        kwargs["rollout_buffer_kwargs"] = {"n_costs": self.n_costs}
        super().__init__(policy, env, *args, **kwargs)

    @classmethod
    def check_arguments(cls, values: Mapping[str, Any], label: Callable[[str], str] = lambda key: f"PPOLag's {key}",
                        ) -> list[str]:
        """Refuse a value of PPOLag's own arguments outside its range; returns the names checked.

        ``label`` names an argument in the message (the training configuration gives its flag).

        Example:
            >>> PPOLag.check_arguments({"cost_critic_lr": 0})
            Traceback (most recent call last):
            ...
            ValueError: PPOLag's cost_critic_lr must be a number > 0, a schedule, or None (the reward critic's rate), got 0
        """
        lr = values.get("cost_critic_lr")
        if lr is not None and not callable(lr) and not (
                isinstance(lr, (int, float)) and not isinstance(lr, bool) and math.isfinite(lr) and lr > 0):
            raise ValueError(f"{label('cost_critic_lr')} must be a number > 0, a schedule, or None (the reward "
                             f"critic's rate), got {lr!r}")
        defaults = {"kl_stop": "sb3", "actor_lr_decay": "constant",
                    "cost_critic_passes": "policy" if cls._critics_train_in_policy_passes else "all"}
        chosen = {key: values.get(key, default) for key, default in defaults.items()}
        for key, value in chosen.items():
            choices, meaning = _CHOICES[key]
            if value not in choices:
                raise ValueError(f"{label(key)} must be one of {choices} ({meaning}), got {value!r}")
        kl_stop, passes = chosen["kl_stop"], chosen["cost_critic_passes"]
        if cls._critics_train_in_policy_passes:
            if passes != "policy":
                raise ValueError(f"{label('cost_critic_passes')} is 'policy' for {cls.__name__}, whose update trains "
                                 f"both critics inside the policy's passes (OmniSafe's loop), got {passes!r}")
        elif passes == "policy" and kl_stop != "omnisafe":
            raise ValueError(f"{label('cost_critic_passes')} 'policy' counts the whole passes of OmniSafe's KL stop, "
                             f"which SB3's per-minibatch stop does not make (the omnisafe and paper presets set it): "
                             f"set kl_stop 'omnisafe' too, or cost_critic_passes 'all'")
        return ["cost_critic_lr", "kl_stop", "actor_lr_decay", "cost_critic_passes"]

    def _setup_model(self) -> None:
        super()._setup_model()
        # SB3's save writes the tuple as a JSON list; load() sets the attributes before this runs.
        self.lagrange_multipliers = tuple(float(v) for v in self.lagrange_multipliers)
        if isinstance(self.observation_space, spaces.Dict):
            raise TypeError("PPOLag supports flat observation spaces (Box, Discrete), not Dict: its CostRolloutBuffer "
                            "extends SB3's RolloutBuffer, not DictRolloutBuffer")
        self.cost_critic = CostCritic(self.policy, self.n_costs).to(self.device)
        self.cost_critic_optimizer = self.policy.optimizer_class(
            self.cost_critic.parameters(), lr=self._cost_lr(1.0), **self.policy.optimizer_kwargs)
        groups = self.policy.optimizer.param_groups
        if self.actor_lr_decay == "linear" and not (len(groups) == 2 and all("lr_scale" in g for g in groups)):
            raise ValueError(f"actor_lr_decay 'linear' decays the actor's learning rate alone (OmniSafe's "
                             f"linear_lr_decay), which needs the actor and the critic in two optimizer groups; "
                             f"{type(self.policy).__name__} has {len(groups)}: use 'MlpPolicy' (PPOLag then builds "
                             f"CriticLRPolicy) or vlmsafe_wrappers.algos.policies.CriticLRPolicy")

    # ------------------------------------------------------------------ the multipliers

    def set_lagrange_multipliers(self, values: Any) -> None:
        """The lambdas ``train()`` mixes with, one per cost channel, each finite and >= 0.

        Example:
            >>> model = PPOLag("MlpPolicy", "CartPole-v1", device="cpu")  # doctest: +SKIP
            >>> model.set_lagrange_multipliers([0.5])  # doctest: +SKIP
        """
        values = tuple(float(v) for v in values)
        if len(values) != self.n_costs:
            raise ValueError(f"PPOLag has {self.n_costs} cost channel(s) ({self._channel_names()}), so it needs "
                             f"{self.n_costs} multiplier(s), got {values}")
        if not all(math.isfinite(v) and v >= 0.0 for v in values):
            raise ValueError(f"Lagrange multipliers must be finite and >= 0, got {values}")
        self.lagrange_multipliers = values
        self._multipliers_set = True

    def _channel_names(self) -> str:
        names = [f"info[{self.cost_key!r}]"]
        if self.vlm_cost is not None:
            names.append("info['vlm_kappa'] * info['vlm_cost']" if self.vlm_cost == "gated" else "info['vlm_cost']")
        return ", ".join(names)

    # ------------------------------------------------------------------ rollouts

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps) -> bool:
        return super().collect_rollouts(env, _CostStepHook(self, callback, rollout_buffer), rollout_buffer,
                                        n_rollout_steps)

    def _read_cost(self, info: dict, key: str, env_index: int) -> float:
        if key not in info:
            hint = {"shaped_cost": "wrap the VecEnv with VecVLMShaping(shape_cost=True)",
                    "vlm_cost": "wrap the envs with VLMScore or the VecEnv with VecVLMScore",
                    "vlm_kappa": "give VLMScore / VecVLMScore a ConfidenceGate"}.get(
                key, "wrap each env with vlmsafe_wrappers.CostBudget, or pass cost_key= the key your env uses")
            raise KeyError(f"PPOLag needs info[{key!r}] on every step for its cost critic, but env {env_index} has "
                           f"none at step {self.num_timesteps}; {hint}. Info keys: {sorted(info)}")
        return info_number(info[key], key, f" (env {env_index})")

    def _step_costs(self, infos: list[dict]) -> np.ndarray:
        costs = np.empty((len(infos), self.n_costs), dtype=np.float64)
        for i, info in enumerate(infos):
            costs[i, 0] = self._read_cost(info, self.cost_key, i)
            if self.vlm_cost is not None:
                vlm = self._read_cost(info, "vlm_cost", i)
                costs[i, 1] = vlm * self._read_cost(info, "vlm_kappa", i) if self.vlm_cost == "gated" else vlm
        if (costs[:, 0] < 0.0).any():
            raise ValueError(f"info[{self.cost_key!r}] must be >= 0 (a cost), got {costs[:, 0].tolist()}")
        return costs

    def _stage_step_costs(self, locals_: dict[str, Any], buffer: CostRolloutBuffer) -> None:
        infos, dones = locals_["infos"], locals_["dones"]
        costs = self._step_costs(infos)
        # SB3's collect_rollouts made this step's observation a tensor for the policy: V_C reads the same one.
        obs = locals_.get("obs_tensor")
        if not isinstance(obs, th.Tensor):
            obs = obs_as_tensor(self._last_obs, self.device)
        with th.no_grad():
            values = self.cost_critic(obs).cpu().numpy()
            # The timeout bootstrap SB3 applies to rewards (GH issue #633), on the costs.
            for idx, done in enumerate(dones):
                if done and infos[idx].get("terminal_observation") is not None \
                        and infos[idx].get("TimeLimit.truncated", False):
                    terminal_obs = self.policy.obs_to_tensor(infos[idx]["terminal_observation"])[0]
                    costs[idx] += self.gamma * self.cost_critic(terminal_obs)[0].cpu().numpy()
        buffer.stage_costs(costs, values)

    # ------------------------------------------------------------------ training

    def _cost_lr(self, progress_remaining: float) -> float:
        if self.cost_critic_lr is None:
            return self.lr_schedule(progress_remaining) * getattr(self.policy, "critic_lr_scale", 1.0)
        return FloatSchedule(self.cost_critic_lr)(progress_remaining)

    def train(self) -> None:
        """PPO's update on the mixed advantage, then the cost critic's regression on the cost returns."""
        if not self._multipliers_set and not self._warned_no_multipliers:
            self._warned_no_multipliers = True
            # stacklevel 4: train() <- OnPolicyAlgorithm.learn <- PPO.learn <- the caller of learn().
            warnings.warn(
                f"PPOLag is training with lambda = {list(self.lagrange_multipliers)}, which nothing has set: without "
                f"a multiplier source it is PPO with a cost critic that never enters the update. Pass "
                f"callback=vlmsafe_wrappers.sb3.VLMLagrangeCallback(cost_limit=...) to learn() (it updates lambda "
                f"each rollout), or call set_lagrange_multipliers() yourself for a fixed lambda",
                NoMultiplierWarning, stacklevel=4)
        buffer: CostRolloutBuffer = self.rollout_buffer  # type: ignore[assignment]
        normalize = self.normalize_advantage
        buffer.mix = (np.asarray(self.lagrange_multipliers, dtype=np.float64), normalize)
        # The mix normalizes A_R and A_C before it combines them (OmniSafe's order), so PPO must not
        # normalize the combination again.
        self.normalize_advantage = False
        self._decay_actor_lr()
        passes = self.n_epochs
        try:
            if self.kl_stop == "omnisafe" and self.target_kl is not None:
                passes = self._train_passes_until_kl(buffer)
            else:
                super().train()
        finally:
            self.normalize_advantage = normalize
            buffer.mix = None
        self._train_cost_critic(buffer, passes if self.cost_critic_passes == "policy" else self.n_epochs)

    def _decay_actor_lr(self) -> None:
        """With ``actor_lr_decay="linear"``, scale the actor's group to OmniSafe's ``1 - k / E`` for this update.

        ``learn()`` has just collected epoch k's rollout (``num_timesteps = (k + 1)`` rollouts), and
        ``_total_timesteps`` is E rollouts (a resume's ``learn`` is given the steps left, with
        ``reset_num_timesteps=False``, so E is the run's). ``CriticLRPolicy`` multiplies each group's
        rate by its ``lr_scale`` inside the optimizer step; group 0 is the actor's.
        """
        if self.actor_lr_decay != "linear":
            return
        done_before = self.num_timesteps - self.n_steps * self.n_envs
        factor = 1.0 - done_before / self._total_timesteps
        self.policy.optimizer.param_groups[0]["lr_scale"] = factor
        self.logger.record("train/actor_learning_rate", self.lr_schedule(self._current_progress_remaining) * factor)

    def _train_passes_until_kl(self, buffer: CostRolloutBuffer) -> int:
        """OmniSafe's early stop: whole passes of PPO's update, each followed by the exact KL check.

        After every full pass over the rollout (SB3's ``train()`` with one epoch and no KL stop of
        its own), ``KL(pi_old || pi)`` summed over action dimensions and averaged over the rollout's
        states; the update stops once it exceeds ``target_kl`` (OmniSafe's ``_update``).
        """
        obs = th.as_tensor(buffer.observations.reshape(-1, *buffer.obs_shape), device=self.device)
        with th.no_grad():
            old = self.policy.get_distribution(obs).distribution
        n_epochs, target_kl = self.n_epochs, self.target_kl
        self.n_epochs, self.target_kl = 1, None
        passes, kl = 0, 0.0
        try:
            for passes in range(1, n_epochs + 1):
                super().train()
                with th.no_grad():
                    new = self.policy.get_distribution(obs).distribution
                    kl = th.distributions.kl_divergence(old, new)
                    kl = float((kl.sum(-1) if kl.dim() > 1 else kl).mean())
                if kl > target_kl:
                    break
        finally:
            self.n_epochs, self.target_kl = n_epochs, target_kl
        self.logger.record("train/kl_passes", passes)
        self.logger.record("train/kl_after_update", kl)
        return passes

    def _train_cost_critic(self, buffer: CostRolloutBuffer, passes: int | None = None) -> None:
        """``passes`` passes (``n_epochs`` if None) of MSE regression of V_C on the cost returns."""
        lr = self._cost_lr(self._current_progress_remaining)
        update_learning_rate(self.cost_critic_optimizer, lr)
        self.cost_critic.train()
        # The minibatches of buffer.get (the same RNG draws), with only the two fields this loop reads
        # made tensors, and the parameter list walked once: at 2 x 64 MLPs these were a fifth of its time.
        parameters = list(self.cost_critic.parameters())
        optimizer = self.cost_critic_optimizer
        losses = []
        for _ in range(self.n_epochs if passes is None else passes):
            for indices in buffer.minibatch_indices(self.batch_size):
                observations = buffer.batch_tensor(buffer.observations[indices])
                cost_returns = buffer.batch_tensor(buffer.cost_returns[indices])
                loss = F.mse_loss(self.cost_critic(observations), cost_returns)
                optimizer.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(parameters, self.max_grad_norm)
                optimizer.step()
                losses.append(loss.item())
        self.cost_critic.eval()
        self.logger.record("train/cost_value_loss", float(np.mean(losses)))
        self.logger.record("train/cost_critic_passes", self.n_epochs if passes is None else passes)
        self.logger.record("train/cost_learning_rate", lr)
        self.logger.record("train/cost_explained_variance",
                           float(explained_variance(buffer.cost_values[:, 0], buffer.cost_returns[:, 0])))
        for k, lam in enumerate(self.lagrange_multipliers):
            self.logger.record("train/lagrange_multiplier" + ("" if k == 0 else f"_{k}"), lam)

    # ------------------------------------------------------------------ save / load

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, others = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic", "cost_critic_optimizer"], others

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "cost_critic", "cost_critic_optimizer", "_multipliers_set",
                "_warned_no_multipliers"]
