"""CPO (Achiam et al. 2017) on sb3-contrib's TRPO: a cost critic and the cost-constrained trust-region step.

Each update solves, around the current policy parameters theta_k, the local problem

    maximize_x  g^T x    subject to   c + b^T x <= 0   and   1/2 x^T H x <= delta

with g the gradient of the reward surrogate ``mean(ratio * A_R)``, b the gradient of the cost
surrogate ``mean(ratio * A_C)``, H the Fisher matrix (KL Hessian, via Hessian-vector products),
delta the KL budget (``target_kl``) and c how far the current policy is over the cost budget.
With ``x = H^-1 g`` and ``p = H^-1 b`` (conjugate gradient), ``q = g^T x``, ``r = g^T p``,
``s = b^T p``, the step is found from the problem's two-variable dual (:func:`cpo_direction`),
then a backtracking line search (:func:`cpo_line_search`) shrinks it until the true KL, the
cost surrogate and (in the feasible cases) the reward surrogate are acceptable.

The math lives in plain functions so it can be checked on small problems with known solutions;
the :class:`CPO` algorithm is sb3-contrib's ``TRPO`` with those functions in its ``train`` and a
second value network for the cost. Importing this module imports torch, SB3 and sb3-contrib.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass
from functools import partial
from typing import Any, Callable, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from vlmsafe_wrappers._optional import require

TRPO = require("sb3_contrib", "sb3", "CPO (built on sb3-contrib's TRPO)").TRPO
from sb3_contrib.common.utils import conjugate_gradient_solver  # noqa: E402
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.distributions import kl_divergence
from stable_baselines3.common.utils import explained_variance, obs_as_tensor
from torch import nn
from torch.nn import functional as F

# CostRolloutBuffer's old home too (model zips name the class by this path).
from vlmsafe_wrappers.algos.cost_buffer import CostRolloutBuffer
from vlmsafe_wrappers.validation import check_positive_finite, check_positive_int, info_number

__all__ = ["CPO", "CPOStep", "CostRolloutBuffer", "CASES", "cpo_direction", "cpo_step", "cpo_line_search"]

#: The five cases of the CPO step (numbered as in Achiam's and OmniSafe's code).
CASES = {
    4: "no cost gradient, current policy feasible: the TRPO step",
    3: "feasible, the whole trust region satisfies the constraint: the TRPO step",
    2: "feasible, the constraint cuts the trust region: the dual solution",
    1: "infeasible, but part of the trust region is feasible: the dual solution (recovery)",
    0: "infeasible, no feasible point in the trust region: the pure cost-decrease step",
}
_EPS = 1e-8
COST_NORMALIZATIONS = ("episode_length", "none")


def _real(v: Any) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(float(v))


def _integer(v: Any, minimum: int) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= minimum


#: The range of each argument CPO checks itself (its own and the TRPO step's, which sb3-contrib
#: takes unchecked): (check, the range in words).
CPO_ARGUMENT_RANGES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "target_kl": (lambda v: _real(v) and v > 0, "a number > 0 (the trust region's KL radius delta)"),
    "cg_max_steps": (lambda v: _integer(v, 1), "an integer >= 1"),
    "cg_damping": (lambda v: _real(v) and v >= 0, "a number >= 0"),
    "line_search_shrinking_factor": (lambda v: _real(v) and 0 < v < 1,
                                     "in (0, 1) (each backtracking try shrinks the step by it)"),
    "line_search_max_iter": (lambda v: _integer(v, 1), "an integer >= 1"),
    "n_critic_updates": (lambda v: _integer(v, 1), "an integer >= 1"),
    "sub_sampling_factor": (lambda v: _integer(v, 1), "an integer >= 1"),
    "cost_normalization": (lambda v: v in COST_NORMALIZATIONS, f"one of {COST_NORMALIZATIONS}"),
    "cost_net_arch": (lambda v: v is None or (isinstance(v, (list, tuple)) and all(_integer(n, 1) for n in v)),
                      "None (the policy's value-network sizes) or a list of positive layer widths"),
    "cost_learning_rate": (lambda v: v is None or (_real(v) and v > 0), "a number > 0, or None (learning_rate)"),
}


@dataclass(frozen=True)
class CPOStep:
    """The full step of one CPO update (before the line search shrinks it).

    Attributes:
        direction: the step x in parameter space (same shape and dtype as g).
        case: the key of :data:`CASES` that produced it.
        lambda_star, nu_star: the dual variables of the trust region and of the cost constraint.
        q, r, s: ``g^T H^-1 g``, ``g^T H^-1 b``, ``b^T H^-1 b``. c: the constraint value used.

    Example:
        >>> import torch
        >>> step = cpo_direction(torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0]),
        ...                      torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0]), c=-10.0, target_kl=0.5)
        >>> step.case, step.direction.tolist()
        (3, [1.0, 0.0])
    """

    direction: th.Tensor
    case: int
    lambda_star: float
    nu_star: float
    q: float
    r: float
    s: float
    c: float


def cpo_direction(g: th.Tensor, b: th.Tensor, x: th.Tensor, p: th.Tensor, c: float, target_kl: float) -> CPOStep:
    """Solve the CPO step from ``x = H^-1 g`` and ``p = H^-1 b`` (the problem in the module docstring).

    Dual (maximization form): ``max_{lam > 0, nu >= 0} -(q - 2 nu r + nu^2 s) / (2 lam) + nu c - lam delta``,
    primal from dual ``x* = (x - nu* p) / lam*``. For a fixed lam the best nu is
    ``(lam c + r)_+ / s``; substituting gives two concave functions of lam,
    ``f_a = -(A / lam + B lam) / 2 + r c / s`` where nu > 0 (``A = q - r^2/s``, ``B = 2 delta - c^2/s``)
    and ``f_b = -(q / lam + 2 delta lam) / 2`` where nu = 0, on the two sides of ``lam = -r / c``;
    each is maximized on its side and the better one wins. (OmniSafe and safety-starter-agents
    write ``nu = (lam c - r)_+ / s`` and the boundary ``r / c``: there g is the gradient of the
    *loss*, so their r is minus this one.)

    Args:
        g, b: reward and cost surrogate gradients (1-D). x, p: ``H^-1 g`` and ``H^-1 b``.
        c: the constraint value (> 0: the current policy is over budget).
        target_kl: delta, the trust-region size ``1/2 x^T H x <= delta``.

    Example:
        >>> import torch
        >>> g, b = torch.tensor([1.0, 1.0]), torch.tensor([1.0, 0.0])   # H = I, constraint x_0 <= 0.5
        >>> step = cpo_direction(g, b, g, b, c=-0.5, target_kl=0.5)
        >>> step.case, [round(v, 4) for v in step.direction.tolist()]
        (2, [0.5, 0.866])
    """
    c = float(c)
    delta = check_positive_finite(target_kl, "target_kl")
    if not math.isfinite(c):
        raise ValueError(f"the constraint value c must be finite, got {c}")
    q, r, s = float(g @ x), float(g @ p), float(b @ p)
    for name, value in (("q", q), ("r", r), ("s", s)):
        if not math.isfinite(value):
            raise ValueError(f"CPO step: {name} = {value} is not finite (conjugate gradient diverged?)")
    if q < -_EPS or s < -_EPS:
        raise ValueError(f"CPO step: q = {q} and s = {s} must be >= 0 for a positive-definite H")

    def trpo(case: int) -> CPOStep:
        if q <= _EPS:  # no reward gradient: nothing to gain, stay
            return CPOStep(th.zeros_like(x), case, 0.0, 0.0, q, r, s, c)
        lam = math.sqrt(q / (2.0 * delta))
        return CPOStep(x / lam, case, lam, 0.0, q, r, s, c)

    if float(b @ b) <= _EPS or s <= _EPS:
        if c < 0:
            return trpo(4)
        raise ValueError(
            f"CPO step: the policy is over the cost budget (c = {c:.4g}) but the cost surrogate has no gradient "
            f"(|b|^2 = {float(b @ b):.3g}); the cost advantages are all equal, so no step can lower the cost"
        )
    A = max(q - r * r / s, 0.0)  # >= 0 by Cauchy-Schwarz in the H^-1 metric; clipped against rounding
    B = 2.0 * delta - c * c / s
    if c < 0 and B < 0:
        return trpo(3)
    if c >= 0 and B < 0:
        nu = math.sqrt(2.0 * delta / s)
        return CPOStep(-nu * p, 0, 0.0, nu, q, r, s, c)
    case = 2 if c < 0 else 1

    def f_a(lam: float) -> float:
        return -0.5 * (A / lam + B * lam) + r * c / s

    def f_b(lam: float) -> float:
        return -0.5 * (q / lam + 2.0 * delta * lam)

    lam_a_free = math.sqrt(A / B) if B > _EPS else math.inf
    lam_b_free = math.sqrt(q / (2.0 * delta))
    # The half-lines where nu* > 0 ("a") and nu* = 0 ("b"): lam c + r > 0 or <= 0.
    if c != 0:
        mid = -r / c
        if c < 0:
            region_a = (0.0, mid) if mid > 0 else None
            region_b = (max(mid, 0.0), math.inf)
        else:
            region_a = (max(mid, 0.0), math.inf)
            region_b = (0.0, mid) if mid > 0 else None
    else:
        region_a, region_b = ((0.0, math.inf), None) if r > 0 else (None, (0.0, math.inf))
    candidates = []
    for region, free, f in ((region_a, lam_a_free, f_a), (region_b, lam_b_free, f_b)):
        if region is None:
            continue
        lam = min(max(free, region[0]), region[1])
        lam = max(lam, _EPS)
        if math.isfinite(lam):
            candidates.append((f(lam), lam, f is f_a))
    if not candidates:
        raise ValueError(f"CPO step: no finite dual solution (q={q}, r={r}, s={s}, c={c}, A={A}, B={B})")
    _, lam, on_a = max(candidates, key=lambda t: t[0])
    if on_a:
        nu = max(lam * c + r, 0.0) / s
        # (x - nu p) / lam written so that g parallel to b (A -> 0, lam -> 0) stays finite.
        direction = (x - (r / s) * p) / lam - (c / s) * p
    else:
        nu = 0.0
        direction = x / lam
    return CPOStep(direction, case, lam, nu, q, r, s, c)


def cpo_step(g: th.Tensor, b: th.Tensor, c: float, target_kl: float, hvp: Callable[[th.Tensor], th.Tensor],
             cg_max_steps: int = 15) -> tuple[CPOStep, th.Tensor, th.Tensor]:
    """``H^-1 g`` and ``H^-1 b`` by conjugate gradient (``hvp(v) = H v``), then :func:`cpo_direction`.

    Returns the step and the two solves ``(step, x, p)``.

    Example:
        >>> import torch
        >>> h = torch.tensor([2.0, 0.5])
        >>> step, x, p = cpo_step(torch.tensor([1.0, 1.0]), torch.tensor([0.0, 1.0]), c=-100.0,
        ...                       target_kl=0.01, hvp=lambda v: h * v)
        >>> [round(v, 5) for v in x.tolist()], step.case   # CG starts from 1e-4 noise: float32 rounding
        ([0.5, 2.0], 3)
    """
    x = conjugate_gradient_solver(hvp, g, max_iter=cg_max_steps)
    # sb3-contrib's solver starts from a little torch noise; the cost solve draws it from a fork of the
    # RNG, so the random stream (and with an inactive constraint, the whole run) stays TRPO's.
    with th.random.fork_rng(devices=[b.device] if b.is_cuda else []):
        p = conjugate_gradient_solver(hvp, b, max_iter=cg_max_steps)
    return cpo_direction(g, b, x, p, c, target_kl), x, p


def cpo_line_search(evaluate: Callable[[float], tuple[float, float, float]], case: int, c: float, target_kl: float,
                    max_iter: int = 10, shrink: float = 0.8) -> tuple[float, int]:
    """Backtrack along the step until it is acceptable; returns ``(fraction, tries)``, fraction 0 if none was.

    ``evaluate(frac)`` returns ``(kl, reward_gain, cost_change)`` at ``theta_k + frac * step``: the
    mean KL to the old policy and the changes of the reward and cost surrogates. A fraction is
    accepted when the KL is within ``target_kl``, the cost surrogate rises by at most
    ``max(-c, 0)`` (the slack left under the budget; none when over it), and, in the feasible
    cases (``case >= 2``), the reward surrogate does not fall. The recovery cases (0, 1) only
    look at KL and cost, as in Achiam's and OmniSafe's code.

    Example:
        >>> frac, tries = cpo_line_search(lambda f: (0.04 * f * f, f, 0.0), case=3, c=-1.0, target_kl=0.01)
        >>> round(frac, 4), tries
        (0.4096, 5)
    """
    frac = 1.0
    for attempt in range(1, max_iter + 1):
        kl, gain, cost_change = (float(v) for v in evaluate(frac))
        if (math.isfinite(kl) and math.isfinite(gain) and math.isfinite(cost_change)
                and kl <= target_kl and cost_change <= max(-c, 0.0) and (case < 2 or gain >= 0.0)):
            return frac, attempt
        frac *= shrink
    return 0.0, max_iter


# --------------------------------------------------------------------------- the cost critic


class CostCritic(nn.Module):
    """V_C(s): a features extractor of the policy's kind and an MLP to one value.

    Example:
        >>> from gymnasium import spaces
        >>> from stable_baselines3.common.torch_layers import FlattenExtractor
        >>> space = spaces.Box(-1, 1, (3,))
        >>> critic = CostCritic(space, FlattenExtractor(space), net_arch=[8], activation_fn=th.nn.Tanh)
        >>> critic(th.zeros(5, 3)).shape
        torch.Size([5])
    """

    def __init__(self, observation_space: spaces.Space, features_extractor: nn.Module, net_arch: list[int],
                 activation_fn: type[nn.Module], normalize_images: bool = True) -> None:
        super().__init__()
        self.observation_space = observation_space
        self.normalize_images = normalize_images
        self.features_extractor = features_extractor
        layers: list[nn.Module] = []
        width = features_extractor.features_dim
        for size in net_arch:
            layers += [nn.Linear(width, size), activation_fn()]
            width = size
        layers.append(nn.Linear(width, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: th.Tensor) -> th.Tensor:
        from stable_baselines3.common.preprocessing import preprocess_obs

        features = self.features_extractor(preprocess_obs(obs, self.observation_space, self.normalize_images))
        return self.net(features).flatten()


# --------------------------------------------------------------------------- the algorithm


class CPO(TRPO):
    """Constrained Policy Optimization: sb3-contrib's TRPO with a cost critic and the CPO step.

    Per rollout: the cost of each step is read from ``info[cost_key]`` (``CostBudget`` writes
    ``"cost"``; the coupled methods read ``"shaped_cost"``), the cost critic V_C gives GAE cost
    advantages (centred, not scaled: the constraint is in cost units), and the policy takes the
    step of :func:`cpo_step` with ``c = J_C - d``, J_C the mean cost of the episodes that
    finished during the rollout (the last rollout's J_C when none did; before any episode has
    finished, the running episodes' cost so far, a lower bound). ``cost_normalization="episode_length"``
    (default) divides c by the mean length of those episodes, which puts it in the per-step
    units of the cost surrogate ``mean(ratio * A_C)`` (safety-starter-agents' CPO does this);
    ``"none"`` uses ``J_C - d`` as it is (OmniSafe's CPO). Then :func:`cpo_line_search`, then
    ``n_critic_updates`` epochs of both critics (the cost critic has its own Adam optimizer,
    learning rate ``cost_learning_rate``, default TRPO's critic learning rate).

    The reward path is TRPO's: reward advantages are standardized (``normalize_advantage``),
    and the VLM methods shape the reward before it gets here (``VecVLMShaping``).

    Args:
        policy, env, and TRPO's keyword arguments (``target_kl`` is delta, ``cg_max_steps``,
        ``line_search_max_iter``, ``line_search_shrinking_factor``, ...).
        cost_limit: the budget d (per episode).
        cost_key: the info key of each step's cost.
        cost_window: J_C (and the mean length) over the last this many finished episodes, across
            rollouts (OmniSafe's CPO: ``Metrics/EpCost``, over 50 episodes in the code of its published
            benchmark, ``window_lens: 100`` since 2024-05); None:
            the rollout's own episodes, as above. ``cpo/ep_cost_source`` is then 3.
        cost_normalization: ``"episode_length"`` or ``"none"`` (see above).
        cost_net_arch: hidden layer sizes of V_C (default: the policy's value network sizes).
        cost_learning_rate: Adam learning rate of V_C (default: ``learning_rate``).

    Logs ``cpo/case``, ``cpo/lambda_star``, ``cpo/nu_star``, ``cpo/q``, ``cpo/r``, ``cpo/s``,
    ``cpo/c``, ``cpo/ep_cost``, ``cpo/step_fraction``, ``cpo/line_search_tries`` and
    ``train/cost_value_loss`` beside TRPO's ``train/*`` keys.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers as vw
        >>> env = vw.CostBudget(gym.make("CartPole-v1"), cost_limit=5.0,
        ...                     cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.5))
        >>> model = CPO("MlpPolicy", env, cost_limit=5.0, n_steps=64, batch_size=64, seed=0)
        >>> _ = model.learn(128)
        >>> model.last_step.case in CASES
        True
    """

    policy_aliases: ClassVar[dict[str, type]] = TRPO.policy_aliases

    @classmethod
    def check_arguments(cls, values: dict[str, Any], label: Callable[[str], str] = lambda key: f"CPO's {key}",
                        ) -> list[str]:
        """Refuse a value outside ``CPO_ARGUMENT_RANGES``; returns the names checked (others are SB3's).

        ``label`` names an argument in the message (the training configuration gives its flag).

        Example:
            >>> CPO.check_arguments({"line_search_shrinking_factor": 1.5})
            Traceback (most recent call last):
            ...
            ValueError: CPO's line_search_shrinking_factor must be in (0, 1) (each backtracking try shrinks the step by it), got 1.5
        """
        for key, (check, valid) in CPO_ARGUMENT_RANGES.items():
            if key in values and not check(values[key]):
                raise ValueError(f"{label(key)} must be {valid}, got {values[key]!r}")
        return list(CPO_ARGUMENT_RANGES)

    # TRPO's arguments are spelled out (not **kwargs) so that tools reading the signature, such as
    # the training configuration files, see them; cost_limit and cost_key come last, keyword-only.
    def __init__(
        self,
        policy: Any,
        env: Any,
        learning_rate: float | Callable[[float], float] = 1e-3,
        n_steps: int = 2048,
        batch_size: int = 128,
        gamma: float = 0.99,
        cg_max_steps: int = 15,
        cg_damping: float = 0.1,
        line_search_shrinking_factor: float = 0.8,
        line_search_max_iter: int = 10,
        n_critic_updates: int = 10,
        gae_lambda: float = 0.95,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        rollout_buffer_class: type[RolloutBuffer] | None = None,
        rollout_buffer_kwargs: dict[str, Any] | None = None,
        normalize_advantage: bool = True,
        target_kl: float = 0.01,
        sub_sampling_factor: int = 1,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        cost_normalization: str = "episode_length",
        cost_net_arch: list[int] | None = None,
        cost_learning_rate: float | None = None,
        *,
        cost_limit: float = 25.0,
        cost_key: str = "cost",
        cost_window: int | None = None,
    ) -> None:
        kwargs = dict(
            learning_rate=learning_rate, n_steps=n_steps, batch_size=batch_size, gamma=gamma,
            cg_max_steps=cg_max_steps, cg_damping=cg_damping, line_search_shrinking_factor=line_search_shrinking_factor,
            line_search_max_iter=line_search_max_iter, n_critic_updates=n_critic_updates, gae_lambda=gae_lambda,
            use_sde=use_sde, sde_sample_freq=sde_sample_freq, rollout_buffer_class=rollout_buffer_class,
            rollout_buffer_kwargs=rollout_buffer_kwargs, normalize_advantage=normalize_advantage, target_kl=target_kl,
            sub_sampling_factor=sub_sampling_factor, stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log, policy_kwargs=policy_kwargs, verbose=verbose, seed=seed, device=device,
        )
        self.cost_limit = check_positive_finite(cost_limit, "cost_limit")
        if not isinstance(cost_key, str) or not cost_key:
            raise TypeError(f"cost_key must be a non-empty str (an info key), got {cost_key!r}")
        self.check_arguments({**kwargs, "cost_normalization": cost_normalization, "cost_net_arch": cost_net_arch,
                              "cost_learning_rate": cost_learning_rate})
        if kwargs.get("rollout_buffer_class") not in (None, CostRolloutBuffer):
            raise ValueError("CPO stores costs in its own CostRolloutBuffer; leave rollout_buffer_class unset")
        if cost_learning_rate is not None:
            cost_learning_rate = float(cost_learning_rate)
        self.cost_key = cost_key
        self.cost_window = None if cost_window is None else check_positive_int(cost_window, "cost_window")
        self.cost_normalization = cost_normalization
        self.cost_net_arch = None if cost_net_arch is None else [int(n) for n in cost_net_arch]
        self.cost_learning_rate = cost_learning_rate
        self.last_step: CPOStep | None = None
        self._running_cost: np.ndarray | None = None  # each env's cost so far this episode
        self._running_len: np.ndarray | None = None
        self._rollout_episodes: list[tuple[float, int]] = []  # (cost, length) of episodes finished this rollout
        self._last_episode_cost: tuple[float, float] | None = None  # (J_C, mean length) of the last estimate
        self._window_episodes: list[tuple[float, int]] = []  # with cost_window: the last episodes before this rollout
        kwargs["rollout_buffer_class"] = CostRolloutBuffer
        super().__init__(policy, env, _init_setup_model=False, **kwargs)
        if isinstance(getattr(self, "observation_space", None), spaces.Dict):  # None while SB3's load builds it
            raise ValueError("CPO supports Box, Discrete, MultiDiscrete and MultiBinary observations, not Dict")
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()
        net_arch = self.cost_net_arch
        if net_arch is None:
            arch = self.policy.net_arch
            net_arch = list(arch.get("vf", [64, 64])) if isinstance(arch, dict) else list(arch)
        # Built on a fork of torch's RNG so that the policy samples the same actions as TRPO with the
        # same seed: with an inactive constraint CPO's update is TRPO's, and a test holds it to that.
        with th.random.fork_rng(devices=[]):
            self.cost_critic = CostCritic(self.observation_space, self.policy.make_features_extractor(), net_arch,
                                          self.policy.activation_fn, self.policy.normalize_images).to(self.device)
        lr = self.cost_learning_rate if self.cost_learning_rate is not None else self.lr_schedule(1.0)
        self.cost_optimizer = th.optim.Adam(self.cost_critic.parameters(), lr=lr)

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return state_dicts + ["cost_critic", "cost_optimizer"], variables

    def _setup_learn(self, total_timesteps: int, callback: Any = None, reset_num_timesteps: bool = True,
                     tb_log_name: str = "run", progress_bar: bool = False):
        resets = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        n_envs = self.env.num_envs
        if resets or self._running_cost is None or len(self._running_cost) != n_envs:
            self._running_cost = np.zeros(n_envs, dtype=np.float64)
            self._running_len = np.zeros(n_envs, dtype=np.int64)
            self._rollout_episodes = []
        return result

    # SB3's collect_rollouts calls _update_info_buffer(infos, dones) after callback.on_step() and
    # before rollout_buffer.add() of the same step: the one hook where a step's infos meet the
    # buffer slot it will fill, without copying collect_rollouts. The buffer's add refuses a step
    # whose cost was not staged, so a change of that order in SB3 fails loudly instead of training
    # on zeros.
    def _update_info_buffer(self, infos: list[dict[str, Any]], dones: np.ndarray | None = None) -> None:
        super()._update_info_buffer(infos, dones)
        if dones is None or not isinstance(self.rollout_buffer, CostRolloutBuffer):
            return
        costs = np.array([self._read_cost(info, i) for i, info in enumerate(infos)], dtype=np.float64)
        self._running_cost += costs
        self._running_len += 1
        targets = costs.copy()
        for i in np.flatnonzero(dones):
            self._rollout_episodes.append((float(self._running_cost[i]), int(self._running_len[i])))
            self._running_cost[i] = 0.0
            self._running_len[i] = 0
            info = infos[i]
            if info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
                # A time-out is not the end of the cost stream: bootstrap with V_C, as SB3 does for rewards.
                terminal = self.policy.obs_to_tensor(info["terminal_observation"])[0]
                with th.no_grad():
                    targets[i] += self.gamma * float(self.cost_critic(terminal)[0])
        self.rollout_buffer.stage_costs(targets[:, None])

    def _read_cost(self, info: dict[str, Any], index: int) -> float:
        if self.cost_key not in info:
            raise KeyError(
                f"CPO reads each step's cost from info[{self.cost_key!r}], which env {index} did not provide; wrap "
                f"each env with vlmsafe_wrappers.CostBudget (inside the VecEnv), or pass cost_key= the info key of "
                f"your env's cost. Info keys seen: {sorted(info)}"
            )
        return info_number(info[self.cost_key], self.cost_key, f" (env {index})")

    def episode_cost_estimate(self) -> tuple[float, float, str]:
        """(J_C, mean episode length, source) for the constraint of the coming update (see the class docstring)."""
        if self.cost_window is not None:
            window = self._cost_window_after_rollout()
            if window:
                costs, lengths = zip(*window)
                return float(np.mean(costs)), float(np.mean(lengths)), "window"
        elif self._rollout_episodes:
            costs, lengths = zip(*self._rollout_episodes)
            estimate = (float(np.mean(costs)), float(np.mean(lengths)))
            self._last_episode_cost = estimate
            return (*estimate, "finished")
        if self._last_episode_cost is not None:  # SB3's save turns the tuple into a list
            ep_cost, ep_len = self._last_episode_cost
            return float(ep_cost), float(ep_len), "previous"
        return float(np.mean(self._running_cost)), float(max(np.mean(self._running_len), 1.0)), "running"

    def _cost_window_after_rollout(self) -> list[tuple[float, int]]:
        # SB3's save turns the pairs into lists.
        window = [(float(c), int(n)) for c, n in self._window_episodes] + list(self._rollout_episodes)
        return window[-self.cost_window:]

    def constraint_value(self) -> float:
        """c = J_C - d, divided by the mean episode length with ``cost_normalization="episode_length"``."""
        ep_cost, ep_len, _ = self.episode_cost_estimate()
        c = ep_cost - self.cost_limit
        return c / max(ep_len, 1.0) if self.cost_normalization == "episode_length" else c

    def _cost_values_of_buffer(self) -> tuple[np.ndarray, np.ndarray]:
        buffer = self.rollout_buffer
        obs = buffer.observations.reshape(buffer.buffer_size * buffer.n_envs, *buffer.obs_shape)
        with th.no_grad():
            values = self.cost_critic(obs_as_tensor(obs, self.device)).cpu().numpy()
            last = self.cost_critic(obs_as_tensor(self._last_obs, self.device)).cpu().numpy()
        return values.reshape(buffer.buffer_size, buffer.n_envs), last

    def train(self) -> None:
        """One CPO update from the full rollout buffer (see the class docstring)."""
        buffer = self.rollout_buffer
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        if self.cost_learning_rate is None:
            self._update_learning_rate(self.cost_optimizer)
        # V_C has not changed since the rollout began, so its values are computed here in one batch.
        cost_values, last_cost_values = self._cost_values_of_buffer()
        buffer.compute_cost_returns_and_advantage(last_cost_values, self._last_episode_starts, cost_values)
        ep_cost, ep_len, ep_source = self.episode_cost_estimate()
        c = self.constraint_value()
        if self.cost_window is not None:
            self._window_episodes = self._cost_window_after_rollout()
        self._rollout_episodes = []

        data = next(buffer.get(batch_size=None))
        step_every = self.sub_sampling_factor
        obs, actions = data.observations[::step_every], data.actions[::step_every]
        old_log_prob = data.old_log_prob[::step_every]
        adv_r, adv_c = data.advantages[::step_every], data.cost_advantages[::step_every, 0]
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        if self.normalize_advantage:
            adv_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
        adv_c = adv_c - adv_c.mean()

        with th.no_grad():
            old_distribution = copy.copy(self.policy.get_distribution(obs))
        distribution = self.policy.get_distribution(obs)
        ratio = th.exp(distribution.log_prob(actions) - old_log_prob)
        reward_surrogate = (adv_r * ratio).mean()
        cost_surrogate = (adv_c * ratio).mean()
        kl_div = kl_divergence(distribution, old_distribution).mean()
        self.policy.optimizer.zero_grad()
        actor_params, g, grad_kl, grad_shape = self._compute_actor_grad(kl_div, reward_surrogate)
        cost_grads = th.autograd.grad(cost_surrogate, actor_params, retain_graph=True, allow_unused=True)
        b = th.cat([th.zeros_like(p).reshape(-1) if gr is None else gr.reshape(-1)
                    for p, gr in zip(actor_params, cost_grads)])
        hvp = partial(self.hessian_vector_product, actor_params, grad_kl)
        step, _, _ = cpo_step(g.detach(), b.detach(), c, self.target_kl, hvp, self.cg_max_steps)
        self.last_step = step

        original = [param.detach().clone() for param in actor_params]

        def set_actor(frac: float) -> None:
            start = 0
            for param, orig, shape in zip(actor_params, original, grad_shape):
                n = param.numel()
                param.data = orig + frac * step.direction[start : start + n].view(shape)
                start += n

        def evaluate(frac: float) -> tuple[float, float, float]:
            set_actor(frac)
            with th.no_grad():
                dist = self.policy.get_distribution(obs)
                new_ratio = th.exp(dist.log_prob(actions) - old_log_prob)
                kl = kl_divergence(dist, old_distribution).mean()
                gain = (adv_r * new_ratio).mean() - reward_surrogate
                cost_change = (adv_c * new_ratio).mean() - cost_surrogate
            return float(kl), float(gain), float(cost_change)

        frac, tries = cpo_line_search(evaluate, step.case, c, self.target_kl, self.line_search_max_iter,
                                      self.line_search_shrinking_factor)
        with th.no_grad():
            set_actor(frac)
            final_kl = float(kl_divergence(self.policy.get_distribution(obs), old_distribution).mean()) if frac else 0.0

        value_losses, cost_value_losses = [], []
        for _ in range(self.n_critic_updates):
            # buffer.get's minibatches (the same RNG draws), only the three fields read here made tensors.
            for indices in buffer.minibatch_indices(self.batch_size):
                observations = buffer.batch_tensor(buffer.observations[indices])
                returns = buffer.batch_tensor(buffer.returns[indices].flatten())
                cost_returns = buffer.batch_tensor(buffer.cost_returns[indices])
                value_loss = F.mse_loss(returns, self.policy.predict_values(observations).flatten())
                value_losses.append(value_loss.item())
                self.policy.optimizer.zero_grad()
                value_loss.backward()
                for param in actor_params:  # shared parameters must not move outside the trust region
                    param.grad = None
                self.policy.optimizer.step()
                cost_loss = F.mse_loss(cost_returns[:, 0], self.cost_critic(observations))
                cost_value_losses.append(cost_loss.item())
                self.cost_optimizer.zero_grad()
                cost_loss.backward()
                self.cost_optimizer.step()

        self._n_updates += 1
        log = self.logger.record
        log("train/policy_objective", float(reward_surrogate.detach()))
        log("train/value_loss", float(np.mean(value_losses)))
        log("train/cost_value_loss", float(np.mean(cost_value_losses)))
        log("train/kl_divergence_loss", final_kl)
        log("train/explained_variance", explained_variance(buffer.values.flatten(), buffer.returns.flatten()))
        log("train/cost_explained_variance",
            explained_variance(buffer.cost_values.flatten(), buffer.cost_returns.flatten()))
        log("train/is_line_search_success", float(frac > 0))
        if hasattr(self.policy, "log_std"):
            log("train/std", th.exp(self.policy.log_std).mean().item())
        log("train/n_updates", self._n_updates, exclude="tensorboard")
        for key in ("case", "lambda_star", "nu_star", "q", "r", "s", "c"):
            log(f"cpo/{key}", float(getattr(step, key)))
        log("cpo/ep_cost", ep_cost)
        log("cpo/ep_cost_source", {"finished": 0, "previous": 1, "running": 2, "window": 3}[ep_source])
        log("cpo/step_fraction", frac)
        log("cpo/line_search_tries", tries)
