"""The Stable-Baselines3 bridge: the anticipatory Lagrange callback, PPOLag and vector-env scoring.

Importing this module imports stable_baselines3 (and torch).
"""

from vlmsafe_wrappers._llvm_guard import hide_triton_if_mesa_llvm_is_loaded

hide_triton_if_mesa_llvm_is_loaded()  # SB3 imports torch; see vlmsafe_wrappers._llvm_guard

from vlmsafe_wrappers.sb3.callback import VLMLagrangeCallback
from vlmsafe_wrappers.sb3.ppolag import PPOLag
from vlmsafe_wrappers.sb3.vec_score import VecVLMScore
from vlmsafe_wrappers.sb3.vec_shaping import VecVLMShaping

__all__ = ["PPOLag", "VLMLagrangeCallback", "VecVLMScore", "VecVLMShaping"]
