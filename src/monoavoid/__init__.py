"""monoavoid: obstacle avoidance for a small drone with one camera (Hatch, Mern, Kochenderfer), in MuJoCo."""

from monoavoid._gl import configure_gl_backend

configure_gl_backend()  # before anything imports mujoco

import gymnasium as gym  # noqa: E402

__version__ = "0.1.0"

VELOCITY_ENV_ID = "monoavoid/StreetCourseVelocity-v0"
PAPER_ENV_ID = "monoavoid/StreetCourse-v0"


def _register() -> None:
    if VELOCITY_ENV_ID not in gym.registry:
        gym.register(VELOCITY_ENV_ID, entry_point="monoavoid.sim.env:StreetCourseEnv", kwargs={"action_mode": "velocity"})
    if PAPER_ENV_ID not in gym.registry:
        gym.register(PAPER_ENV_ID, entry_point="monoavoid.sim.env:StreetCourseEnv", kwargs={"action_mode": "discrete"})


_register()
