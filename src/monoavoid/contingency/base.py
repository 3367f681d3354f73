"""The option protocol every contingency policy speaks, and the shared low-level manoeuvres.

An option: `start(obs)` when it takes over, `act(obs) -> action` each step, `finished` once it hands back.
Actions are the velocity env's normalised commands (`velocity_action`). Position along the street is not
in the observation (only p_y is), so options dead-reckon x from v_x at 10 Hz.

Fail safe: on a step whose kinematics vector has a non-finite entry an option stops and hovers
(`velocity_action(0, 0, 0)`) and logs a warning, rather than raise mid-flight (`velocity_action` refuses NaN).
"""

from __future__ import annotations

import logging
import math
from typing import Protocol, runtime_checkable

import numpy as np

from monoavoid.sim.actions import velocity_action

STOPPED_MPS = 0.15
MAX_STOP_STEPS = 30

log = logging.getLogger(__name__)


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


def track_half_width(obs: dict[str, np.ndarray], default_m: float) -> float:
    """The episode's track half width from the observation (a course can draw it per episode), else `default_m`
    (the configured course's: an observation from before the key existed, or a hand-made one)."""
    if "track_half_width" in obs:
        value = float(np.asarray(obs["track_half_width"]).reshape(-1)[0])
        if math.isfinite(value) and value > 0:
            return value
    return default_m


def kinematics_finite(obs: dict[str, np.ndarray]) -> bool:
    """Whether every entry of the observation's kinematics vector is finite."""
    return bool(np.all(np.isfinite(np.asarray(obs["kinematics"], np.float64))))


def hover_on_bad_kinematics(option: object, obs: dict[str, np.ndarray]) -> np.ndarray:
    """The stop-and-hover command for a step with non-finite kinematics, with a warning naming the option and the
    entries (one per step: a persistent fault is visible in the log, a one-step glitch costs one line)."""
    kin = np.asarray(obs["kinematics"], np.float64)
    bad = np.flatnonzero(~np.isfinite(kin)).tolist()
    log.warning("%s: non-finite kinematics (entries %s); stop and hover this step", type(option).__name__, bad)
    return hold_still()


def fly_world(vx: float, vy: float, yaw: float, yaw_rate: float = 0.0, limit_mps: float = 2.5) -> np.ndarray:
    """Action flying world-frame velocity (vx, vy), limited in norm, at heading `yaw`."""
    norm = math.hypot(vx, vy)
    if norm > limit_mps:
        vx, vy = vx * limit_mps / norm, vy * limit_mps / norm
    forward, lateral = world_to_body(vx, vy, yaw)
    # the yaw rate clipped to what velocity_action takes (an expert turning home from a yaw over 1 rad raised)
    return velocity_action(float(np.clip(forward, -3.9, 3.9)), float(np.clip(lateral, -2.9, 2.9)),
                           float(np.clip(yaw_rate, -1.0, 1.0)))
