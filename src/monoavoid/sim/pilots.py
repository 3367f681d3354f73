"""Scripted pilots (no torch): anything with `reset(seed)` and `act(obs) -> action` flies the velocity env.

An action is the velocity env's normalised float32 (3,); `velocity_action(forward_mps, lateral_mps,
yaw_rate_rps)` builds it from a body-frame command in physical units (lateral left +).
The episode loop (`sim.rollout`) and the hybrid switch know only this protocol.
"""

from __future__ import annotations

import logging

import numpy as np

from monoavoid.sim.actions import velocity_action
from monoavoid.sim.config import EnvConfig
from monoavoid.sim.rollout import Pilot

MIDDLE_ROWS = slice(3, 6)  # the paper's "middle three rows" of the 9x16 depth map

log = logging.getLogger(__name__)


class StraightPilot:
    """Flies straight down the street at `speed_mps`, ignoring everything (the paper's expert-only nominal)."""

    def __init__(self, speed_mps: float = 3.0) -> None:
        self.command = velocity_action(speed_mps)

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.command.copy()


def column_bearings_rad(config: EnvConfig) -> np.ndarray:
    """Horizontal bearing (left +) of the centre of each depth-map column, (cols,) radians."""
    cam = config.camera
    cols = cam.depth_shape[1]
    centres_px = (np.arange(cols) + 0.5) * cam.depth_block_px - cam.width_px / 2
    return -np.arctan(centres_px / cam.focal_px)


class DepthDodgePilot:
    """A scripted pilot that dodges cars using the 9x16 depth map (true or estimated).

    Each step it turns the middle three depth rows into obstacle points (world x by dead reckoning of v_x,
    world y from p_y and the column bearing), remembers them until they are a car length behind, and steers
    to the nearest lateral position that keeps `clearance_m` from every point in the window ahead. Points
    outside the track (trees, houses) are ignored.
    """

    def __init__(
        self,
        config: EnvConfig | None = None,
        depth_key: str = "depth",
        speed_mps: float = 3.0,
        lookahead_m: float = 12.0,
        clearance_m: float = 0.75,
        obstacle_length_m: float = 5.3,
        lateral_gain: float = 1.5,
        max_lateral_mps: float = 2.5,
    ) -> None:
        self.config = config or EnvConfig()
        self.depth_key = depth_key
        self.speed_mps = speed_mps
        self.lookahead_m = lookahead_m
        self.clearance_m = clearance_m
        self.obstacle_length_m = obstacle_length_m
        self.lateral_gain = lateral_gain
        self.max_lateral_mps = max_lateral_mps
        self.bearings = column_bearings_rad(self.config)
        self.tan_bearings = np.tan(self.bearings)
        self._set_track(self.config.course.track_half_width_m)
        self.reset()

    def _set_track(self, track_half_width_m: float) -> None:
        """Lateral targets every 0.1 m, 0.5 m inside the track's edges."""
        self.track_m = track_half_width_m
        half = track_half_width_m - 0.5
        self.candidates = np.linspace(-half, half, round(2 * half / 0.1) + 1)

    def reset(self, seed: int | None = None) -> None:
        self.x_m = 0.0
        self.points = np.zeros((0, 2))
        self.target_y_m = 0.0

    def _blocked(self, ahead_min_m: float, ahead_max_m: float) -> np.ndarray:
        """Boolean (candidates,): lateral positions within clearance of a remembered point whose distance
        ahead of the drone lies in [ahead_min_m, ahead_max_m)."""
        if not len(self.points):
            return np.zeros(self.candidates.shape, bool)
        ahead = self.points[:, 0] - self.x_m
        ys = self.points[(ahead >= ahead_min_m) & (ahead < ahead_max_m), 1]
        if not len(ys):
            return np.zeros(self.candidates.shape, bool)
        return (np.abs(self.candidates[:, None] - ys[None, :]) < self.clearance_m).any(axis=1)

    def _reachable(self, here: int) -> np.ndarray:
        """Candidates reachable sideways without crossing an obstacle beside or just ahead of the drone."""
        wall = self._blocked(-self.obstacle_length_m, 2.5)
        reachable = np.zeros(self.candidates.shape, bool)
        for step in (1, -1):
            i = here
            while 0 <= i < len(self.candidates) and not wall[i]:
                reachable[i] = True
                i += step
        return reachable


    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        kin = obs["kinematics"]
        if "track_half_width" in obs and float(obs["track_half_width"][0]) != self.track_m:
            self._set_track(float(obs["track_half_width"][0]))  # a course that draws the width per episode
        depth = np.asarray(obs[self.depth_key])[MIDDLE_ROWS].min(axis=0)  # (cols,)
        if not (np.all(np.isfinite(kin)) and np.all(np.isfinite(depth))):
            # Fail safe: a non-finite depth cell is an obstacle at 0 m (at the drone: stop), never free space, and
            # non-finite kinematics cannot be steered on; hover this step and remember nothing from it.
            if np.isfinite(kin[1]):
                self.x_m += float(kin[1]) * self.config.control_dt_s
            log.warning("DepthDodgePilot: non-finite %s; stop and hover this step",
                        "kinematics" if not np.all(np.isfinite(kin)) else "depth")
            return velocity_action(0.0, 0.0, 0.0)
        y, vx = float(kin[0]), float(kin[1])
        self.x_m += vx * self.config.control_dt_s
        near = depth < self.lookahead_m
        if near.any():
            # Planar depth d along the optical axis; a point at bearing b lies d*tan(b) to the left.
            ys = y + depth[near] * self.tan_bearings[near]
            inside = np.abs(ys) <= self.track_m + self.clearance_m
            new = np.column_stack([self.x_m + depth[near][inside], ys[inside]])
            self.points = np.vstack([self.points, new])[-400:]
        if len(self.points):
            self.points = self.points[self.points[:, 0] > self.x_m - self.obstacle_length_m - 1.0]
        here = int(np.argmin(np.abs(self.candidates - y)))
        blocked = self._blocked(-self.obstacle_length_m, self.lookahead_m)
        unreachable = ~self._reachable(here)
        cost = np.abs(self.candidates - y) + 0.15 * np.abs(self.candidates) + 1e3 * blocked + 1e4 * unreachable
        self.target_y_m = float(self.candidates[int(np.argmin(cost))])
        lateral = float(np.clip(self.lateral_gain * (self.target_y_m - y), -self.max_lateral_mps, self.max_lateral_mps))
        here_blocked = bool(blocked[here])
        speed = self.speed_mps
        if here_blocked:
            # Slow down while the way straight ahead is still blocked, the more so the closer the obstacle.
            ahead = self.points[:, 0] - self.x_m
            in_lane = (ahead > 0) & (np.abs(self.points[:, 1] - y) < self.clearance_m)
            closest = float(ahead[in_lane].min()) if in_lane.any() else self.lookahead_m
            speed = float(np.clip(0.8 * (closest - 1.5), 0.0, self.speed_mps))
        return velocity_action(speed, lateral)


def make_pilot(name: str, config: EnvConfig | None = None) -> Pilot:
    """Pilot by name: "straight" or "dodge" (scripted, true depth)."""
    if name == "straight":
        return StraightPilot()
    if name == "dodge":
        return DepthDodgePilot(config)
    raise ValueError(f"unknown pilot {name!r}; choose 'straight' or 'dodge'")


__all__ = ["MIDDLE_ROWS", "DepthDodgePilot", "Pilot", "StraightPilot", "column_bearings_rad", "make_pilot"]

