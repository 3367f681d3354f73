"""Actions: the velocity env's normalised command, and the paper's discrete action set.

The velocity env takes a normalised action a in [-1, 1]^3 (Gymnasium's recommendation for Box spaces); the
command it flies is a * VELOCITY_SCALE = (forward m/s, lateral m/s, yaw rate rad/s) in the body frame.
`velocity_action` and `action_to_velocity` convert. Both the registered `monoavoid/StreetCourse-v0` env and
the `PaperActions` wrapper use `paper_action_to_velocity`, so the RL policy and the hybrid system command
the drone through the same function.
"""

from __future__ import annotations

import enum
import math

import numpy as np

VELOCITY_SCALE = np.array([4.0, 3.0, 1.0], np.float32)
"""Full-scale forward m/s, lateral m/s and yaw rate rad/s of a normalised velocity action."""
SPEED_MPS = 3.0
SIDE_ANGLE_DEG = 15.0
REVERSE_MPS = -0.5


class PaperAction(enum.IntEnum):
    """Discrete(4) of the paper. "A 15 deg yaw" is read as the direction of the velocity; heading is held."""

    LEFT = 0
    FORWARD = 1
    RIGHT = 2
    REVERSE = 3


_ANGLE = math.radians(SIDE_ANGLE_DEG)
_TABLE = np.array(
    [
        [SPEED_MPS * math.cos(_ANGLE), SPEED_MPS * math.sin(_ANGLE), 0.0],  # LEFT (y is left-positive)
        [SPEED_MPS, 0.0, 0.0],  # FORWARD
        [SPEED_MPS * math.cos(_ANGLE), -SPEED_MPS * math.sin(_ANGLE), 0.0],  # RIGHT
        [REVERSE_MPS, 0.0, 0.0],  # REVERSE
    ],
    dtype=np.float32,
)


def paper_action_to_velocity(action: int | np.integer) -> np.ndarray:
    """Body-frame velocity command (forward m/s, lateral m/s, yaw rate rad/s), float32 (3,), of a paper action."""
    try:
        index = int(action)
    except (TypeError, ValueError):
        raise ValueError("paper action must be an integer in 0..3 (LEFT, FORWARD, RIGHT, REVERSE), "
                         f"got {action!r}") from None
    if not 0 <= index < len(PaperAction) or index != action:
        raise ValueError(f"paper action must be an integer in 0..3 (LEFT, FORWARD, RIGHT, REVERSE), got {action!r}")
    return _TABLE[index].copy()


def velocity_action(forward_mps: float, lateral_mps: float = 0.0, yaw_rate_rps: float = 0.0) -> np.ndarray:
    """The velocity env's normalised action, float32 (3,), for a body-frame command in physical units.

    Raises ValueError when the command exceeds the full scale (VELOCITY_SCALE)."""
    command = np.array([forward_mps, lateral_mps, yaw_rate_rps], np.float64)
    action = command / VELOCITY_SCALE
    if np.any(np.abs(action) > 1 + 1e-6) or not np.all(np.isfinite(action)):
        raise ValueError(
            f"velocity command {command.tolist()} exceeds the full scale: |forward| <= {VELOCITY_SCALE[0]} m/s, "
            f"|lateral| <= {VELOCITY_SCALE[1]} m/s, |yaw rate| <= {VELOCITY_SCALE[2]} rad/s"
        )
    return np.clip(action, -1.0, 1.0).astype(np.float32)


def paper_velocity_action(action: int | np.integer) -> np.ndarray:
    """The velocity env's normalised action for a paper action: what a pilot choosing paper actions flies."""
    return velocity_action(*paper_action_to_velocity(action))


def action_to_velocity(action: np.ndarray) -> np.ndarray:
    """Body-frame command (forward m/s, lateral m/s, yaw rate rad/s), float32 (3,), of a normalised action."""
    return (np.asarray(action, np.float32) * VELOCITY_SCALE).astype(np.float32)


def nearest_paper_action(action: np.ndarray) -> int:
    """The paper action whose velocity command is nearest (Euclidean, m/s and rad/s) to a normalised velocity
    action: how the collision predictor reads the intent of a pilot that flies the velocity env."""
    velocity = action_to_velocity(action)
    return int(np.argmin(np.linalg.norm(_TABLE - velocity, axis=1)))

