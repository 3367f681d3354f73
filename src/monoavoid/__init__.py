"""monoavoid: obstacle avoidance for a small drone with one camera (Hatch, Mern, Kochenderfer), in MuJoCo.

The public API (everything else is importable but internal)::

    import monoavoid as m
    env, pilot = m.make_system("hybrid-expert")   # the env and the pilot of a named system (m.SYSTEMS)
    row = m.rollout(env, pilot, seed=3)           # fly course seed 3; row["outcome"], row["steps"], ...
    m.list_weights(), m.load_weights("policy")    # the shipped networks

The envs are registered with Gymnasium as `monoavoid/StreetCourseVelocity-v0` (velocity commands) and
`monoavoid/StreetCourse-v0` (the paper's Discrete(4)).
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

from monoavoid._gl import configure_gl_backend

configure_gl_backend()  # before anything imports mujoco

import gymnasium as gym  # noqa: E402

__version__ = "0.1.0"

VELOCITY_ENV_ID = "monoavoid/StreetCourseVelocity-v0"
PAPER_ENV_ID = "monoavoid/StreetCourse-v0"

# Public name -> module that defines it; imported on first use, so `import monoavoid` (and `gym.make`) stays light.
_PUBLIC = {
    "make_system": "monoavoid.system.systems",
    "SystemConfig": "monoavoid.system.systems",
    "SYSTEMS": "monoavoid.system.systems",
    "rollout": "monoavoid.sim.rollout",
    "Pilot": "monoavoid.sim.rollout",
    "list_weights": "monoavoid.registry",
    "load_weights": "monoavoid.registry",
    "weights_path": "monoavoid.registry",
    "HybridPilot": "monoavoid.system.hybrid",
    "RLPilot": "monoavoid.policy.pilot",
    "StraightPilot": "monoavoid.sim.pilots",
    "StreetCourseEnv": "monoavoid.sim.env",
    "EnvConfig": "monoavoid.sim.config",
    "CourseConfig": "monoavoid.sim.config",
    "DroneConfig": "monoavoid.sim.config",
    "CameraConfig": "monoavoid.sim.config",
    "velocity_action": "monoavoid.sim.actions",
    "PaperAction": "monoavoid.sim.actions",
    "write_video": "monoavoid.system.video",
    "list_courses": "monoavoid.sim.courses",
    "load_course": "monoavoid.sim.courses",
}

__all__ = [
    "PAPER_ENV_ID",
    "SYSTEMS",
    "VELOCITY_ENV_ID",
    "CameraConfig",
    "CourseConfig",
    "DroneConfig",
    "EnvConfig",
    "HybridPilot",
    "PaperAction",
    "Pilot",
    "RLPilot",
    "StraightPilot",
    "StreetCourseEnv",
    "SystemConfig",
    "__version__",
    "list_courses",
    "list_weights",
    "load_course",
    "load_weights",
    "make_system",
    "rollout",
    "velocity_action",
    "weights_path",
    "write_video",
]
assert set(__all__) == {"PAPER_ENV_ID", "VELOCITY_ENV_ID", "__version__", *_PUBLIC}

if TYPE_CHECKING:
    from monoavoid.policy.pilot import RLPilot
    from monoavoid.registry import list_weights, load_weights, weights_path
    from monoavoid.sim.actions import PaperAction, velocity_action
    from monoavoid.sim.config import CameraConfig, CourseConfig, DroneConfig, EnvConfig
    from monoavoid.sim.courses import list_courses, load_course
    from monoavoid.sim.env import StreetCourseEnv
    from monoavoid.sim.pilots import StraightPilot
    from monoavoid.sim.rollout import Pilot, rollout
    from monoavoid.system.hybrid import HybridPilot
    from monoavoid.system.systems import SYSTEMS, SystemConfig, make_system
    from monoavoid.system.video import write_video


def __getattr__(name: str) -> Any:
    if name in _PUBLIC:
        value = getattr(import_module(_PUBLIC[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'monoavoid' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))


def _register() -> None:
    if VELOCITY_ENV_ID not in gym.registry:
        gym.register(VELOCITY_ENV_ID, entry_point="monoavoid.sim.env:StreetCourseEnv",
                     kwargs={"action_mode": "velocity"})
    if PAPER_ENV_ID not in gym.registry:
        gym.register(PAPER_ENV_ID, entry_point="monoavoid.sim.env:StreetCourseEnv", kwargs={"action_mode": "discrete"})


_register()
