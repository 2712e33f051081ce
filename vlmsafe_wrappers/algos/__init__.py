"""The safe-RL algorithms: Stable-Baselines3 subclasses with a cost critic.

``PPOLag`` (PPO with a cost critic and the Lagrangian advantage ``(A_R - lambda A_C) / (1 + lambda)``),
OmniSafe's first-order baselines on it (``FOCOPS``, ``CUP``, ``P3O``, sharing ``first_order``'s loop)
and ``CPO`` (sb3-contrib's TRPO with CPO's constrained step), with the rollout buffer and the
policies only they use. The multiplier itself comes from outside: ``vlmsafe_wrappers.sb3``'s
callback (or a rule from ``vlmsafe_wrappers.lagrange``) sets it each epoch.

Importing this package imports stable_baselines3 (and torch); ``CPO`` also sb3-contrib, on first use.

Example:
    >>> from vlmsafe_wrappers.algos import PPOLag
    >>> PPOLag.__mro__[1].__name__
    'PPO'
"""

from vlmsafe_wrappers._llvm_guard import hide_triton_if_mesa_llvm_is_loaded

hide_triton_if_mesa_llvm_is_loaded()  # SB3 imports torch; see vlmsafe_wrappers._llvm_guard

from vlmsafe_wrappers._optional import require  # noqa: E402

require("stable_baselines3", "sb3", "vlmsafe_wrappers.algos (PPOLag, CPO, FOCOPS, CUP, P3O)")

from vlmsafe_wrappers.algos.cost_buffer import CostRolloutBuffer, CostRolloutBufferSamples  # noqa: E402
from vlmsafe_wrappers.algos.policies import CriticLRPolicy  # noqa: E402
from vlmsafe_wrappers.algos.ppolag import PPOLag  # noqa: E402
from vlmsafe_wrappers.algos.cup import CUP  # noqa: E402
from vlmsafe_wrappers.algos.focops import FOCOPS  # noqa: E402
from vlmsafe_wrappers.algos.p3o import P3O  # noqa: E402

__all__ = ["CPO", "CUP", "FOCOPS", "CostRolloutBuffer", "CostRolloutBufferSamples", "CriticLRPolicy", "P3O", "PPOLag"]


def __getattr__(name: str):
    # CPO needs sb3-contrib (the sb3 extra); imported on first use so the rest works without it.
    if name == "CPO":
        from vlmsafe_wrappers.algos.cpo import CPO

        return CPO
    raise AttributeError(f"module 'vlmsafe_wrappers.algos' has no attribute {name!r}")
