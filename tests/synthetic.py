"""Synthetic observations for the contingency tests: depth maps with obstacles in chosen columns."""

from __future__ import annotations

import numpy as np

from monoavoid.contingency.geometry import CameraGeometry
from monoavoid.sim.config import EnvConfig

GEOMETRY = CameraGeometry.from_config(EnvConfig())


def depth_map(columns=(), distance=6.0, rows=(3, 4, 5)):
    """A 9x16 map, 30 m everywhere but `distance` in the given columns of the given rows."""
    depth = np.full((9, 16), 30.0, np.float32)
    for r in rows:
        depth[r, list(columns)] = distance
    return depth


def obs_for(depth, y=0.0, vx=0.0, yaw=0.0):
    kin = np.zeros(16, np.float32)
    kin[0], kin[1], kin[9] = y, vx, yaw
    return {"depth": depth, "kinematics": kin}
