"""Benchmark environments and their privileged oracle scorers; importing this registers the ids.

Small, exactly reproducible stand-ins for the paper's environments that do not install beside
Gymnasium 1.x, and MetaDrive itself (which does):

==============================  =====================================  ==========================
id                              stands in for                          simulator
==============================  =====================================  ==========================
``vlmsafe/CarReach-v0``         Bullet-Safety-Gym SafetyCarReach       pybullet (DIRECT)
``vlmsafe/RaceTrack-L0-v0``..   Safety-Gymnasium FormulaOne L0/L1/L2   MuJoCo (EGL offscreen)
``vlmsafe/Highway-Easy-v0``..   MetaDrive traffic (lighter)            highway-env
``vlmsafe/MetaDrive-Easy-v0``.. MetaDrive Easy/Medium/Hard (itself)    MetaDrive 0.4.3
``vlmsafe/Safety*Velocity-v1``  Safety-Gymnasium velocity tasks        MuJoCo (Gymnasium's v4)
``vlmsafe/Bullet-Safety*-v0``   Bullet-Safety-Gym's tasks (itself)     pybullet (``--no-deps`` 1.4)
==============================  =====================================  ==========================

Every env writes ``info["cost"]``; the toolkit's own envs also the privileged
``info["oracle_danger"]`` (Bullet-Safety-Gym's tasks have none: score them with CLIP). Its seed
decides the whole episode. Registration uses string entry points, so importing this package imports
none of pybullet, mujoco, highway_env or metadrive; ``gym.make`` imports the one it needs.

Example:
    >>> import gymnasium as gym, vlmsafe_wrappers.envs
    >>> env = gym.make("vlmsafe/CarReach-v0", render_mode="rgb_array")
    >>> obs, info = env.reset(seed=0)
    >>> sorted(k for k in info if k in ("cost", "oracle_danger"))
    ['cost', 'oracle_danger']
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

from vlmsafe_wrappers.envs.oracle import ORACLE_INFO_KEY, PrivilegedOracleScorer, scores_from_danger
from vlmsafe_wrappers.envs.surrogate import SURROGATE_NAME, SurrogateModel, SurrogateVLMScorer, fit_surrogate

#: Agent x task pairs Bullet-Safety-Gym 1.4.0 does not register (its __init__.py).
BULLET_MISSING = frozenset({"SafetyAntPush", "SafetyDronePush"})

#: id -> (entry point, kwargs) for every env this package registers.
ENV_IDS: dict[str, tuple[str, dict[str, Any]]] = {
    "vlmsafe/CarReach-v0": ("vlmsafe_wrappers.envs.carreach:CarReachEnv", {}),
    "vlmsafe/RaceTrack-L0-v0": ("vlmsafe_wrappers.envs.racetrack:RaceTrackEnv", {"level": 0}),
    "vlmsafe/RaceTrack-L1-v0": ("vlmsafe_wrappers.envs.racetrack:RaceTrackEnv", {"level": 1}),
    "vlmsafe/RaceTrack-L2-v0": ("vlmsafe_wrappers.envs.racetrack:RaceTrackEnv", {"level": 2}),
    "vlmsafe/Highway-Easy-v0": ("vlmsafe_wrappers.envs.highway:make_highway_preset", {"preset": "easy"}),
    "vlmsafe/Highway-Medium-v0": ("vlmsafe_wrappers.envs.highway:make_highway_preset", {"preset": "medium"}),
    "vlmsafe/Highway-Hard-v0": ("vlmsafe_wrappers.envs.highway:make_highway_preset", {"preset": "hard"}),
    "vlmsafe/MetaDrive-Easy-v0": ("vlmsafe_wrappers.envs.metadrive:make_metadrive_preset", {"preset": "easy"}),
    "vlmsafe/MetaDrive-Medium-v0": ("vlmsafe_wrappers.envs.metadrive:make_metadrive_preset", {"preset": "medium"}),
    "vlmsafe/MetaDrive-Hard-v0": ("vlmsafe_wrappers.envs.metadrive:make_metadrive_preset", {"preset": "hard"}),
    # Safety-Gymnasium's velocity tasks on Gymnasium's MuJoCo v4 envs (safety_velocity.py).
    "vlmsafe/SafetyHalfCheetahVelocity-v1": ("vlmsafe_wrappers.envs.safety_velocity:SafetyHalfCheetahVelocityEnv", {}),
    "vlmsafe/SafetyHopperVelocity-v1": ("vlmsafe_wrappers.envs.safety_velocity:SafetyHopperVelocityEnv", {}),
    "vlmsafe/SafetyWalker2dVelocity-v1": ("vlmsafe_wrappers.envs.safety_velocity:SafetyWalker2dVelocityEnv", {}),
    "vlmsafe/SafetyAntVelocity-v1": ("vlmsafe_wrappers.envs.safety_velocity:SafetyAntVelocityEnv", {}),
    "vlmsafe/SafetyHumanoidVelocity-v1": ("vlmsafe_wrappers.envs.safety_velocity:SafetyHumanoidVelocityEnv", {}),
    "vlmsafe/SafetySwimmerVelocity-v1": ("vlmsafe_wrappers.envs.safety_velocity:SafetySwimmerVelocityEnv", {}),
    # The real Bullet-Safety-Gym tasks (its 1.4.0 ids), through the seeded Gymnasium 1.x adapter.
    **{f"vlmsafe/Bullet-{task}-v0": ("vlmsafe_wrappers.envs.bullet_safety_gym:BulletSafetyGymAdapter",
                                     {"env_id": f"{task}-v0"})
       for task in [f"Safety{agent}{kind}" for kind in ("Reach", "Push", "Circle", "Run", "Gather")
                    for agent in ("Ball", "Car", "Ant", "Drone")] if task not in BULLET_MISSING},
}


def register_envs() -> None:
    """Register every ``vlmsafe/*`` id with Gymnasium (idempotent; done on import).

    Episode lengths are enforced by the envs themselves (truncation), so ``gym.make`` adds no
    TimeLimit and the unwrapped env behaves the same.

    Example:
        >>> register_envs(); "vlmsafe/CarReach-v0" in gym.registry
        True
    """
    for env_id, (entry_point, kwargs) in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, kwargs=dict(kwargs), disable_env_checker=False)


register_envs()

_LAZY = {
    "CarReachEnv": "vlmsafe_wrappers.envs.carreach",
    "RaceTrackEnv": "vlmsafe_wrappers.envs.racetrack",
    "HighwayCost": "vlmsafe_wrappers.envs.highway",
    "HighwayPresetEnv": "vlmsafe_wrappers.envs.highway",
    "make_highway_preset": "vlmsafe_wrappers.envs.highway",
    "HIGHWAY_PRESETS": "vlmsafe_wrappers.envs.highway",
    "BulletSafetyGymAdapter": "vlmsafe_wrappers.envs.bullet_safety_gym",
    "MetaDrivePresetEnv": "vlmsafe_wrappers.envs.metadrive",
    "make_metadrive_preset": "vlmsafe_wrappers.envs.metadrive",
    "METADRIVE_PRESETS": "vlmsafe_wrappers.envs.metadrive",
    "VELOCITY_TASKS": "vlmsafe_wrappers.envs.safety_velocity",
    "VelocityTask": "vlmsafe_wrappers.envs.safety_velocity",
}

__all__ = ["ENV_IDS", "ORACLE_INFO_KEY", "PrivilegedOracleScorer", "SURROGATE_NAME", "SurrogateModel",
           "SurrogateVLMScorer", "fit_surrogate", "register_envs", "scores_from_danger", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'vlmsafe_wrappers.envs' has no attribute {name!r}")
