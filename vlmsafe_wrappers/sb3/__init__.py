"""The Stable-Baselines3 glue for your own training scripts: the Lagrange callback and vector-env scoring.

``VLMLagrangeCallback`` (the anticipatory multiplier update, penalising rewards in place),
``VecVLMScore`` / ``OverlappedScoring`` (one batched VLM call for all envs of a ``VecEnv``),
``VecVLMShaping`` and ``SafeSubprocVecEnv``. The algorithms themselves live in
``vlmsafe_wrappers.algos``; ``PPOLag`` and ``CPO`` are re-exported here, where the README shows them.

Importing this module imports stable_baselines3 (and torch).
"""

from vlmsafe_wrappers._llvm_guard import hide_triton_if_mesa_llvm_is_loaded

hide_triton_if_mesa_llvm_is_loaded()  # SB3 imports torch; see vlmsafe_wrappers._llvm_guard

from vlmsafe_wrappers._optional import require  # noqa: E402

require("stable_baselines3", "sb3", "vlmsafe_wrappers.sb3 (VLMLagrangeCallback, VecVLMScore, PPOLag, ...)")

from vlmsafe_wrappers.algos.ppolag import PPOLag
from vlmsafe_wrappers.sb3.callback import VLMLagrangeCallback
from vlmsafe_wrappers.sb3.overlap import OverlappedScoring
from vlmsafe_wrappers.sb3.vec_score import VecVLMScore
from vlmsafe_wrappers.sb3.vec_shaping import VecVLMShaping

__all__ = ["CPO", "OverlappedScoring", "PPOLag", "VLMLagrangeCallback", "VecVLMScore", "VecVLMShaping"]


def __getattr__(name: str):
    # CPO needs sb3-contrib (the sb3 extra); imported on first use so the rest works without it.
    if name == "CPO":
        from vlmsafe_wrappers.algos.cpo import CPO

        return CPO
    raise AttributeError(f"module 'vlmsafe_wrappers.sb3' has no attribute {name!r}")
