"""The simulated world: course, MuJoCo scene, quadrotor, camera, Gymnasium env and wrappers. No torch here."""

from monoavoid.sim.actions import PaperAction, paper_action_to_velocity
from monoavoid.sim.config import ActionMode, CameraConfig, CourseConfig, DroneConfig, EnvConfig
from monoavoid.sim.env import StreetCourseEnv

__all__ = [
    "ActionMode",
    "CameraConfig",
    "CourseConfig",
    "DroneConfig",
    "EnvConfig",
    "PaperAction",
    "StreetCourseEnv",
    "paper_action_to_velocity",
]
