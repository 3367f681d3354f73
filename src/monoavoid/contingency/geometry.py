"""What the contingency policies read off a 9x16 depth map (true or estimated: the caller picks the key).

Planar depth d in column c lies at lateral offset d * tan(bearing_c) (left +) in the camera frame, because a
pinhole camera maps tan(bearing) linearly onto pixel columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from monoavoid.sim.config import EnvConfig
from monoavoid.sim.pilots import MIDDLE_ROWS

OBSTACLE_RANGE_M = 10.0  # the appendix's "closer than 10 meters"


def finite_depth(depth: np.ndarray) -> np.ndarray:
    """`depth` as float64 with every non-finite cell (NaN, +-inf) read as an obstacle at 0 m, never as free space.

    Fail safe for a depth key the caller picked (the DepthEstimate wrapper already zeroes them): NaN compares
    False with every range, so unguarded it read as "nothing near"."""
    d = np.asarray(depth, np.float64)
    return np.where(np.isfinite(d), d, 0.0)


def middle_row_depth(depth: np.ndarray) -> np.ndarray:
    """Minimum over the middle three rows, (cols,) metres; non-finite cells count as 0 m (`finite_depth`)."""
    return finite_depth(np.asarray(depth)[MIDDLE_ROWS]).min(axis=0)


@dataclass(frozen=True)
class CameraGeometry:
    """Column edges and centres of the depth map as tan(bearing), left +."""

    tan_edges: np.ndarray  # (cols + 1,), from the image's left edge to its right edge
    tan_centres: np.ndarray  # (cols,)
    half_fov_rad: float

    @classmethod
    def from_config(cls, config: EnvConfig) -> CameraGeometry:
        cam = config.camera
        cols = cam.depth_shape[1]
        edges_px = np.arange(cols + 1) * cam.depth_block_px - cam.width_px / 2
        tan_edges = -edges_px / cam.focal_px
        return cls(tan_edges, (tan_edges[:-1] + tan_edges[1:]) / 2, math.radians(cam.horizontal_fov_deg) / 2)


def corridor_blocked(depth: np.ndarray, geometry: CameraGeometry, half_width_m: float, range_m: float) -> bool:
    """Whether any middle-row cell nearer than `range_m` lies within `half_width_m` of the optical axis.

    A cell spans a range of bearings; it blocks if any part of its lateral extent at its depth overlaps the
    corridor."""
    d = middle_row_depth(depth)
    near = d < range_m
    if not near.any():
        return False
    left = d * geometry.tan_edges[:-1]  # lateral extent of each cell at its depth (left edge > right edge)
    right = d * geometry.tan_edges[1:]
    overlaps = (right < half_width_m) & (left > -half_width_m)
    return bool((near & overlaps).any())
