"""vlmsafe-wrappers: composable Gymnasium wrappers that let a frozen VLM warn a safe-RL agent.

Example:
    >>> import gymnasium as gym, vlmsafe_wrappers as vw
    >>> env = vw.wrap(gym.make("CartPole-v1", render_mode="rgb_array"),
    ...               cost_fn=lambda obs, *_: float(abs(obs[0]) > 1.0))
    >>> obs, info = env.reset(seed=0)

Heavy parts (torch, open_clip, Stable-Baselines3) load only when their submodule is used:
``vw.sb3``, ``vw.scoring.CLIPScorer``.
"""

from __future__ import annotations

import importlib
from typing import Any

from vlmsafe_wrappers import _compat
from vlmsafe_wrappers._llvm_guard import install_triton_guard

install_triton_guard()  # before anything can render with MuJoCo/EGL: see vlmsafe_wrappers._llvm_guard
_compat.install()  # old module paths (model zips saved by 0.1) import as the modules they became

from vlmsafe_wrappers.wrappers.held_out_seeds import (  # noqa: E402
    DEFAULT_EVAL_SEEDS,
    DEFAULT_TRAIN_SEEDS,
    AliasReport,
    HeldOutSeeds,
    find_aliases,
)
from vlmsafe_wrappers.scoring.base import Scores  # noqa: E402
from vlmsafe_wrappers.scoring.gate import ConfidenceGate
from vlmsafe_wrappers.stack import make_env, wrap
from vlmsafe_wrappers.wrappers import (  # noqa: E402
    CostBudget,
    RenderFrame,
    SafetyGymnasiumStep,
    SeedSchedule,
    UnclippedActions,
    VectorVLMScore,
    VLMScore,
    VLMShaping,
)

from vlmsafe_wrappers._version import __version__  # noqa: E402

__all__ = [
    "DEFAULT_EVAL_SEEDS",
    "DEFAULT_TRAIN_SEEDS",
    "AliasReport",
    "ConfidenceGate",
    "CostBudget",
    "HeldOutSeeds",
    "RenderFrame",
    "SafetyGymnasiumStep",
    "Scores",
    "SeedSchedule",
    "UnclippedActions",
    "VLMScore",
    "VLMShaping",
    "VectorVLMScore",
    "find_aliases",
    "make_env",
    "wrap",
]

_LAZY_SUBMODULES = {"algos", "sb3", "scoring", "lagrange", "evaluation", "envs", "runner", "cli"}


def __getattr__(name: str) -> Any:
    if name in _LAZY_SUBMODULES:
        return importlib.import_module(f"vlmsafe_wrappers.{name}")
    raise AttributeError(f"module 'vlmsafe_wrappers' has no attribute {name!r}")
