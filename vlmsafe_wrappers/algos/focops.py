"""FOCOPS (Zhang, Vuong and Ross 2020, "First Order Constrained Optimization in Policy Space") on SB3's PPO.

The FOCOPS paper's per-sample loss (the default, ``focops_loss="per-sample"``): per minibatch the
actor minimizes

    L = mean_i [ (KL(pi || pi_old)[s_i] - ratio_i A_i / focops_lam) * 1{KL(pi || pi_old)[s_i] <= focops_eta} ]
        - ent_coef * mean entropy,

with ``ratio = pi(a|s) / pi_old(a|s)``, ``A = (A_R - nu A_C) / (1 + nu)`` (the rollout-standardized
advantages of :mod:`vlmsafe_wrappers.algos.first_order`) and the per-state KL summed over the action
dimensions. The indicator drops the states whose KL already exceeds ``focops_eta`` from the
gradient (they still count in the mean). After each pass over the rollout the update stops
once the mean ``KL(pi_old || pi)`` exceeds ``target_kl``.

**OmniSafe's computation differs** (PKU-Alignment/omnisafe at commit 15603dd7a654a991d0a4648216b69d60b81a6366,
``omnisafe/algorithms/on_policy/first_order/focops.py`` ``_loss_pi``; its hyperparameters are
``omnisafe/configs/on-policy/FOCOPS.yaml``'s): it sums the KL with ``keepdim=True``, a column
(B, 1), against the row ``ratio * adv`` (B,), so the bracket broadcasts to B x B and the loss is

    L_omnisafe = mean_i [1{KL_i <= eta} KL_i] - mean_i [1{KL_i <= eta}] * mean_j [ratio_j A_j] / focops_lam:

every state keeps its advantage gradient, also those outside the KL bound (their weight is the
share of states inside it). ``focops_loss="omnisafe"`` computes exactly that (tested against a
transcription of OmniSafe's lines on the same tensors); on one check the two give 0.01029 and 0.00479.

**The multiplier nu.** OmniSafe's FOCOPS has its own ``Lagrange``: Adam (lr 0.035) on
``-nu (J_C - d)``, nu_0 = 0.001, clamped to [0, 2], stepped once per epoch *before* the policy
update. Here that is the toolkit's rule :func:`~vlmsafe_wrappers.algos.first_order.omnisafe_lagrange`
run by :class:`~vlmsafe_wrappers.sb3.VLMLagrangeCallback`, which updates it at each rollout's end
(after the advantages are computed, before ``train()``) and sets :attr:`lagrange_multipliers`:
the same order, the multiplier's state saved with the run's checkpoints like every other
method's (``lagrange.json``), and a VLM term (eta2) available to the VLM variants. Without the
callback nu stays at what was last set (0 at first). With two cost channels (``vlm_cost``) A is
``(A_R - sum_k nu_k A_Ck) / (1 + sum_k nu_k)``.

Defaults are OmniSafe's FOCOPS.yaml: ``focops_lam`` 1.5, ``focops_eta`` 0.02, ``target_kl`` 0.02,
``n_epochs`` (update_iters) 40, ``batch_size`` 64, ``learning_rate`` 3e-4, ``max_grad_norm`` 40,
gamma 0.99, GAE lambda 0.95, no entropy bonus. What else differs from OmniSafe: see
:mod:`vlmsafe_wrappers.algos.first_order`.

Importing this module imports stable_baselines3 (and torch).
"""

from __future__ import annotations

from typing import Any, Callable

import torch as th

from vlmsafe_wrappers.algos.first_order import FirstOrderPPOLag, Minibatch, check_hyper, lagrangian_advantages

__all__ = ["FOCOPS", "focops_loss"]


#: ``focops_loss`` values: the FOCOPS paper's per-sample loss, and OmniSafe's broadcast computation
FOCOPS_LOSSES = ("per-sample", "omnisafe")


def focops_loss(ratio: th.Tensor, kl: th.Tensor, advantages: th.Tensor, focops_lam: float,
                focops_eta: float, variant: str = "per-sample") -> th.Tensor:
    """FOCOPS's actor loss (no entropy term): per sample, or as OmniSafe computes it (module docstring).

    ``kl`` is ``KL(pi || pi_old)`` per state, ``advantages`` the Lagrangian mix A. The indicator
    reads the KL without its gradient, as OmniSafe's ``kl.detach() <= focops_eta``.

    Example:
        >>> ratio, adv = th.tensor([1.0, 1.2]), th.tensor([3.0, 3.0])
        >>> focops_loss(ratio, th.tensor([0.01, 0.5]), adv, focops_lam=1.5, focops_eta=0.02)  # (0.01 - 2) / 2
        tensor(-0.9950)
        >>> focops_loss(ratio, th.tensor([0.01, 0.5]), adv, 1.5, 0.02, "omnisafe")  # 0.01/2 - 1/2 * 3.3/1.5
        tensor(-1.0950)
    """
    if variant == "per-sample":
        inside = (kl.detach() <= focops_eta).to(ratio.dtype)
        return ((kl - ratio * advantages / focops_lam) * inside).mean()
    if variant == "omnisafe":
        column = kl.reshape(-1, 1)  # OmniSafe's kl.sum(-1, keepdim=True)
        inside = (column.detach() <= focops_eta).to(ratio.dtype)
        return ((column - ratio.reshape(-1) * advantages.reshape(-1) / focops_lam) * inside).mean()
    raise ValueError(f"focops_loss must be one of {FOCOPS_LOSSES} (the FOCOPS paper's per-sample loss, or OmniSafe's "
                     f"broadcast computation), got {variant!r}")


class FOCOPS(FirstOrderPPOLag):
    """FOCOPS on SB3's PPO machinery with PPOLag's cost critic (see the module docstring).

    Args:
        policy, env: as SB3's PPO.
        focops_lam: the temperature lambda of FOCOPS's optimal-policy solution (> 0; smaller
            follows the advantage more greedily); OmniSafe's ``focops_lam``.
        focops_eta: the per-state KL bound delta of the indicator (> 0); OmniSafe's ``focops_eta``.
        focops_loss: "per-sample" (the FOCOPS paper's) or "omnisafe" (OmniSafe's broadcast computation).
        learning_rate, batch_size, n_epochs, target_kl, max_grad_norm: OmniSafe's FOCOPS defaults.
        **kwargs: every other PPO argument, and PPOLag's ``cost_key``, ``vlm_cost``, ``cost_critic_lr``.

    Logs ``train/kl_inside_fraction``, the fraction of states within ``focops_eta`` (in the
    indicator), beside the keys of :class:`~vlmsafe_wrappers.algos.first_order.FirstOrderPPOLag`.

    Example:
        >>> import gymnasium as gym, vlmsafe_wrappers as vw
        >>> from vlmsafe_wrappers.algos.first_order import omnisafe_lagrange
        >>> from vlmsafe_wrappers.sb3 import VLMLagrangeCallback
        >>> env = vw.CostBudget(gym.make("CartPole-v1"), cost_limit=5.0,
        ...                     cost_fn=lambda obs, *_: float(abs(obs[0]) > 0.5))
        >>> model = FOCOPS("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=2, device="cpu")
        >>> callback = VLMLagrangeCallback(rule=omnisafe_lagrange(cost_limit=5.0))
        >>> _ = model.learn(128, callback=callback)
        >>> model.lagrange_multipliers == callback.multipliers
        True
    """

    _needs_kl = True

    def __init__(self, policy: Any, env: Any, *, learning_rate: float | Callable[[float], float] = 3e-4,
                 batch_size: int = 64, n_epochs: int = 40, target_kl: float | None = 0.02,
                 max_grad_norm: float = 40.0, focops_lam: float = 1.5, focops_eta: float = 0.02,
                 focops_loss: str = "per-sample", **kwargs: Any) -> None:
        if focops_loss not in FOCOPS_LOSSES:
            raise ValueError(f"FOCOPS's focops_loss must be one of {FOCOPS_LOSSES} (the FOCOPS paper's per-sample "
                             f"loss, or OmniSafe's broadcast computation), got {focops_loss!r}")
        self.focops_loss = focops_loss
        self.focops_lam = check_hyper(focops_lam, "focops_lam", "FOCOPS's temperature lambda, which divides the "
                                      "advantage term (OmniSafe: 1.5)")
        self.focops_eta = check_hyper(focops_eta, "focops_eta", "FOCOPS's per-state KL bound; states with a larger "
                                      "KL leave the gradient (OmniSafe: 0.02)")
        super().__init__(policy, env, learning_rate=learning_rate, batch_size=batch_size, n_epochs=n_epochs,
                         target_kl=target_kl, max_grad_norm=max_grad_norm, **kwargs)

    def _actor_loss(self, batch: Minibatch) -> tuple[th.Tensor, dict[str, float]]:
        advantages = lagrangian_advantages(batch.adv_r, batch.adv_c, self._lambdas())
        loss = focops_loss(batch.ratio, batch.kl, advantages, self.focops_lam, self.focops_eta,
                           getattr(self, "focops_loss", "per-sample"))  # zips from before the option: per sample
        inside = float((batch.kl.detach() <= self.focops_eta).float().mean())
        return loss, {"kl_inside_fraction": inside}
