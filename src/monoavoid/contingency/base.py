"""The option protocol every contingency policy speaks, and the shared low-level manoeuvres.

An option: `start(obs)` when it takes over, `act(obs) -> action` each step, `finished` once it hands back.
Actions are the velocity env's normalised commands (`velocity_action`). Position along the street is not
in the observation (only p_y is), so options dead-reckon x from v_x at 10 Hz.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

from monoavoid.sim.actions import velocity_action

STOPPED_MPS = 0.15
MAX_STOP_STEPS = 30


@runtime_checkable
class ContingencyPolicy(Protocol):
    finished: bool

    def start(self, obs: dict[str, np.ndarray]) -> None: ...

    def act(self, obs: dict[str, np.ndarray]) -> np.ndarray: ...


def speed(obs: dict[str, np.ndarray]) -> float:
    kin = obs["kinematics"]
    return math.hypot(float(kin[1]), float(kin[2]))


def world_to_body(vx: float, vy: float, yaw: float) -> tuple[float, float]:
    c, s = math.cos(yaw), math.sin(yaw)
    return c * vx + s * vy, -s * vx + c * vy


def hold_still() -> np.ndarray:
    return velocity_action(0.0, 0.0, 0.0)


def fly_world(vx: float, vy: float, yaw: float, yaw_rate: float = 0.0, limit_mps: float = 2.5) -> np.ndarray:
    """Action flying world-frame velocity (vx, vy), limited in norm, at heading `yaw`."""
    norm = math.hypot(vx, vy)
    if norm > limit_mps:
        vx, vy = vx * limit_mps / norm, vy * limit_mps / norm
    forward, lateral = world_to_body(vx, vy, yaw)
    return velocity_action(float(np.clip(forward, -3.9, 3.9)), float(np.clip(lateral, -2.9, 2.9)), yaw_rate)
