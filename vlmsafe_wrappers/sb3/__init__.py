"""The Stable-Baselines3 bridge: the anticipatory Lagrange callback and vector-env scoring.

Importing this module imports stable_baselines3 (and torch).
"""

from vlmsafe_wrappers.sb3.callback import VLMLagrangeCallback

__all__ = ["VLMLagrangeCallback"]
