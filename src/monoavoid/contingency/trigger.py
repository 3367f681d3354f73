"""A stand-in for the collision predictor: "danger" when the true (or estimated) depth map shows an obstacle
nearer than `range_m` inside the drone's corridor. It speaks the predictor protocol
(`probability(obs, action) -> float`), so the learned predictor replaces it without other changes."""

from __future__ import annotations

import numpy as np

from monoavoid.contingency.geometry import CameraGeometry, corridor_blocked
from monoavoid.sim.config import EnvConfig


class CorridorTrigger:
    def __init__(self, config: EnvConfig | None = None, depth_key: str = "depth", range_m: float = 8.0,
                 corridor_half_width_m: float = 0.6) -> None:
        self.geometry = CameraGeometry.from_config(config or EnvConfig())
        self.depth_key = depth_key
        self.range_m = range_m
        self.corridor_half_width_m = corridor_half_width_m

    def probability(self, obs: dict[str, np.ndarray], action: np.ndarray) -> float:
        """1.0 when the corridor is blocked within range, else 0.0 (the action is not used)."""
        return float(corridor_blocked(obs[self.depth_key], self.geometry, self.corridor_half_width_m, self.range_m))
