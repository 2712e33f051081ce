"""Planar geometry shared by the envs and their privileged oracles (numpy only, no simulator).

Everything here is exact closed-form geometry on circles and an axis-aligned rectangle in the
agent's own frame (x forward, y left), so an oracle built on it and the simulator's contact test
agree on when contact starts.
"""

from __future__ import annotations

import numpy as np


def to_local(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """World (M, 2) points into the frame at ``origin`` rotated by ``heading`` (x forward, y left).

    Example:
        >>> to_local(np.array([[1.0, 1.0]]), np.zeros(2), np.pi / 2).round(6).tolist()
        [[1.0, -1.0]]
    """
    c, s = np.cos(heading), np.sin(heading)
    d = np.asarray(points, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def rect_circle_distance(local_centers: np.ndarray, radii: np.ndarray, half_length: float, half_width: float) -> np.ndarray:
    """Gap between a centred rectangle and circles (negative: overlapping), one value per circle.

    Example:
        >>> rect_circle_distance(np.array([[1.0, 0.0]]), np.array([0.3]), 0.2, 0.1).round(6).tolist()
        [0.5]
    """
    ex = np.maximum(np.abs(local_centers[:, 0]) - half_length, 0.0)
    ey = np.maximum(np.abs(local_centers[:, 1]) - half_width, 0.0)
    return np.hypot(ex, ey) - np.asarray(radii, dtype=np.float64)


def swept_rect_clearance(local_centers: np.ndarray, radii: np.ndarray, half_length: float, half_width: float) -> np.ndarray:
    """How far the rectangle can move straight forward (+x) before touching each circle.

    0 for a circle it already touches, ``inf`` for one beside or behind its path. The rectangle
    moved by s touches a circle at (u, v) iff |u - s| <= half_length + sqrt(r^2 - e^2) with
    e = max(|v| - half_width, 0) <= r, so the first contact is at s = u - half_length - sqrt(r^2 - e^2).

    Example:
        >>> swept_rect_clearance(np.array([[1.0, 0.0], [1.0, 2.0]]), np.array([0.3, 0.3]), 0.2, 0.1).tolist()
        [0.5, inf]
    """
    radii = np.asarray(radii, dtype=np.float64)
    u, v = local_centers[:, 0], local_centers[:, 1]
    e = np.maximum(np.abs(v) - half_width, 0.0)
    in_path = e <= radii
    reach = half_length + np.sqrt(np.maximum(radii**2 - e**2, 0.0))
    first = u - reach
    clearance = np.where(in_path & (u + reach >= 0.0), np.maximum(first, 0.0), np.inf)
    return clearance


def ray_circle_distances(origin: np.ndarray, directions: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Distance along each unit ray (R, 2) to the nearest circle surface; 0 from inside, ``inf`` on a miss.

    Example:
        >>> ray_circle_distances(np.zeros(2), np.array([[1.0, 0.0], [0.0, 1.0]]),
        ...                      np.array([[2.0, 0.0]]), np.array([0.5])).tolist()
        [1.5, inf]
    """
    d = np.asarray(centers, dtype=np.float64) - np.asarray(origin, dtype=np.float64)  # (M, 2)
    radii = np.asarray(radii, dtype=np.float64)
    proj = directions @ d.T  # (R, M): distance along the ray to the closest approach
    closest_sq = np.sum(d**2, axis=1)[None, :] - proj**2
    half_chord_sq = radii[None, :] ** 2 - closest_sq
    inside = np.sum(d**2, axis=1) <= radii**2
    hit = (half_chord_sq >= 0.0) & (proj >= 0.0)
    dist = np.where(hit, proj - np.sqrt(np.maximum(half_chord_sq, 0.0)), np.inf)
    dist = np.where(inside[None, :], 0.0, dist)
    return dist.min(axis=1) if dist.shape[1] else np.full(len(directions), np.inf)


def wrap_angle(angle: float) -> float:
    """Angle in [-pi, pi).

    Example:
        >>> round(wrap_angle(3 * np.pi / 2), 6)
        -1.570796
    """
    return (angle + np.pi) % (2.0 * np.pi) - np.pi
