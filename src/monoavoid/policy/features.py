"""The 160-vector the policy and the collision predictor read: normalised depth (144) + normalised kinematics (16)."""

from __future__ import annotations

import numpy as np

from monoavoid.sim.env import KINEMATICS_BOUND

# Typical magnitudes of each kinematics entry in flight, so that normalised values are O(1):
# p_y (track half width), v (3 m/s), a, angles, rates, angular accelerations.
KINEMATICS_SCALE = np.array([5, 3, 3, 1, 5, 5, 5, 0.5, 0.5, 1.0, 2, 2, 2, 20, 20, 20], np.float32)
assert KINEMATICS_SCALE.shape == KINEMATICS_BOUND.shape


def feature_vector(depth_m: np.ndarray, kinematics: np.ndarray, max_depth_m: float = 30.0) -> np.ndarray:
    """(..., 9, 16) metres and (..., 16) kinematics -> (..., 160) float32; depth in [-1, 1], kinematics clipped to [-5, 5]."""
    depth = np.clip(np.asarray(depth_m, np.float32), 0, max_depth_m) * (2 / max_depth_m) - 1
    kin = np.clip(np.asarray(kinematics, np.float32) / KINEMATICS_SCALE, -5, 5)
    return np.concatenate([depth.reshape(*depth.shape[:-2], -1), kin], axis=-1).astype(np.float32)


# Reflecting the world in the vertical plane along the street (y -> -y) flips the depth map's columns and the sign
# of every lateral, roll and yaw entry of the kinematics; forward, vertical and pitch entries are unchanged.
_MIRRORED_KINEMATICS = ("p_y", "v_y", "a_y", "roll", "yaw", "roll_rate", "yaw_rate", "roll_accel", "yaw_accel")


def mirror_permutation(features: int) -> tuple[np.ndarray, np.ndarray]:
    """(order, sign) such that `x[..., order] * sign` is the mirror image of feature vectors of width `features`."""
    from monoavoid.sim.env import KINEMATICS_NAMES

    if features % 160:
        raise ValueError(f"mirroring needs whole 160-vectors (144 depth + 16 kinematics), got {features} features")
    depth = np.arange(144).reshape(9, 16)[:, ::-1].ravel()
    frame = np.concatenate([depth, 144 + np.arange(16)])
    sign = np.ones(160, np.float32)
    sign[[144 + KINEMATICS_NAMES.index(name) for name in _MIRRORED_KINEMATICS]] = -1
    blocks = features // 160
    return np.concatenate([frame + 160 * b for b in range(blocks)]), np.tile(sign, blocks)


def mirror_features(features: np.ndarray) -> np.ndarray:
    """The feature vectors (..., 160 * k) of the mirror-image world (k stacked frames each mirrored).

    The course is left-right symmetric in distribution (car offsets and yaw are drawn symmetrically), so a
    mirrored frame is as likely as the original: a free doubling of training data for the collision predictor."""
    features = np.asarray(features, np.float32)
    order, sign = mirror_permutation(features.shape[-1])
    return features[..., order] * sign
