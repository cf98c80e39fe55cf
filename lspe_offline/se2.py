"""SE(2) poses (x, y, yaw) as numpy rows: composition, inverse, relative pose, angle wrapping.

One home for the algebra the simulated odometry (:mod:`lspe_offline.sim.odometry`) and the map's pose
graph (:mod:`lspe_offline.mapping`) both use; every function broadcasts over leading axes, so a single
pose is a row of three and a trajectory an [N, 3] array. (The deployed planner has its torch twins.)
"""

from __future__ import annotations

import numpy as np


def wrap(a):
    """Angles wrapped to [−π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) a ∘ b for (x, y, yaw) rows (broadcasting)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([a[..., 0] + c * b[..., 0] - s * b[..., 1], a[..., 1] + s * b[..., 0] + c * b[..., 1],
                     wrap(a[..., 2] + b[..., 2])], axis=-1)


def inverse(a: np.ndarray) -> np.ndarray:
    """SE(2) a⁻¹."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    return np.stack([-c * a[..., 0] - s * a[..., 1], s * a[..., 0] - c * a[..., 1], wrap(-a[..., 2])], axis=-1)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """SE(2) a⁻¹ ∘ b: b seen from a."""
    return compose(inverse(a), b)
