"""The Stable-Baselines3 bridge: vector-env scoring and the anticipatory Lagrange callback.

Importing this module imports stable_baselines3 (and torch).
"""
