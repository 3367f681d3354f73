"""The 160-vector the policy and the collision predictor read: normalised depth (144) + normalised kinematics (16)."""

from __future__ import annotations

import numpy as np

from monoavoid.sim.env import KINEMATICS_BOUND

# Typical magnitudes of each kinematics entry in flight, so that normalised values are O(1):
# p_y (track half width), v (3 m/s), a, angles, rates, angular accelerations.
KINEMATICS_SCALE = np.array([5, 3, 3, 1, 5, 5, 5, 0.5, 0.5, 1.0, 2, 2, 2, 20, 20, 20], np.float32)
assert KINEMATICS_SCALE.shape == KINEMATICS_BOUND.shape


def feature_vector(depth_m: np.ndarray, kinematics: np.ndarray, max_depth_m: float = 30.0) -> np.ndarray:
    """(..., 9, 16) metres and (..., 16) kinematics -> (..., 160) float32; depth in [-1, 1], kinematics clipped
    to [-5, 5]."""
    depth = np.clip(np.asarray(depth_m, np.float32), 0, max_depth_m) * (2 / max_depth_m) - 1
    kin = np.clip(np.asarray(kinematics, np.float32) / KINEMATICS_SCALE, -5, 5)
    return np.concatenate([depth.reshape(*depth.shape[:-2], -1), kin], axis=-1).astype(np.float32)
